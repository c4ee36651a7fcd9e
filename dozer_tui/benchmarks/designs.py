"""The bench's `landxml` section: design files as a road designer's tool exports them (one
alignment beside a TIN surface of many points, a profile, a few CgPoints), made here at 1, 4 and
16 MB and at the 15 MB of a 300 000-point surface, each loaded in a child process of its own:
MB, seconds, s/MB (flat when the reading is linear in the file) and peak RSS; and what 100 MB of
tiny elements costs until the byte limit refuses it.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from pathlib import Path

from core.files import atomic_write
from core.trajectory.landxml import write_landxml

from .common import _progress
from .resources import MEMORY_LIMIT_MIB, child_peak_rss

SURFACE_POINT_BYTES = 50  # one <P> line of a surface and its share of the breakline, about
SIZES_MB = (1, 4, 16)
GOAL_S = 5.0  # the 15 MB, 300 000-point design on an idle 2-core machine
_ROAD = (("straight", 400.0, 0.0, 0.0), ("clothoid", 60.0, 0.0, 0.004), ("circle", 250.0, 0.004, 0.004),
         ("clothoid", 60.0, 0.004, 0.0), ("straight", 300.0, 0.0, 0.0))
_ORIGIN = (512345.0, 5212345.0)


def write_design_file(path: Path, surface_points: int, name: str = "Haul road") -> Path:
    """A LandXML file with one alignment (a 1.07 km road, with a vertical profile) and a
    surface of `surface_points` points and a breakline through an eighth as many (before the
    alignment, as exporters put it) and a few CgPoints; about SURFACE_POINT_BYTES a surface point."""
    write_landxml(path, name, (0.0, 0.0, 0.3), _ROAD, origin=_ORIGIN)
    text = path.read_text(encoding="utf-8")
    head, tail = text.split("  <Alignments>", 1)
    profile = ('      <Profile name="FG"><ProfAlign name="FG">'
               + "".join(f"<PVI>{s:.1f} {100.0 + 0.01 * s:.3f}</PVI>" for s in range(0, 1000, 50))
               + "</ProfAlign></Profile>\n")
    tail = tail.replace("    </Alignment>", profile + "    </Alignment>", 1)
    cg = "".join(f'    <CgPoint name="{i}">{_ORIGIN[1] + i:.3f} {_ORIGIN[0] + i:.3f} 100.0</CgPoint>\n'
                 for i in range(20))

    def write(fh) -> None:
        fh.write(head.encode("utf-8"))
        fh.write(f'  <CgPoints>\n{cg}  </CgPoints>\n  <Surfaces>\n    <Surface name="EG">\n'
                 f'      <Definition surfType="TIN">\n        <Pnts>\n'.encode())
        side = max(1, math.isqrt(surface_points))
        for start in range(0, surface_points, 10_000):
            fh.write("".join(
                f'<P id="{i + 1}">{_ORIGIN[1] + (i // side) * 1.25:.2f} '
                f'{_ORIGIN[0] + (i % side) * 1.25:.2f} {100.0 + (i % 997) * 0.013:.2f}</P>\n'
                for i in range(start, min(start + 10_000, surface_points))).encode("ascii"))
        # a breakline of an eighth as many points: one element's text of many lines
        fh.write(b'        </Pnts>\n        <Breaklines><Breakline brkType="standard"><PntList3D>\n')
        for start in range(0, surface_points // 8, 10_000):
            fh.write("".join(f"{_ORIGIN[1] + i * 0.5:.2f} {_ORIGIN[0] + i * 0.25:.2f} 100.00\n"
                             for i in range(start, min(start + 10_000, surface_points // 8))
                             ).encode("ascii"))
        fh.write(b"        </PntList3D></Breakline></Breaklines>\n")
        fh.write(b"      </Definition>\n    </Surface>\n  </Surfaces>\n")
        fh.write(("  <Alignments>" + tail).encode("utf-8"))

    return atomic_write(path, write)


# Loads the file in a fresh interpreter and prints the seconds of the load alone and the peak
# RSS: the child's own (it is started from this small script, not forked from the bench).
_LOADER = """
import json, resource, sys, time
from core.trajectory import load_trajectory
t0 = time.perf_counter()
traj = load_trajectory(sys.argv[1])
seconds = time.perf_counter() - t0
print(json.dumps({"load_s": seconds, "length_m": traj.length_m,
                  "maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def time_load(path: Path) -> dict:
    """Seconds and peak RSS [MiB] of `load_trajectory(path)` in a child process."""
    out = subprocess.run([sys.executable, "-c", _LOADER, str(path)], capture_output=True, text=True)
    if out.returncode != 0:
        return {"error": (out.stderr.strip().splitlines() or ["?"])[-1]}
    got = json.loads(out.stdout)
    return {"load_s": got["load_s"], "length_m": got["length_m"],
            "peak_rss_mib": got["maxrss_kib"] / (2 ** 20 if sys.platform == "darwin" else 1024)}


def bench_landxml(tmp: Path) -> dict:
    """Load time and peak RSS of design files of 1, 4 and 16 MB and of a 300 000-point surface
    (about 15 MB, goal < GOAL_S s), and the s/MB of each step up in size (it grows with the
    file when the reading is not linear); then 100 MB of tiny elements, refused."""
    files = {f"{mb}_mb": mb * 2 ** 20 // SURFACE_POINT_BYTES for mb in SIZES_MB}
    files["surface_300k"] = 300_000
    rows: dict = {}
    for label, points in files.items():
        path = write_design_file(tmp / f"design-{label}.xml", points)
        mb = path.stat().st_size / 2 ** 20
        t0 = time.perf_counter()
        row = {"surface_points": points, "mb": round(mb, 2), **time_load(path)}
        row["wall_s"] = round(time.perf_counter() - t0, 2)
        if "load_s" in row:
            row["s_per_mb"] = round(row["load_s"] / mb, 4)
            row["load_s"] = round(row["load_s"], 3)
            row["peak_rss_mib"] = round(row["peak_rss_mib"], 1)
            _progress(f"landxml: {label}: {mb:.1f} MB in {row['load_s']:.2f} s "
                      f"({row['s_per_mb']:.3f} s/MB), peak RSS {row['peak_rss_mib']:.0f} MiB")
        else:
            _progress(f"landxml: {label}: {row['error']}")
        rows[label] = row
        path.unlink()
    # s/MB of each step up in size: about equal when linear (a fixed cost, the trajectory
    # built from the alignment, weighs on the small file's own s/MB)
    steps = {}
    for lo, hi in zip(SIZES_MB, SIZES_MB[1:]):
        a, b = rows[f"{lo}_mb"], rows[f"{hi}_mb"]
        if "load_s" in a and "load_s" in b:
            steps[f"{lo}_to_{hi}_mb"] = round((b["load_s"] - a["load_s"]) / (b["mb"] - a["mb"]), 4)
    tiny = _tiny_elements(tmp / "design-tiny-elements.xml")
    refused = child_peak_rss(["trajectory", "show", str(tiny)])
    tiny.unlink()
    _progress(f"landxml: 100 MB of tiny elements: exit {refused['exit_code']} in "
              f"{refused['wall_s']:.1f} s, peak RSS {refused['peak_rss_mib']:.0f} MiB")
    return {"files": rows, "goal_s": GOAL_S, "rss_limit_mib": MEMORY_LIMIT_MIB,
            "step_s_per_mb": steps, "tiny_elements_100_mb": refused}


def _tiny_elements(path: Path, mb: int = 100) -> Path:
    """`mb` MB of empty elements in a surface: refused at the byte limit (64 MiB), the time and
    memory it takes to get there."""
    def write(fh) -> None:
        fh.write(b"<LandXML><Surfaces><Surface>")
        block = b"<a/>" * (2 ** 20 // 4)
        for _ in range(mb):
            fh.write(block)
        fh.write(b"</Surface></Surfaces></LandXML>")

    return atomic_write(path, write)
