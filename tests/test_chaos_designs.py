"""Design files under accident and attack (the companion of test_chaos_files.py): a LandXML file
is read in one pass that skips what it does not use (a big surface costs no nodes and keeps no
text), every number in it must be finite, an alignment is bounded in elements, turns and length
before anything is evaluated along it (a few hundred bytes must not allocate gigabytes), a point
file declaring its point count is refused when cut at a line end, and every refused input stays
under the memory bound, measured in a child process of its own."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import subprocess
import sys
import tracemalloc
import warnings
from pathlib import Path

import pytest

import core.trajectory.landxml as landxml
from core.trajectory import load_trajectory
from core.trajectory.export import export_csv
from core.trajectory.geometry import MAX_PATH_ENV, TrajectoryError
from core.trajectory.landxml import MAX_ELEMENTS, LandXMLError, read_landxml, write_landxml
from dozer_tui.benchmarks.designs import write_design_file
from dozer_tui.benchmarks.resources import MEMORY_LIMIT_MIB
from dozer_tui.cli import main

ROOT = Path(__file__).resolve().parent.parent
ORIGIN = (512345.0, 5212345.0)
ROAD = [("straight", 50.0, 0.0, 0.0), ("clothoid", 10.0, 0.0, 0.02), ("circle", 20.0, 0.02, 0.02)]


def _cli(*args: str) -> tuple[int, str]:
    """`dozer-tui ARGS` in this process with every warning an error: (status, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with warnings.catch_warnings(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        warnings.simplefilter("error")
        status = main(list(args))
    return status, err.getvalue()


def _road(tmp_path: Path, name: str = "road.xml") -> Path:
    """A line, a clothoid and an arc (line 7, 8 and 9 of the file; the alignment on line 5)."""
    path = tmp_path / name
    write_landxml(path, "road", (0.0, 0.0, 0.3), ROAD, origin=ORIGIN)
    return path


def _line_of(text: str, needle: str) -> int:
    return next(i for i, s in enumerate(text.splitlines(), 1) if needle in s)


def _one_element(tmp_path: Path, element: str, name: str = "one.xml") -> Path:
    """A LandXML file whose alignment is `element` (one line of XML, on line 4)."""
    path = tmp_path / name
    path.write_text('<?xml version="1.0"?>\n<LandXML version="1.2"><Alignments>\n'
                    '<Alignment name="A"><CoordGeom>\n' + element + '\n'
                    '</CoordGeom></Alignment></Alignments></LandXML>\n')
    return path


LONG_LINE = '<Line length="50000"><Start>0 0</Start><End>50000 0</End></Line>'
MANY_TURNS_CURVE = ('<Curve rot="ccw" radius="1" length="6283.185307"><Start>0 0</Start>'
                    '<Center>1 0</Center><End>0 0</End></Curve>')
MANY_TURNS_SPIRAL = ('<Spiral rot="cw" spiType="clothoid" radiusStart="INF" radiusEnd="1e-6" '
                     'length="1000"><Start>0 0</Start><PI>0 1</PI><End>0 2</End></Spiral>')


# ---------------------------------------------------------------- streaming, skipping, linear

def test_a_big_surface_still_gives_the_right_alignment(tmp_path):
    plain = read_landxml(write_design_file(tmp_path / "plain.xml", 0))
    big = write_design_file(tmp_path / "big.xml", 30_000)
    assert big.stat().st_size > 1.4e6
    for got in (read_landxml(big), read_landxml(big, alignment="Haul road")):
        assert got.name == "Haul road" and got.specs == plain.specs
        assert got.start == plain.start and got.origin == plain.origin
    assert load_trajectory(str(big)).digest() == load_trajectory(str(tmp_path / "plain.xml")).digest()


def test_a_surface_builds_no_nodes(tmp_path, monkeypatch):
    """The reader built a node (a dict and a list) for each of the surface's 30 000 points."""
    built = []

    class Counted(landxml._Node):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            built.append(self.tag)

    monkeypatch.setattr(landxml, "_Node", Counted)
    assert read_landxml(write_design_file(tmp_path / "big.xml", 30_000)).name == "Haul road"
    assert "Line" in built  # counted: the reader builds through landxml._Node
    # the root, Units and its unit, Alignments, Alignment, CoordGeom, 5 elements and their points
    assert len(built) <= 6 + 5 * 4, sorted(set(built))
    assert not {"P", "Surface", "PntList3D", "Profile", "PVI", "CgPoint"} & set(built)


@pytest.mark.parametrize("where", ["surface", "profile"])
def test_a_4_mb_text_is_read_without_being_kept(tmp_path, where):
    """4 MB of breakline points in one element, outside or inside the alignment: the reader
    held the file, its decoded text and the element's text (> 12 MB), and joined the text one
    line at a time (quadratic)."""
    text = "".join(f"{5212345 + i * 0.5:.2f} {512345 + i * 0.25:.2f} 100.00\n" for i in range(4 * 2**20 // 28))
    path = _road(tmp_path)
    doc = path.read_text()
    if where == "surface":
        doc = doc.replace("  <Alignments>", f"  <Surfaces><Surface name='EG'><Definition><Breaklines>"
                                            f"<Breakline><PntList3D>{text}</PntList3D></Breakline>"
                                            f"</Breaklines></Definition></Surface></Surfaces>\n  <Alignments>")
    else:
        doc = doc.replace("    </Alignment>", f"<Profile><ProfSurf><PntList2D>{text}</PntList2D>"
                                               f"</ProfSurf></Profile></Alignment>")
    path.write_text(doc)
    assert path.stat().st_size > 4 * 2**20
    tracemalloc.start()
    try:
        got = read_landxml(path)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert [s[0] for s in got.specs] == ["straight", "clothoid", "circle"]
    assert peak < 2 * 2**20, f"{peak / 2**20:.1f} MiB traced"  # half the file


def test_a_point_with_megabytes_of_text_is_refused_naming_its_line(tmp_path):
    path = _road(tmp_path)
    doc = path.read_text()
    doc = doc.replace("<Start>5212345.0 512345.0</Start>", "<Start>5212345.0 512345.0" + " " * 2**22 + "</Start>")
    path.write_text(doc)
    with pytest.raises(LandXMLError, match=r"road.xml:7: <Start> holds more than 1024 characters"):
        read_landxml(path)


def test_a_doctype_is_refused_while_streaming_and_nothing_is_expanded(tmp_path):
    path = tmp_path / "late.xml"
    path.write_text("<?xml version='1.0'?>\n" + "<!-- padding -->\n" * 100_000
                    + "<!DOCTYPE LandXML [<!ENTITY a 'aaaa'>]>\n<LandXML>&a;</LandXML>\n")
    with pytest.raises(LandXMLError, match=r"late.xml:100002: a DOCTYPE declaration is not accepted"):
        read_landxml(path)


# ------------------------------------------------------------------------------- finite numbers

@pytest.mark.parametrize("old, new, line, words", [
    ('length="50.0"', 'length="INF"', 7, "length='INF' is not a finite number"),
    ('staStart="0.0">', 'staStart="INF">', 5, "staStart='INF' is not a finite number"),
    ('length="20.0"', 'length="nan"', 9, "length='nan' is not a finite number"),
    ('radius="50.0"', 'radius="1e400"', 9, "radius='1e400' is not a finite number"),
    ('radiusEnd="50.0"', 'radiusEnd="NaN"', 8, "radiusEnd='NaN' is not a finite number"),
    ('radiusStart="INF"', 'radiusStart="-INF"', 8, "radiusStart='-INF' is not a finite number"),
    ('<Line dir="-1.2707963267948965"', '<Line dir="nan"', 7, "dir='nan' is not a finite direction"),
    ('<Start>5212345.0 512345.0</Start>', '<Start>nan 512345.0</Start>', 7,
     "<Start> holds a coordinate that is not a finite number"),
    ('<End>5212359.776010333 512392.7668244563</End></Line>', '<End>5212359.7 1e999</End></Line>', 7,
     "<End> holds a coordinate that is not a finite number"),
])
def test_a_number_that_is_not_finite_is_refused_naming_file_line_and_attribute(tmp_path, old, new,
                                                                                line, words):
    path = _road(tmp_path)
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))
    status, err = _cli("trajectory", "show", str(path))
    assert status == 2, err
    assert len(err.strip().splitlines()) == 1 and f"{path}:{line}:" in err and words in err, err


@pytest.mark.parametrize("value", ["inf", "-Infinity", "nan", "1e400"])
def test_a_point_file_number_that_is_not_finite_is_refused(tmp_path, value):
    path = tmp_path / "points.txt"
    path.write_text(f"0 0\n1 0\n2 {value}\n3 0.1\n")
    status, err = _cli("trajectory", "show", str(path))
    assert status == 2, err
    assert len(err.strip().splitlines()) == 1 and f"{path}:3: column 2 (n): non-finite" in err, err


# ------------------------------------------------------------------- bounds before allocating

@pytest.mark.parametrize("element, words", [
    (LONG_LINE, "of 50000 m makes the alignment 50 km long, more than the 10 km a trajectory may "
                f"have (set {MAX_PATH_ENV} to raise it)"),
    (MANY_TURNS_CURVE, "<Curve> turns 1e+03 times (length 6283.19 m, radius down to 1 m): more than "
                       "the 100 turns an element may make"),
    (MANY_TURNS_SPIRAL, "<Spiral> turns 1.59e+08 times"),
])
def test_a_few_hundred_bytes_of_huge_geometry_are_refused_naming_the_element(tmp_path, element, words):
    path = _one_element(tmp_path, element)
    assert path.stat().st_size < 400
    status, err = _cli("trajectory", "show", str(path))
    assert status == 2, err
    assert len(err.strip().splitlines()) == 1 and f"{path}:4:" in err and words in err, err


def test_the_alignment_length_is_refused_at_the_element_that_passes_the_limit(tmp_path):
    lines = "\n".join(f'<Line><Start>0 {i * 1000}</Start><End>0 {(i + 1) * 1000}</End></Line>'
                      for i in range(11))
    path = _one_element(tmp_path, lines)
    with pytest.raises(LandXMLError, match=r"one.xml:14: <Line> of 1000 m makes the alignment 11 km long"):
        read_landxml(path)


def test_the_length_limit_is_raised_or_lowered_by_its_variable(tmp_path, monkeypatch):
    path = _road(tmp_path)
    monkeypatch.setenv(MAX_PATH_ENV, "0.07")
    with pytest.raises(LandXMLError, match=r"road.xml:9: .* 0.08 km long, more than the 0.07 km .*"
                                           + MAX_PATH_ENV):
        read_landxml(path)
    monkeypatch.setenv(MAX_PATH_ENV, "0.08")
    assert read_landxml(path).alignment.length_m == pytest.approx(80.0)
    monkeypatch.setenv(MAX_PATH_ENV, "lots")
    with pytest.raises(TrajectoryError, match=f"{MAX_PATH_ENV}='lots': expected a positive number"):
        read_landxml(path)


def test_too_many_elements_are_refused_while_parsing(tmp_path):
    lines = "\n".join('<Line><Start>0 0</Start><End>0 1</End></Line>' for _ in range(MAX_ELEMENTS + 1))
    path = _one_element(tmp_path, lines)
    with pytest.raises(LandXMLError, match=rf"one.xml:{MAX_ELEMENTS + 4}: more than {MAX_ELEMENTS} "
                                           rf"geometry elements"):
        read_landxml(path)


def test_a_point_file_longer_than_the_limit_is_refused_before_fitting(tmp_path):
    path = tmp_path / "far.txt"
    path.write_text("0 0\n4000 0\n8000 10\n12000 0\n")
    status, err = _cli("trajectory", "show", str(path))
    assert status == 2, err
    assert f"{path}:4: by this point the path is longer than the 10 km" in err, err


def test_an_export_finer_than_a_point_file_holds_is_refused_before_sampling(tmp_path):
    with pytest.raises(TrajectoryError, match="more than the 200000 a point file may hold"):
        export_csv(load_trajectory("oval"), tmp_path / "fine.csv", spacing_m=1e-5)
    assert not (tmp_path / "fine.csv").exists()


# ------------------------------------------------------------------- a declared point count

def test_an_export_cut_at_a_line_end_is_refused_not_read_shorter(tmp_path):
    whole = tmp_path / "whole.csv"
    export_csv(load_trajectory("oval"), whole)
    lines = whole.read_text().splitlines(keepends=True)
    count = int(re.fullmatch(r"# point_count: (\d+)\n", lines[1]).group(1))
    assert count == len(lines) - 2 and load_trajectory(str(whole)).closed
    cut = tmp_path / "cut.csv"
    cut.write_text("".join(lines[:len(lines) // 3]))  # at a line end: every row whole
    status, err = _cli("trajectory", "show", str(cut))
    assert status == 2, err
    assert f"{cut}:2: declares {count} points, the file has {len(lines) // 3 - 2}" in err, err
    longer = tmp_path / "longer.csv"  # a row added by hand, the declaration left as it was
    s_last, rest = lines[-1].split(",", 1)
    longer.write_text("".join(lines) + f"{float(s_last) + 0.05:.9f},{rest}")
    with pytest.raises(TrajectoryError, match=f"longer.csv:2: declares {count} points, the file "
                                              f"has {count + 1}"):
        load_trajectory(str(longer))


def test_a_file_without_the_declaration_loads_as_before(tmp_path):
    whole = tmp_path / "whole.csv"
    export_csv(load_trajectory("oval"), whole)
    lines = [ln for ln in whole.read_text().splitlines(keepends=True) if not ln.startswith("#")]
    old = tmp_path / "old.csv"
    old.write_text("".join(lines[:len(lines) // 3]))
    assert load_trajectory(str(old)).length_m < load_trajectory("oval").length_m / 2
    bad = tmp_path / "bad.csv"
    bad.write_text(lines[0] + "# point_count: many\n" + "".join(lines[1:]))
    with pytest.raises(TrajectoryError, match=r"bad.csv:2: point_count 'many' is not a whole number"):
        load_trajectory(str(bad))


# ----------------------------------------------------------- peak RSS of every refused input

def _rss_cases(tmp: Path) -> dict[str, list[str]]:
    many = "\n".join('<Line><Start>0 0</Start><End>0 1</End></Line>' for _ in range(MAX_ELEMENTS + 1))
    fat_point = _road(tmp, "fat-point.xml")
    fat_point.write_text(fat_point.read_text().replace("<Start>5212345.0 512345.0</Start>",
                                                       "<Start>1 2" + " " * 2**22 + "</Start>"))
    over = tmp / "over-64-mib.xml"
    with open(over, "wb") as fh:
        fh.write(b"<LandXML>")
        for _ in range(65):
            fh.write(b" " * 2**20)
        fh.write(b"</LandXML>")
    far = tmp / "far.txt"
    far.write_text("0 0\n40000 0\n80000 10\n120000 0\n")
    zero_link = tmp / "zero.txt"
    zero_link.symlink_to("/dev/zero")
    sweep = ["sweep", "--param", "prism_offset_m=0.05", "--laps", "1", "--out", str(tmp / "sweep")]
    show = ["trajectory", "show"]
    return {
        "long Line": [*show, str(_one_element(tmp, LONG_LINE, "long.xml"))],
        "many-turn Curve": [*show, str(_one_element(tmp, MANY_TURNS_CURVE, "curve.xml"))],
        "many-turn Spiral": [*show, str(_one_element(tmp, MANY_TURNS_SPIRAL, "spiral.xml"))],
        "too many elements": [*show, str(_one_element(tmp, many, "many.xml"))],
        "4 MiB in a point": [*show, str(fat_point)],
        "LandXML over 64 MiB": [*show, str(over)],
        "point file of 120 km": ["--batch", "--trajectory", str(far), "--sessions-dir", str(tmp / "s")],
        "/dev/zero": [*show, "/dev/zero"],
        "link to /dev/zero": ["--batch", "--trajectory", str(zero_link), "--sessions-dir", str(tmp / "s")],
        "10^9 seeds": [*sweep, "--seeds", "0-1000000000"],
        "10^8 values": ["sweep", "--param", "run.speed_mps=0.01:0.1:1e-9", "--laps", "1",
                        "--out", str(tmp / "sweep")],
        "10^6 runs": ["sweep", "--param", "run.max_lateral_deviation_m=0.001:1:0.001", "--seeds", "1-1000",
                      "--laps", "1", "--out", str(tmp / "sweep")],
    }


# One interpreter imports the program once, then forks a child per case and reads the child's
# own peak RSS from wait4: a fresh `python -m dozer_tui` a case (child_peak_rss, as the bench
# measures) costs seconds of imports each. The child starts at its parent's RSS, so the figure
# is an upper bound of a fresh process's.
_FORKING = """
import json, os, sys
from dozer_tui.cli import main
out = {}
for name, args in json.loads(sys.argv[1]).items():
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
        os.dup2(w, 2)
        try:
            code = main(args)
        except BaseException as exc:
            print(f"internal error: {exc!r}", file=sys.stderr)
            code = 99
        sys.stderr.flush()
        os._exit(code if isinstance(code, int) else 1)
    os.close(w)
    with os.fdopen(r, "rb") as fh:
        err = fh.read().decode(errors="replace")
    _, status, usage = os.wait4(pid, 0)
    out[name] = {"exit_code": os.waitstatus_to_exitcode(status), "stderr": err,
                 "peak_rss_mib": usage.ru_maxrss / 1024}
print(json.dumps(out))
"""


def _peak_rss_each(cases: dict[str, list[str]]) -> dict[str, dict]:
    got = subprocess.run([sys.executable, "-c", _FORKING, json.dumps(cases)], capture_output=True,
                         text=True, timeout=600, cwd=ROOT)
    assert got.returncode == 0, got.stderr
    return json.loads(got.stdout)


@pytest.mark.skipif(not hasattr(os, "wait4"), reason="wait4 (the child's own peak RSS) is POSIX")
def test_every_refused_input_stays_under_the_memory_bound(tmp_path):
    """Each in a child process of its own: refused with exit 2 and one line, under
    MEMORY_LIMIT_MIB. Before: gigabytes and a MemoryError for the geometry, 2.8 GB for
    /dev/zero, 5 GB for the 1e-9 range."""
    rows = _peak_rss_each(_rss_cases(tmp_path))
    report = "\n".join(f"{name}: {row['peak_rss_mib']:.0f} MiB, exit {row['exit_code']}, "
                       f"{row['stderr'].strip()[:160]}" for name, row in rows.items())
    assert len(rows) == 12, report
    for row in rows.values():
        err = row["stderr"].strip()
        assert row["exit_code"] == 2 and len(err.splitlines()) == 1, report
        assert "internal error" not in err and "Traceback" not in err, report
        assert row["peak_rss_mib"] < MEMORY_LIMIT_MIB, report
