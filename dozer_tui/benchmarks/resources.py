"""The bench's resource sections: `memory` (peak RSS of runs in child processes of their own),
`pointfile` (loading a 200 000-point survey) and `report` (writing a session's report).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from core.config import build_config
from core.trajectory import load_trajectory

from ..assembly import run_simulated
from .common import SEEDS, _progress

# ---- pointfile: loading a long surveyed path ----------------------------------------------------


def bench_point_file(tmp: Path, points: int = 200_000) -> dict:
    """Seconds to load (read and fit) a 5.5 km open road of lines, clothoids and arcs in projected
    coordinates, surveyed as `points` E N points rounded to 1 mm (goal: < 10 s)."""
    import numpy as np

    from core.trajectory.pieces import PieceGeometry, chain

    specs = [("straight", 1500.0, 0.0, 0.0), ("clothoid", 100.0, 0.0, 0.005), ("circle", 800.0, 0.005, 0.005),
             ("clothoid", 100.0, 0.005, 0.0), ("straight", 1500.0, 0.0, 0.0), ("clothoid", 100.0, 0.0, -0.004),
             ("circle", 900.0, -0.004, -0.004), ("clothoid", 100.0, -0.004, 0.0), ("straight", 400.0, 0.0, 0.0)]
    road = PieceGeometry(chain((512345.0, 5212345.0, 0.3), specs))
    x, y, _, _ = road.eval(np.linspace(0.0, road.length, points))
    path = tmp / "road-200k.txt"
    np.savetxt(path, np.column_stack([x, y]), fmt="%.3f")
    t0 = time.perf_counter()
    traj = load_trajectory(str(path))
    load_s = time.perf_counter() - t0
    fit = traj.design.alignment
    _progress(f"pointfile: {points} points loaded in {load_s:.1f} s, {len(fit.specs)} elements")
    return {"points": points, "load_s": round(load_s, 2), "goal_s": 10.0,
            "elements": [kind for kind, *_ in fit.specs], "fit_rms_mm": round(fit.rms_m * 1e3, 3)}


# ---- memory: peak RSS of a run, measured in a child process ------------------------------------


MEMORY_LIMIT_MIB = 300.0


BIG_POINT_FILE_LINES = 10 ** 6


# Runs the command and prints its exit code and its peak RSS. On Linux a child inherits its
# parent's peak RSS across fork and exec, so the command is started from this small launcher, not
# from the bench process (hundreds of MiB after the other sections).
_RSS_LAUNCHER = """
import json, resource, subprocess, sys
with open(sys.argv[1], "w", encoding="utf-8") as err:
    code = subprocess.call(sys.argv[2:], stdout=subprocess.DEVNULL, stderr=err)
print(json.dumps({"exit_code": code,
                  "maxrss": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}))
"""


def child_peak_rss(args: list[str]) -> dict:
    """Run `dozer-tui ARGS` in a child process and report its own peak resident memory (not this
    process's), its exit code, wall time and the last line it wrote to stderr."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="dozer-rss-") as tmpdir:
        err_path = Path(tmpdir) / "stderr.txt"
        out = subprocess.run([sys.executable, "-c", _RSS_LAUNCHER, str(err_path), sys.executable,
                              "-m", "dozer_tui", *args], capture_output=True, text=True,
                             check=True)
        lines = err_path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    got = json.loads(out.stdout)
    # ru_maxrss: KiB on Linux, bytes on macOS
    rss_mib = got["maxrss"] / (2 ** 20 if sys.platform == "darwin" else 1024)
    return {"peak_rss_mib": round(rss_mib, 1), "within_limit": rss_mib <= MEMORY_LIMIT_MIB,
            "exit_code": got["exit_code"], "wall_s": round(time.perf_counter() - t0, 2),
            "last_stderr_line": lines[-1] if lines else ""}


def _big_point_file(path: Path, lines: int = BIG_POINT_FILE_LINES) -> Path:
    """A closed 2 m-radius circle as `lines` points "E N" at full precision (rounded points that
    close would give the spline a noisy curvature)."""
    import numpy as np

    a = np.linspace(0.0, 2.0 * math.pi, lines, endpoint=False)
    np.savetxt(path, np.column_stack([2.0 * np.cos(a), 2.0 * np.sin(a)]), fmt="%.15f")
    return path


def bench_memory(tmp: Path) -> dict:
    """Peak RSS of a 4-lap batch run on the oval and of a 1-lap run on a 10^6-line point file,
    each <= MEMORY_LIMIT_MIB. Exit code 2 on the point file: the loader refused it (bad input),
    and the figure is the memory it took to get there."""
    points = _big_point_file(tmp / "points-1e6.txt")
    runs = {
        "four_laps": ["--batch", "--laps", "4", "--seed", str(SEEDS[0])],
        "point_file_1e6_lines": ["--batch", "--laps", "1", "--trajectory", str(points)],
    }
    out: dict = {"limit_mib": MEMORY_LIMIT_MIB, "point_file_lines": BIG_POINT_FILE_LINES}
    for name, args in runs.items():
        row = child_peak_rss([*args, "--sessions-dir", str(tmp / f"memory-{name}")])
        row["outcome"] = {0: "completed", 2: "refused"}.get(row["exit_code"], "not completed")
        out[name] = row
        _progress(f"memory: {name}: {row['peak_rss_mib']} MiB ({row['outcome']})")
    return out


# ---- report: the figures and report.md of a 4-lap session ---------------------------------------


def bench_report(tmp: Path, warm_runs: int = 3) -> dict:
    """Seconds to write the report of one simulated 4-lap oval session: `dozer-tui sessions
    report` in a fresh process (interpreter, imports, figures, report.md), then `write_report`
    in this process, the first call (matplotlib imported) and the median of `warm_runs` more,
    with the median time of each figure."""
    import statistics
    import subprocess

    cfg = build_config("nominal", overrides={"run": {"seed": SEEDS[0], "laps": 4}})
    result, summary, path = run_simulated(cfg, tmp / "report-sessions")
    if result.status != "completed":
        return {"status": result.status, "reason": result.reason}
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "dozer_tui", "sessions", "report", str(path),
                           "--out", str(tmp / "report-cli")], capture_output=True, text=True)
    cli_s = time.perf_counter() - t0
    if proc.returncode != 0:
        return {"status": "failed", "reason": (proc.stderr or proc.stdout).strip()[-300:]}

    import core.report as report_module
    from core.report import write_report

    timed: dict[str, list[float]] = {}
    originals = {name: getattr(report_module, name)
                 for name in ("figure_8", "figure_9", "track_map", "histograms")}

    def timing(name, draw):
        def wrapper(*args, **kwargs):
            t = time.perf_counter()
            try:
                return draw(*args, **kwargs)
            finally:
                timed.setdefault(name, []).append(time.perf_counter() - t)
        return wrapper

    t0 = time.perf_counter()
    write_report(path, out_dir=tmp / "report-cold")
    cold_s = time.perf_counter() - t0
    warm = []
    try:
        for name, draw in originals.items():  # write_report calls the names it imported
            setattr(report_module, name, timing(name, draw))
        for i in range(warm_runs):
            t0 = time.perf_counter()
            write_report(path, out_dir=tmp / f"report-warm-{i}")
            warm.append(time.perf_counter() - t0)
    finally:
        for name, draw in originals.items():
            setattr(report_module, name, draw)
    return {"laps": 4, "samples": summary.get("samples"),
            "cli_s": round(cli_s, 2), "in_process_cold_s": round(cold_s, 2),
            "in_process_warm_median_s": round(statistics.median(warm), 2),
            "in_process_warm_min_s": round(min(warm), 2),  # the least disturbed by other load
            "figure_median_s": {k: round(statistics.median(v), 3) for k, v in timed.items()}}
