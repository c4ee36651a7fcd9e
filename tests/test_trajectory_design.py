"""Trajectories from the lab's own designs: point files fitted with lines, clothoids and arcs,
LandXML in and out through `load_trajectory` and the CLI, and the drivability checks at load,
each refusal with its message."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from core.config import build_config
from core.trajectory import TrajectoryError, load_for_run, load_trajectory, pointfile
from core.trajectory.landxml import write_landxml
from dozer_tui.cli import main

ANGLE_RAD = 0.7  # an arbitrary rotation of the survey frame
E0, N0 = 512345.0, 5212345.0  # projected coordinates
FULL = os.environ.get("DOZER_TUI_FULL_ALIGNMENT") == "1"
heavy = pytest.mark.skipif(not FULL, reason="slow fit: set DOZER_TUI_FULL_ALIGNMENT=1 to run it")


def _rotated_design(tmp_path, name: str, angle_rad: float = ANGLE_RAD):
    """The built-in as an exact LandXML design, rotated and shifted to projected coordinates."""
    (_, _, th0), specs = load_trajectory(name).elements()
    path = tmp_path / f"{name}-design.xml"
    write_landxml(path, name, (0.0, 0.0, th0 + angle_rad), specs, origin=(E0, N0))
    return path


def _surveyed(tmp_path, name: str, rounding_m: float = 1e-3, spacing_m: float = 0.1,
              angle_rad: float = ANGLE_RAD):
    """The built-in's points every spacing_m, rotated, shifted and rounded, as an E N file."""
    p = load_trajectory(name).points(spacing_m)
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    e = np.round((E0 + c * p["e_m"] - s * p["n_m"]) / rounding_m) * rounding_m
    n = np.round((N0 + s * p["e_m"] + c * p["n_m"]) / rounding_m) * rounding_m
    return _write_points(tmp_path / f"{name}-survey.txt", e, n)


def _write_points(path, e, n, decimals: int = 4):
    path.write_text("".join(f"{a:.{decimals}f} {b:.{decimals}f}\n" for a, b in zip(e, n)))
    return path


def _load(path, **run):
    return load_for_run(build_config(overrides={"run": {"trajectory": str(path), **run}}))


# -- point files come back as their elements --------------------------------------------------------


def _joints(design):
    """(kind, start E, start N, k0) of each element of a design's alignment, absolute."""
    a = design.alignment
    x, y, _, _ = a.evaluate(a.element_starts_m()[:-1])
    return [(kind, a.origin_e_m + xi, a.origin_n_m + yi, k0) for (kind, _, k0, _), xi, yi in zip(a.specs, x, y)]


def _merged_joints(traj):
    """As `_joints` for a built-in's design, the element its start splits joined again."""
    joints = _joints(traj.design)
    specs = traj.design.alignment.specs
    if specs[0][0] == specs[-1][0] == "circle" and specs[0][2] == specs[-1][2]:
        last = joints.pop()
        joints[0] = last
    return joints


@pytest.mark.parametrize("name, angle_rad", [("oval", ANGLE_RAD), ("oval", 0.0), ("eight", ANGLE_RAD),
                                             pytest.param("kidney", ANGLE_RAD, marks=heavy),
                                             # a short clothoid once came back as a second arc:
                                             pytest.param("kidney", math.radians(15), marks=heavy),
                                             # the concave turn once came back as one arc:
                                             pytest.param("kidney", math.radians(75), marks=heavy)])
def test_surveyed_builtin_comes_back_as_its_elements(tmp_path, name, angle_rad):
    """Rotated (or not: rounding along axis-parallel straights is the harder case), shifted to
    projected coordinates, rounded to 1 mm."""
    got = _load(_surveyed(tmp_path, name, angle_rad=angle_rad))
    want = load_trajectory(str(_rotated_design(tmp_path, name, angle_rad)))
    fit, truth = _joints(got.design), _merged_joints(want)
    assert len(fit) == len(truth), [f[0] for f in fit]
    kinds = [t[0] for t in truth]
    shifts = [r for r in range(len(fit)) if [f[0] for f in fit[r:] + fit[:r]] == kinds]
    assert shifts, ([f[0] for f in fit], kinds)
    best = min(shifts, key=lambda r: math.hypot(fit[r][1] - truth[0][1], fit[r][2] - truth[0][2]))
    for f, t in zip(fit[best:] + fit[:best], truth):
        assert math.hypot(f[1] - t[1], f[2] - t[2]) < 0.1  # boundaries
        if t[0] == "circle":
            assert abs(1 / f[3] - 1 / t[3]) < 0.01 / abs(t[3])  # radii
    assert got.length_m == pytest.approx(want.length_m, abs=0.01)
    assert got.start_pose()[:2] == pytest.approx(want.start_pose()[:2], abs=2e-3)  # the first point
    assert got.design.alignment.rms_m < 0.5e-3 and got.design.worst_line >= 1
    assert got.samples.x.max() > E0  # in the file's frame


def test_fitted_oval_tracks_like_its_exact_design(tmp_path):
    """Same seed, same frame, one lap: the fitted oval within 5 % of the exact design's RMS."""
    from dozer_tui.assembly import run_simulated

    rms = {}
    for kind, path in (("design", _rotated_design(tmp_path, "oval")), ("fit", _surveyed(tmp_path, "oval"))):
        cfg = build_config(overrides={"run": {"trajectory": str(path), "laps": 1, "excluded_laps": [],
                                              "seed": 3}})
        result, summary, _ = run_simulated(cfg, tmp_path / kind)
        rms[kind] = (summary["rms_mm"]["all"]["total"], summary["true_rms_mm"]["all"]["total"])
    for got, want in zip(rms["fit"], rms["design"]):
        assert abs(got - want) <= 0.05 * want, rms


def test_export_columns_are_read_as_they_are(tmp_path):
    dest = tmp_path / "kidney.csv"
    assert main(["trajectory", "export", "kidney", str(dest)]) == 0
    back = load_trajectory(str(dest))
    assert back.design is None and back.digest() == load_trajectory("kidney").digest()


# -- LandXML through load_trajectory and the CLI ----------------------------------------------------


@pytest.mark.parametrize("name", ["oval", "eight", "kidney"])
def test_landxml_export_and_load_round_trip(tmp_path, name, capsys):
    dest = tmp_path / f"{name}.xml"
    assert main(["trajectory", "export", name, str(dest)]) == 0
    back = load_trajectory(str(dest))
    builtin = load_trajectory(name)
    assert back.closed and back.digest() == builtin.digest()
    s = np.linspace(0.0, builtin.length_m, 777)
    e0, n0, _ = builtin.pose_at(s)
    e1, n1, _ = back.pose_at(s)
    assert np.max(np.hypot(e1 - e0, n1 - n0)) < 1e-9


def two_alignments(tmp_path):
    """A LandXML file with the oval twice, as alignments "A" and "B", in projected coordinates."""
    a, two = tmp_path / "a.xml", tmp_path / "two.xml"
    (_, _, th0), specs = load_trajectory("oval").elements()
    write_landxml(a, "A", (0.0, 0.0, th0), specs, origin=(E0, N0))
    text = a.read_text()
    body = text[text.index("<Alignment "):text.index("</Alignments>")]
    two.write_text(text.replace("</Alignments>", body.replace('name="A"', 'name="B"') + "</Alignments>"))
    return two


def test_landxml_alignment_by_name_and_show(tmp_path, capsys):
    b = two_alignments(tmp_path)
    assert _load(b, alignment="B").name == "B"
    assert main(["trajectory", "show", str(b), "--alignment", "A"]) == 0
    out = capsys.readouterr().out
    assert "8, LandXML alignment 'A'" in out and "R 0.750 L" in out and "A 0.612" in out
    assert main(["trajectory", "show", str(b)]) == 2
    assert "choose one by name" in capsys.readouterr().err
    with pytest.raises(TrajectoryError, match="only applies to a LandXML file"):
        load_trajectory("oval", alignment="A")
    assert main(["--batch", "--trajectory", str(b), "--alignment", "C", "--sessions-dir",
                 str(tmp_path / "sessions")]) == 2
    assert "no alignment named 'C' (found 'A', 'B')" in capsys.readouterr().err


def test_show_lists_the_fit_residuals_and_the_worst_line(tmp_path, capsys):
    path = _surveyed(tmp_path, "oval")
    assert main(["trajectory", "show", str(path)]) == 0
    out = capsys.readouterr().out
    assert "8, fitted to the file's points" in out
    assert "fit residual  RMS 0.2" in out and "mm at line " in out and "(110 points)" in out
    assert out.count("clothoid") == 4 and "closed        yes" in out


# -- refusals at load --------------------------------------------------------------------------------


def _circle(radius_m: float, step_m: float, start=(E0, N0)):
    a = np.arange(0.0, 2.0 * math.pi, step_m / radius_m)
    return start[0] + radius_m * np.sin(a), start[1] + radius_m - radius_m * np.cos(a)


def test_point_pulled_off_a_circle_is_refused_naming_its_line(tmp_path):
    e, n = _circle(0.75, 0.1)
    e[10] = E0 + 1.1 * (e[10] - E0)  # 10 % of the radius outwards
    n[10] = N0 + 0.75 + 1.1 * (n[10] - N0 - 0.75)
    path = _write_points(tmp_path / "pulled.txt", e, n, 3)
    with pytest.raises(TrajectoryError, match=r"pulled\.txt:11: cannot be fitted .* point 10 \(0-based\) "
                                              r"sticks out of its neighbours by about 75"):
        _load(path)


def test_bow_tie_is_refused_at_its_corner(tmp_path):
    corners = np.array([(0, 0), (2, 1), (2, 0), (0, 1), (0, 0)], float)
    pts = np.concatenate([p0 + np.outer(np.arange(m) / m, p1 - p0) for p0, p1, m in
                          ((p0, p1, int(np.hypot(*(p1 - p0)) / 0.01)) for p0, p1 in zip(corners, corners[1:]))])
    path = _write_points(tmp_path / "bowtie.txt", E0 + pts[:, 0], N0 + pts[:, 1], 3)
    with pytest.raises(TrajectoryError, match=r"bowtie\.txt:224: .* sticks out .* an outlier, or a corner"):
        _load(path)


def test_circle_surveyed_every_millimetre_is_one_circle(tmp_path):
    """The issue's 1.5 m circle every 1 mm rounded to 0.1 mm aborted mid-run on its noisy curvature;
    fitted, it is one arc of the right radius, and drivable."""
    path = _write_points(tmp_path / "c15.txt", *_circle(1.5, 0.001))
    traj = _load(path)
    rows = traj.segment_table()
    assert [r["kind"] for r in rows] == ["circle"]
    assert 1.0 / rows[0]["kappa_start"] == pytest.approx(1.5, rel=1e-3)


def test_one_centimetre_radius_is_refused_as_beyond_a_pivot_turn(tmp_path):
    path = _write_points(tmp_path / "tiny.txt", *_circle(0.01, 0.001))
    with pytest.raises(TrajectoryError, match=r"tiny\.txt: not drivable at station .* radius 0\.0\d+ m needs a "
                                              r"turn tighter than a pivot turn; the tightest radius .* 0\.150 m"):
        _load(path)


def test_radius_beyond_the_p_limits_names_p(tmp_path):
    path = _write_points(tmp_path / "r15cm.txt", *_circle(0.15, 0.005))
    with pytest.raises(TrajectoryError, match=r"not drivable at station .* radius 0\.1\d+ m needs p = \d+ %"):
        _load(path)
    with pytest.raises(TrajectoryError, match=r"tightest radius the dozer steers at 0\.2 m/s is 0\.400 m"):
        _load(path, speed_mps=0.2)  # the outer track's speed limit


def test_fast_curvature_change_is_refused(tmp_path):
    specs = [("straight", 1.0, 0.0, 0.0), ("clothoid", 0.005, 0.0, 5.0), ("circle", 1.0, 5.0, 5.0)]
    path = tmp_path / "kink.xml"
    write_landxml(path, "kink", (0.0, 0.0, 0.0), specs, origin=(E0, N0))
    with pytest.raises(TrajectoryError, match=r"kink\.xml: not drivable at station 1\.00\d m: the curvature "
                                              r"changes by 1000\.0 1/m per m; the steering follows at most"):
        _load(path)


def test_running_back_over_itself_is_refused(tmp_path):
    k = 1.0 / 0.5
    specs = [("straight", 4.0, 0, 0), ("circle", math.pi / k, k, k), ("straight", 1.0, 0, 0),
             ("circle", math.pi / 2 / k, k, k), ("circle", math.pi / 2 / k, -k, -k), ("straight", 1.0, 0, 0)]
    path = tmp_path / "back.xml"
    write_landxml(path, "back", (0.0, 0.0, 0.0), specs, origin=(E0, N0))
    with pytest.raises(TrajectoryError, match=r"back\.xml: not drivable: the path runs back over itself in "
                                              r"reverse at station"):
        _load(path)
    assert not load_trajectory(str(path)).closed


def test_the_eight_crossing_is_not_an_overlap():
    for name in ("oval", "eight", "kidney"):
        assert load_for_run(build_config(overrides={"run": {"trajectory": name}})).name == name


def test_unfittable_points_are_refused_naming_the_worst_line(tmp_path):
    path = _surveyed(tmp_path, "oval", rounding_m=0.01)
    with pytest.raises(TrajectoryError, match=r"oval-survey\.txt:\d+: cannot be fitted .*limit 1 mm"):
        _load(path, max_fit_residual_m=0.001)


def test_open_path_is_labelled_open(tmp_path, capsys):
    s = np.arange(0.0, 3.0, 0.05)
    path = _write_points(tmp_path / "line.txt", E0 + s, N0 + 0.5 * s)
    assert main(["trajectory", "show", str(path)]) == 0
    assert "closed        no (open: the end is 3.298 m from the start)" in capsys.readouterr().out


def test_too_many_lines_are_refused_while_reading(tmp_path, monkeypatch):
    monkeypatch.setattr(pointfile, "MAX_POINT_LINES", 100)
    path = _write_points(tmp_path / "many.txt", E0 + np.arange(200) * 0.01, N0 + np.zeros(200))
    with pytest.raises(TrajectoryError, match=r"many\.txt:101: more than 100 points \(the limit of a point file\)"):
        load_trajectory(str(path))
    monkeypatch.setattr(pointfile, "MAX_FILE_BYTES", 1000)
    with pytest.raises(TrajectoryError, match=r"many\.txt: .* MiB is more than a point file may hold"):
        load_trajectory(str(path))


def test_the_cli_refuses_before_any_session_exists(tmp_path, capsys):
    path = _write_points(tmp_path / "tiny.txt", *_circle(0.01, 0.001))
    sessions = tmp_path / "sessions"
    assert main(["--batch", "--trajectory", str(path), "--sessions-dir", str(sessions)]) == 2
    assert "not drivable" in capsys.readouterr().err
    assert not sessions.exists() or not any(sessions.iterdir())
