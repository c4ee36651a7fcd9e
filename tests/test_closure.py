"""Closure as a surveyor means it: a design whose end meets its start within [run] closure_tol_m and
closure_tol_rad is a closed loop, closed exactly by the smallest change of its elements, and the
change is shown and recorded. The done-when case: the 11 m oval as a design package writes it
(4 decimals, northing easting, Start/End/PI/Center, staStart 1000)."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from core.config import RunConfig, build_config
from core.trajectory import TrajectoryError, load_for_run, load_trajectory
from core.trajectory import closure as cl
from core.trajectory.closure import ClosureTolerance, close_chain, misclosure
from core.trajectory.landxml import read_landxml, write_landxml
from dozer_tui.cli import main

E0, N0 = 512345.678, 5212345.432  # projected coordinates, as a design package writes them
ANGLE_RAD = 0.7  # the oval turned, so no straight lies along a grid line
_NUMBER = re.compile(r"-?\d+\.\d+(?:[eE]-?\d+)?")


def design_package_file(path, name: str = "oval", decimals: int = 4, sta_start_m: float = 1000.0,
                        specs=None):
    """The design (the built-in oval by default) as a design package writes it: write_landxml's
    file (northing easting; Start, End, PI, Center; directions) with every number of the geometry
    rounded to `decimals` and the stationing from sta_start_m."""
    if specs is None:
        (_, _, th0), specs = load_trajectory(name).elements()
    else:
        th0 = 0.0
    write_landxml(path, name, (0.0, 0.0, th0 + ANGLE_RAD), specs, origin=(E0, N0))
    head, geometry = path.read_text().split("<CoordGeom>")

    def station(m):
        return f'staStart="{float(m.group(1)) + sta_start_m:.{decimals}f}"'

    head = re.sub(r'staStart="([^"]*)"', station, head)
    geometry = re.sub(r'staStart="([^"]*)"', station, geometry)
    geometry = _NUMBER.sub(lambda m: f"{float(m.group(0)):.{decimals}f}", geometry)
    path.write_text(head + "<CoordGeom>" + geometry)
    return path


def _exact_gap(traj):
    """(distance [m], heading [rad]) of the trajectory's end from its start, as its elements chain."""
    (e0, n0, th0), specs = traj.elements()
    gap_m, gap_rad, _ = misclosure((0.0, 0.0, th0), specs)
    return gap_m, gap_rad


def test_design_package_oval_is_closed_drivable_and_tracks_as_the_micrometre_one(tmp_path):
    coarse = design_package_file(tmp_path / "oval-4dp.xml", decimals=4)
    fine = design_package_file(tmp_path / "oval-6dp.xml", decimals=6)
    assert "<Start>5212" in coarse.read_text() and 'staStart="1000.0000"' in coarse.read_text()
    runs = {}
    for path in (coarse, fine):
        cfg = build_config(overrides={"run": {"trajectory": str(path), "laps": 2, "seed": 1}})
        traj = load_for_run(cfg)  # drivable: load_for_run refuses what is not
        assert traj.closed and len(traj.design.alignment.specs) == 8
        gap_m, gap_rad = _exact_gap(traj)
        assert gap_m < cl.EXACT_CLOSURE_M and abs(gap_rad) < cl.EXACT_CLOSURE_RAD
        assert traj.design.station_m(0.0) == 1000.0
        sessions = tmp_path / path.stem
        assert main(["--batch", "--trajectory", str(path), "--laps", "2", "--seed", "1",
                     "--sessions-dir", str(sessions)]) == 0
        (session,) = sessions.iterdir()
        summary = json.loads((session / "summary.json").read_text())
        manifest = json.loads((session / "manifest.json").read_text())
        runs[path.stem] = summary["true_rms_mm"]["all"]["total"], manifest["trajectory"], traj
    rms_coarse, record, traj = runs["oval-4dp"]
    rms_fine = runs["oval-6dp"][0]
    assert rms_fine > 0.0 and abs(rms_coarse - rms_fine) <= 0.05 * rms_fine
    # the 0.1 mm file closed by its lengths, every change far below the rounding, the radii kept
    closure = traj.closure
    assert closure.how == "lengths" and 1e-6 < closure.gap_m < 1e-3 and abs(closure.gap_rad) < 1e-3
    assert max(abs(c[2]) for c in closure.changes) < 1e-4
    assert all(c[3] == 0.0 for c in closure.changes)
    assert record["closed"] and record["closure"]["how"] == "lengths"
    assert record["closure"]["gap_m"] == pytest.approx(closure.gap_m)
    assert len(record["closure"]["changes"]) == len(closure.changes)


def test_show_reports_the_misclosure_and_the_element_changed(tmp_path, capsys):
    path = design_package_file(tmp_path / "oval.xml")
    assert main(["trajectory", "show", str(path)]) == 0
    out = capsys.readouterr().out
    traj = load_trajectory(str(path))
    n, kind, dl, _ = traj.closure.largest()
    assert re.search(r"closed        yes, within 1 mm / 1 mrad: the end was 0\.0\d+ mm and 0\.0\d+ mrad "
                     r"from the start", out)
    assert (f"closure       element lengths adjusted, the misclosure spread over them weighted by "
            f"length: at most {dl * 1e3:+.3g} mm (element {n}, {kind})") in out
    assert "drivable      yes" in out and "elements      8, LandXML alignment 'oval'" in out


def test_a_tolerance_of_zero_leaves_the_rounded_oval_open_and_says_why(tmp_path, capsys):
    path = design_package_file(tmp_path / "oval.xml")
    open_traj = load_trajectory(str(path), closure_tol=ClosureTolerance(0.0, 0.0))
    assert not open_traj.closed and open_traj.closure is None
    assert main(["trajectory", "show", str(path), "--closure-tol-m", "0"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"closed        no \(open: the end is 0\.0\d+ mm and 0\.0\d+ mrad from the start; a "
                     r"loop closes within 0 mm / 1 mrad, \[run\] closure_tol_m and closure_tol_rad\)", out)
    # a run refuses it, naming the design's station and the key that would close it
    toml = tmp_path / "exact.toml"
    toml.write_text("[run]\nclosure_tol_m = 0.0\n")
    cfg = build_config(config_file=toml, overrides={"run": {"trajectory": str(path)}})
    with pytest.raises(TrajectoryError, match=r"runs back over itself in the same direction at station "
                                              r"10\d\d\.\d{3} m .*a closure tolerance that admits it "
                                              r"\(\[run\] closure_tol_m"):
        load_for_run(cfg)


def test_an_exact_file_is_left_as_it_is_and_a_far_end_stays_open(tmp_path):
    (_, _, th0), specs = load_trajectory("oval").elements()
    exact = tmp_path / "exact.xml"
    write_landxml(exact, "oval", (0.0, 0.0, th0), specs)
    got = read_landxml(exact)
    assert got.alignment.closed and got.alignment.closure is None
    assert [s[1] for s in got.specs] == [s[1] for s in specs]  # bit for bit
    short = [*specs[:-1], (specs[-1][0], specs[-1][1], specs[-1][2], specs[-1][3])]
    short[0] = ("straight", specs[0][1] - 0.005, 0.0, 0.0)  # 5 mm missing: no loop
    cut = tmp_path / "cut.xml"
    write_landxml(cut, "cut", (0.0, 0.0, th0), short)
    traj = load_trajectory(str(cut))
    assert not traj.closed and traj.closure is None
    # within a tolerance that admits it, the same 5 mm are closed
    closed = load_trajectory(str(cut), closure_tol=ClosureTolerance(0.01, 0.01))
    assert closed.closed and closed.closure.gap_m == pytest.approx(0.005, rel=1e-6)
    assert _exact_gap(closed)[0] < cl.EXACT_CLOSURE_M


def test_lengths_that_cannot_close_it_change_the_curvatures_too():
    # two half circles of radii 0.2 mm apart: no change of lengths closes them
    r1, r2 = 1.0, 1.0002
    specs = [("circle", math.pi * r1, 1 / r1, 1 / r1), ("circle", math.pi * r2, 1 / r2, 1 / r2)]
    new, closure, closed = close_chain((0.0, 0.0, 0.0), specs, ClosureTolerance())
    assert closed and closure.how == "lengths and curvatures"
    gap_m, gap_rad, turns = misclosure((0.0, 0.0, 0.0), new)
    assert gap_m < cl.EXACT_CLOSURE_M and abs(gap_rad) < cl.EXACT_CLOSURE_RAD and turns == 1
    assert closure.gap_m == pytest.approx(2 * (r2 - r1), rel=1e-3)
    assert max(abs(c[3]) for c in closure.changes) < 1e-3  # radii change by well under a millimetre


def test_a_point_file_whose_last_point_nearly_repeats_the_first_is_closed(tmp_path, capsys):
    p = load_trajectory("oval").points(0.1)
    e, n = E0 + p["e_m"], N0 + p["n_m"]
    e, n = np.append(e, e[0] + 0.0003), np.append(n, n[0])  # the first point again, 0.3 mm off
    path = tmp_path / "survey.txt"
    path.write_text("".join(f"{a:.4f} {b:.4f}\n" for a, b in zip(e, n)))
    traj = load_trajectory(str(path))
    assert traj.closed and traj.closure.how == "repeated point"
    assert traj.closure.line == len(e) and traj.closure.gap_m == pytest.approx(3e-4, abs=2e-7)
    assert traj.design.alignment.n_points == len(e) - 1
    assert main(["trajectory", "show", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"within 1 mm / 1 mrad: the last point (line {len(e)}) is 0.3 mm from the first" in out
    assert "closure       the last point taken as the first repeated, and dropped" in out


def test_our_export_with_a_rounded_repeat_of_its_first_point_is_closed(tmp_path):
    traj = load_trajectory("oval")
    csv = traj.csv_text(0.1).splitlines()
    s0, e0, n0, h0, k0, seg = csv[1].split(",")
    last = f"{traj.length_m:.9f},{float(e0) - 0.0002:.9f},{n0},{float(h0) + 2 * math.pi:.9f},{k0},{seg}"
    path = tmp_path / "export.csv"
    path.write_text("\n".join([*csv, last]) + "\n")
    got = load_trajectory(str(path))
    assert got.closed and got.closure.how == "repeated point"
    assert got.closure.gap_rad == pytest.approx(0.0, abs=1e-9)
    assert got.length_m == pytest.approx(traj.length_m, abs=1e-9)


def test_the_defaults_are_the_config_defaults_and_keys_have_ranges():
    assert (RunConfig.closure_tol_m, RunConfig.closure_tol_rad) == (cl.CLOSURE_TOL_M, cl.CLOSURE_TOL_RAD)
    with pytest.raises(Exception, match=r"run\.closure_tol_m"):
        build_config(overrides={"run": {"closure_tol_m": 1.0}})
