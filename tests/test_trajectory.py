"""Trajectories: built-in geometry, projection and lateral deviation, Projector, files and export."""

from __future__ import annotations

import hashlib
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.special import fresnel

from core.interfaces import DozerError
from core.trajectory import (
    EXPORT_HEADER,
    SEGMENT_TYPES,
    Projection,
    Projector,
    TrajectoryError,
    builtin_names,
    export_csv,
    load_trajectory,
)

R_OVAL, LC_OVAL = 0.75, 0.50
LS_OVAL = 5.5 - math.pi * R_OVAL - LC_OVAL  # 2.6438 m


@pytest.fixture(scope="module", params=["oval", "eight", "kidney"])
def shape(request):
    return load_trajectory(request.param)


def _normal_offset(traj, s, off_m):
    """Point off_m to the left of the path at station s (negative: right)."""
    e, n, th = traj.pose_at(s)
    return e - off_m * np.sin(th), n + off_m * np.cos(th)


# -- built-in geometry --------------------------------------------------------------------------------


def test_builtin_names():
    assert builtin_names() == ["oval", "eight", "kidney"]
    assert load_trajectory("builtin:oval") is load_trajectory("oval")


def test_oval_length_width_and_segments():
    t = load_trajectory("oval")
    assert t.length_m == pytest.approx(11.0, abs=1e-6)
    assert t.closed and t.source == "builtin:oval" and t.guided_point == "prism"
    assert t.start_pose() == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    rows = t.segment_table()
    assert [r["kind"] for r in rows] == ["straight", "clothoid", "circle", "clothoid"] * 2
    lengths = [r["length_m"] for r in rows]
    assert lengths[:4] == pytest.approx([LS_OVAL, LC_OVAL, math.pi * R_OVAL - LC_OVAL, LC_OVAL], abs=1e-12)
    assert LS_OVAL == pytest.approx(2.6438, abs=1e-4)
    assert sum(lengths) == pytest.approx(11.0, abs=1e-12)
    assert [r["kappa_end"] for r in rows[:4]] == pytest.approx([0.0, 1 / R_OVAL, 1 / R_OVAL, 0.0])
    # first straight ends at (2.6438, 0); width W = 2 (R + dR), dR = 13.83 mm
    assert t.pose_at(LS_OVAL) == pytest.approx((LS_OVAL, 0.0, 0.0), abs=1e-12)
    e0, n0, e1, n1 = t.bounding_box()
    assert n0 == pytest.approx(0.0, abs=1e-9)
    assert n1 == pytest.approx(2 * (R_OVAL + 0.01383), abs=2e-5)
    assert e1 - e0 == pytest.approx(4.64, abs=0.005)
    assert t.min_radius_m() == pytest.approx(R_OVAL)
    assert t.segment_at(1.0) == "straight"
    assert t.segment_at(LS_OVAL + 0.25) == "clothoid"
    assert t.segment_at(4.0) == "circle"
    assert t.segment_at(11.0 + 4.0) == "circle"  # wraps


def test_clothoid_matches_fresnel():
    # A = sqrt(R Lc); x = A sqrt(pi) C(z), y = A sqrt(pi) S(z); scipy returns (S, C)
    t = load_trajectory("oval")
    A = math.sqrt(R_OVAL * LC_OVAL)
    S, C = fresnel(LC_OVAL / (A * math.sqrt(math.pi)))
    e, n, th = t.pose_at(LS_OVAL + LC_OVAL)
    assert e - LS_OVAL == pytest.approx(A * math.sqrt(math.pi) * C, abs=1e-12)
    assert n == pytest.approx(A * math.sqrt(math.pi) * S, abs=1e-12)
    assert (e - LS_OVAL, n) == pytest.approx((0.4944729492, 0.0551161942), abs=1e-10)
    assert th == pytest.approx(1 / 3, abs=1e-15)


def test_closure_exact(shape):
    x, y, th, k = shape._geo.end_pose
    x0, y0, th0 = shape.start_pose()
    assert math.hypot(x - x0, y - y0) < 1e-9
    turns = (th - th0) / (2 * math.pi)
    assert abs(turns - round(turns)) < 1e-12
    assert k == pytest.approx(shape.curvature_at(0.0), abs=1e-12)
    # approaching the end from below lands on the start
    e, n, _ = shape.pose_at(shape.length_m - 1e-7)
    assert math.hypot(e - x0, n - y0) < 1.1e-7


def test_curvature_heading_position_continuous(shape):
    # G2: no jumps at the piece joints beyond what the curvature rate gives over the step
    rows = shape.segment_table()
    max_rate = max(abs(r["kappa_end"] - r["kappa_start"]) / r["length_m"] for r in rows)
    s = np.arange(0.0, shape.length_m, 0.001)
    k = shape.curvature_at(s)
    assert np.max(np.abs(np.diff(k))) <= max_rate * 0.001 * 1.0001
    for r in rows[1:]:
        a, b = r["start_m"] - 1e-9, r["start_m"] + 1e-9
        assert shape.curvature_at(a) == pytest.approx(shape.curvature_at(b), abs=1e-7)
        pa, pb = shape.pose_at(a), shape.pose_at(b)
        assert pa == pytest.approx(pb, abs=1e-8)
    for r0, r1 in zip(rows, rows[1:]):
        assert r0["kappa_end"] == pytest.approx(r1["kappa_start"], abs=1e-12)
        assert r0["start_m"] + r0["length_m"] == pytest.approx(r1["start_m"], abs=1e-12)
    # heading is the direction of travel: finite differences of the position agree
    e, n, th = shape.pose_at(s)
    th_fd = np.arctan2(np.diff(n), np.diff(e))
    mid = th[:-1] + 0.5 * np.diff(th)
    assert np.max(np.abs((th_fd - mid + np.pi) % (2 * np.pi) - np.pi)) < 1e-6
    # every sample carries one of the three labels
    assert set(shape.points(0.1)["segment"]) <= set(SEGMENT_TYPES)


def test_eight_and_kidney_shapes():
    eight = load_trajectory("eight")
    assert eight.start_pose() == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    k = eight.curvature_at(np.arange(0.0, eight.length_m, 0.01))
    assert k.max() > 1.0 and k.min() < -1.0  # both turning senses
    assert eight.min_radius_m() >= 0.6
    e0, n0, e1, n1 = eight.bounding_box()
    assert e1 - e0 <= 5.0 and n1 - n0 <= 3.0
    th_end = eight._geo.end_pose[2]
    assert th_end == pytest.approx(0.0, abs=1e-12)  # zero net turning
    kinds = [r["kind"] for r in eight.segment_table()]
    assert kinds.count("straight") == 2 and kinds.count("clothoid") == 4

    kidney = load_trajectory("kidney")
    assert kidney.start_pose() == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    rows = kidney.segment_table()
    concave = [r for r in rows if r["kind"] == "circle" and r["kappa_start"] < 0]
    assert len(concave) == 1
    assert kidney.min_radius_m() >= 0.5
    # the concave stretch lies on the north side, between the two convex ends
    e, n, _ = kidney.pose_at(concave[0]["start_m"] + concave[0]["length_m"] / 2)
    e0, n0, e1, n1 = kidney.bounding_box()
    assert e0 < e < e1 and n > (n0 + n1) / 2 and n < n1 - 0.3


def test_pose_and_curvature_accept_arrays():
    t = load_trajectory("oval")
    s = np.array([[0.0, 4.0], [11.0, -1.0]])
    k = t.curvature_at(s)
    assert k.shape == (2, 2)
    assert k[0, 1] == pytest.approx(1 / R_OVAL) and k[1, 0] == pytest.approx(0.0)
    e, n, th = t.pose_at(s)
    assert e.shape == (2, 2)
    assert (e[1, 0], n[1, 0]) == pytest.approx((0.0, 0.0), abs=1e-12)  # 11 m wraps to the start
    assert t.pose_at(-1.0)[:2] == pytest.approx(t.pose_at(10.0)[:2], abs=1e-12)


# -- projection ---------------------------------------------------------------------------------------


def test_chord_error_is_not_in_the_projection():
    t = load_trajectory("oval")
    pts = t.points(0.1)
    e_poly, n_poly = pts["e_m"], pts["n_m"]
    circle_s = pts["s_m"][(pts["segment"] == "circle")][:-1] + 0.05  # midway between two 0.1 m points
    poly_dev, ours = [], []
    for s in circle_s:
        e, n, _ = t.pose_at(s)
        ours.append(t.project(e, n).lat_dev_m)
        i = int(round((s - 0.05) / 0.1))
        a = np.array([e_poly[i], n_poly[i]])
        b = np.array([e_poly[i + 1], n_poly[i + 1]])
        d = b - a
        poly_dev.append((d[0] * (n - a[1]) - d[1] * (e - a[0])) / np.hypot(*d))
    assert np.max(np.abs(ours)) < 1e-5  # 0.01 mm
    # the chord would report the sagitta c^2 / (8R) = 1.67 mm (to the right of the chord: negative)
    assert np.mean(poly_dev) == pytest.approx(-0.1**2 / (8 * R_OVAL), rel=0.02)


def test_left_is_positive_on_the_oval():
    t = load_trajectory("oval")
    left = t.project(1.0, 0.01)  # heading east: north is left
    right = t.project(1.0, -0.01)
    assert left.lat_dev_m == pytest.approx(0.01, abs=1e-12)
    assert right.lat_dev_m == pytest.approx(-0.01, abs=1e-12)
    assert (left.e_m, left.n_m, left.station_m) == pytest.approx((1.0, 0.0, 1.0), abs=1e-12)
    assert left.segment == "straight" and left.heading_rad == pytest.approx(0.0)
    # inside the turn is left for counter-clockwise travel
    e, n, _ = t.pose_at(4.0)
    centre = (LS_OVAL + 0.2491, R_OVAL + 0.01383)
    inside = t.project(e + 0.2 * (centre[0] - e), n + 0.2 * (centre[1] - n))
    assert inside.lat_dev_m > 0.1 and inside.segment == "circle"
    assert inside.curvature_1pm == pytest.approx(1 / R_OVAL)


@pytest.mark.parametrize("off_m", [0.005, -0.005])
def test_signed_offsets_on_all_shapes(shape, off_m):
    rng = np.random.default_rng(3)
    for s in rng.uniform(0.0, shape.length_m, 150):
        e, n = _normal_offset(shape, s, off_m)
        foot = shape.project(e, n, near_station_m=s)
        assert isinstance(foot, Projection)
        assert foot.lat_dev_m == pytest.approx(off_m, abs=1e-7)
        ds = (foot.station_m - s + shape.length_m / 2) % shape.length_m - shape.length_m / 2
        assert abs(ds) < 1e-6
        e0, n0, th0 = shape.pose_at(s)
        assert (foot.e_m, foot.n_m) == pytest.approx((e0, n0), abs=1e-7)
        assert foot.heading_rad == pytest.approx(th0, abs=1e-5)
        assert foot.curvature_1pm == pytest.approx(shape.curvature_at(s), abs=1e-2)
        assert foot.segment == shape.segment_at(foot.station_m)


def test_global_projection_oval_and_kidney():
    for name in ("oval", "kidney"):
        t = load_trajectory(name)
        rng = np.random.default_rng(5)
        for s in rng.uniform(0.0, t.length_m, 100):
            off = rng.uniform(-0.05, 0.05)
            e, n = _normal_offset(t, s, off)
            foot = t.project(e, n)
            assert foot.lat_dev_m == pytest.approx(off, abs=1e-7)
            assert 0.0 <= foot.station_m < t.length_m


def test_window_limits_the_search():
    t = load_trajectory("oval")
    e, n, _ = t.pose_at(6.0)  # top straight
    assert t.project(e, n).station_m == pytest.approx(6.0, abs=1e-9)
    near_start = t.project(e, n, near_station_m=1.0, window_m=0.3)
    assert near_start.station_m <= 1.31  # does not leave the window around 1.0 m
    assert near_start.lat_dev_m > 1.0


def test_projector_does_not_jump_branches_at_the_eight_crossing():
    t = load_trajectory("eight")
    rows = t.segment_table()
    straights = [r for r in rows if r["kind"] == "straight"]
    s_a = straights[0]["start_m"] + straights[0]["length_m"] / 2
    s_b = straights[1]["start_m"] + straights[1]["length_m"] / 2
    # the path really crosses itself there, half a loop apart in station
    assert t.pose_at(s_a)[:2] == pytest.approx(t.pose_at(s_b)[:2], abs=1e-9)
    assert abs(s_b - s_a) > 3.0
    pj = Projector(t, start_station_m=0.0)
    rng = np.random.default_rng(7)
    s_true = np.arange(0.0, 2 * t.length_m, 0.01)
    jumps = 0
    for s in s_true:
        e, n = _normal_offset(t, s, rng.normal(0.0, 0.002))
        foot = pj.update(e, n)
        gap = abs(foot.station_m - s % t.length_m)
        assert gap < 1e-3 or abs(gap - t.length_m) < 1e-3
        glob = t.project(e, n)
        jumps += abs(glob.station_m - foot.station_m) > 1.0
    assert pj.laps_completed == 1
    assert jumps > 0  # a global search does jump at the crossing: the windowed tracker is needed


def test_projector_laps_and_wrap():
    t = load_trajectory("oval")
    pj = Projector(t)
    assert pj.station_m == 0.0 and pj.laps_completed == 0
    e, n, _ = t.pose_at(-0.01)  # jitter backwards over the start first
    pj.update(e, n)
    assert pj.station_m == pytest.approx(t.length_m - 0.01) and pj.laps_completed == 0
    for s in np.arange(0.0, 2.5 * t.length_m, 0.05):
        e, n, _ = t.pose_at(s)
        foot = pj.update(e, n)
        assert 0.0 <= foot.station_m < t.length_m
    assert pj.laps_completed == 2
    assert pj.station_m == pytest.approx((2.5 * t.length_m - 0.05) % t.length_m, abs=1e-6)
    for s in np.arange(2.5 * t.length_m, 3 * t.length_m + 0.3, 0.05):
        e, n, _ = t.pose_at(s)
        pj.update(e, n)
    assert pj.laps_completed == 3
    # backwards over the start takes a lap off again
    for s in np.arange(0.3, -0.3, -0.05):
        e, n, _ = t.pose_at(s)
        pj.update(e, n)
    assert pj.laps_completed == 2
    start = Projector(t, start_station_m=12.0)
    assert start.station_m == pytest.approx(1.0)


# -- export and point files ---------------------------------------------------------------------------


def test_export_round_trip_byte_identical(shape, tmp_path):
    a = tmp_path / "a.csv"
    b = tmp_path / "b.csv"
    export_csv(shape, a)
    text = a.read_text()
    assert text.splitlines()[0] == EXPORT_HEADER
    assert text.splitlines()[1] == f"# point_count: {math.ceil(shape.length_m / 0.1 - 1e-6)}"
    assert len(text.splitlines()) == 2 + math.ceil(shape.length_m / 0.1 - 1e-6)
    back = load_trajectory(str(a))
    export_csv(back, b)
    assert a.read_bytes() == b.read_bytes()
    assert back.closed and back.source == str(a)
    assert back.length_m == pytest.approx(shape.length_m, abs=1e-6)
    pts, q = shape.points(0.1), back.points(0.1)
    for key in ("s_m", "e_m", "n_m", "heading_rad", "curvature_1pm"):
        np.testing.assert_allclose(q[key], pts[key], rtol=0, atol=1e-9)
    assert list(q["segment"]) == list(pts["segment"])
    # between the points the read-back path stays on the original
    s = np.linspace(0.0, shape.length_m, 997, endpoint=False)
    e0, n0, _ = shape.pose_at(s)
    e1, n1, _ = back.pose_at(s)
    assert np.max(np.hypot(e1 - e0, n1 - n0)) < 2e-5
    # the digest is that of the point list, the file's bytes without its point_count line
    points_only = "".join(line for line in text.splitlines(keepends=True) if not line.startswith("#"))
    assert shape.digest() == hashlib.sha256(points_only.encode()).hexdigest() == back.digest()


def test_digests_differ():
    assert len({load_trajectory(n).digest() for n in builtin_names()}) == 3


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_bytes(text.encode("utf-8"))  # line ends as given
    return str(path)


def _circle_points(n=40, r=1.0):
    a = np.arange(n) * 2 * np.pi / n
    return [(f"{r * math.sin(t):.9f}", f"{r - r * math.cos(t):.9f}") for t in a]


@pytest.mark.parametrize("fmt", ["whitespace", "comma", "header_en", "header_swapped", "tabs_extra",
                                 "excel_csv_utf8", "german_decimal_comma", "tabs_decimal_comma", "header_units"])
def test_point_file_formats(tmp_path, fmt):
    pts = _circle_points()
    comma = [(e.replace(".", ","), n.replace(".", ",")) for e, n in pts]
    if fmt == "whitespace":
        text = "# a circle\n\n" + "\n".join(f"  {e}   {n}  # point" for e, n in pts) + "\n"
    elif fmt == "comma":
        text = "\n".join(f"{e},{n}" for e, n in pts) + "\n"
    elif fmt == "header_en":
        text = "# lab survey\nE N\n" + "\n".join(f"{e} {n}" for e, n in pts) + "\n"
    elif fmt == "header_swapped":
        text = "n_m,h_m,e_m\n" + "\n".join(f"{n},0.1,{e}" for e, n in pts) + "\n"
    elif fmt == "tabs_extra":
        text = "e_m\tn_m\th_m\n" + "\n".join(f"{e}\t{n}\t0.0" for e, n in pts) + "\n"
    elif fmt == "excel_csv_utf8":  # Excel's "CSV UTF-8": a byte-order mark, Windows line ends
        text = "\ufeffPoint,Easting,Northing\r\n" + "".join(f"P{i},{e},{n}\r\n" for i, (e, n) in enumerate(pts))
    elif fmt == "german_decimal_comma":  # a German spreadsheet: ';' between values, decimal commas
        text = "Punkt;Rechtswert;Hochwert;Höhe\r\n" + "".join(f"{i};{e};{n};0,5\r\n" for i, (e, n) in enumerate(comma))
    elif fmt == "tabs_decimal_comma":
        text = "".join(f"{e}\t{n}\n" for e, n in comma)
    else:
        text = '"E [m]","N [m]","H (m)"\n' + "\n".join(f"{e},{n},0.0" for e, n in pts) + "\n"
    t = load_trajectory(_write(tmp_path, "c.txt", text))
    assert t.closed and t.name == "c"
    assert t.length_m == pytest.approx(2 * math.pi, abs=1e-4)
    assert t.start_pose() == pytest.approx((0.0, 0.0, 0.0), abs=1e-4)
    s = np.linspace(0, t.length_m, 50, endpoint=False)
    assert np.allclose(t.curvature_at(s), 1.0, atol=5e-3)  # left turn, R 1 m, 40 points
    assert set(t.points()["segment"]) == {"circle"}
    foot = t.project(0.0, 1.0 - 0.98)  # 2 cm inside the circle near the start
    assert foot.lat_dev_m == pytest.approx(0.02, abs=1e-4)


def test_point_file_segment_column_and_open_path(tmp_path):
    lines = ["x_m y_m segment"]
    lines += [f"{0.1 * i:.3f} 0.0 straight" for i in range(11)]
    a = np.arange(1, 16) * (math.pi / 2) / 15
    lines += [f"{1.0 + math.sin(t):.9f} {1 - math.cos(t):.9f} arc" for t in a]
    t = load_trajectory(_write(tmp_path, "open.txt", "\n".join(lines) + "\n"))
    assert not t.closed
    assert t.length_m == pytest.approx(1.0 + math.pi / 2, abs=1e-3)
    assert t.segment_at(0.5) == "straight" and t.segment_at(2.0) == "circle"
    assert [r["kind"] for r in t.segment_table()] == ["straight", "circle"]
    assert t.pose_at(100.0)[:2] == pytest.approx((2.0, 1.0), abs=1e-9)  # clamps at the end
    pts = t.points(0.1)
    assert pts["s_m"][-1] == pytest.approx(t.length_m)


def test_point_file_derives_labels_of_the_oval(tmp_path):
    oval = load_trajectory("oval")
    pts = oval.points(0.1)
    text = "\n".join(f"{e:.6f} {n:.6f}" for e, n in zip(pts["e_m"], pts["n_m"])) + "\n"
    t = load_trajectory(_write(tmp_path, "oval_en.txt", text))
    assert t.closed
    assert t.length_m == pytest.approx(11.0, abs=1e-4)
    q = t.points(0.1)
    assert np.mean(q["segment"] == pts["segment"]) > 0.9
    assert [r["kind"] for r in t.segment_table()] == [r["kind"] for r in oval.segment_table()]
    s = np.linspace(0, 11.0, 500, endpoint=False)
    assert np.max(np.abs(t.curvature_at(s) - oval.curvature_at(s))) < 0.1


@pytest.mark.parametrize("text, line, what", [
    ("0 0\n1 0\n2 x\n3 1\n", 3, "column 2 (n): 'x' is not a number"),
    ("E;N\n0,0;0,0\n1,0;0,0\n2,0;1.000,5\n", 4, "column 2 (n): '1.000.5' is not a number (decimal commas"),
    ("Id;E;N\n1;0,0;0,0\n2;;0,0\n3;2,0;1,0\n", 3, "column 2 (e): '' is not a number"),
    ("E,N\n0,0\n1,5;0\n2,0\n", 3, "column 2 (n): '5;0' is not a number"),
    ("E N\n0 0\n1\n2 0\n", 3, "expected E N"),
    ("0 0\n1 0\n1 0\n2 1\n", 3, "repeats line 2"),
    ("0 0\n1 nan\n2 0\n", 2, "non-finite"),
    ("0 0\n# c\n1 inf\n2 0\n", 3, "non-finite"),
    ("e_m,h_m\n0,0\n1,0\n2,0\n", 1, "no N column"),
    ("e n segment\n0 0 straight\n1 0 bend\n2 0 straight\n", 3, "unknown segment 'bend'"),
    ("s_m,e_m,n_m,heading_rad,curvature_1pm,segment\n0,0,0,0,0,straight\n0.1,0.1,0,0,0,straight\n"
     "0.1,0.2,0,0,0,straight\n", 4, "station"),
])
def test_bad_point_files_name_file_and_line(tmp_path, text, line, what):
    path = _write(tmp_path, "bad.txt", text)
    with pytest.raises(TrajectoryError) as exc:
        load_trajectory(path)
    msg = str(exc.value)
    assert f"{path}:{line}:" in msg
    assert what in msg


def test_too_few_points_and_missing_file(tmp_path):
    path = _write(tmp_path, "two.txt", "# two\n0 0\n1 0\n")
    with pytest.raises(TrajectoryError, match=r"two\.txt: 2 point\(s\); a trajectory needs at least 3"):
        load_trajectory(path)
    with pytest.raises(DozerError, match="nosuch.txt"):
        load_trajectory(str(tmp_path / "nosuch.txt"))
    with pytest.raises(TrajectoryError, match="unknown built-in"):
        load_trajectory("builtin:square")
    with pytest.raises(TrajectoryError, match="cannot write"):
        export_csv(load_trajectory("oval"), tmp_path / "no" / "dir.csv")


# -- CLI and layering ---------------------------------------------------------------------------------


def test_cli_show_and_export(tmp_path, capsys):
    from dozer_tui.cli import main

    assert main(["trajectory", "show", "oval"]) == 0
    out = capsys.readouterr().out
    assert "11.000000 m" in out and "0.7500 m" in out and out.count("clothoid") == 4
    dest = tmp_path / "eight.csv"
    assert main(["trajectory", "export", "eight", str(dest)]) == 0
    assert capsys.readouterr().out.strip() == str(dest)
    assert dest.read_text().startswith(EXPORT_HEADER + "\n")
    bad = _write(tmp_path, "bad.txt", "0 0\n1 y\n2 0\n")
    assert main(["trajectory", "show", bad]) == 2
    assert f"{bad}:2:" in capsys.readouterr().err


def test_core_trajectory_is_headless():
    code = ("import sys, core.trajectory as t; t.load_trajectory('kidney'); "
            "bad = [m for m in ('textual', 'rich', 'drivers', 'dozer_tui') if m in sys.modules]; "
            "sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
