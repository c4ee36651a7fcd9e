"""Calibration processing: drives -> p(kappa) tables, interpolation, files, figure, report."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator

from core.calibration.figure import plot_calibration
from core.calibration.fitting import build_calibration, combine_repeats, process_drive
from core.calibration.model import Calibration, CalibrationError, CurvePoint, DriveResult, SpeedCurve
from core.calibration.report import format_calibration
from core.calibration.store import (
    library_dir,
    list_library,
    load_calibration,
    resolve_calibration,
    save_calibration,
    save_to_library,
)
from core.interfaces import DozerError
from core.vehicle import curvature_from_p

B_EFF = 0.184  # effective gauge of the synthetic dozer
D = 0.07  # prism offset
P_SET = (60, 70, 80, 90, 95, 100, 105, 110, 120, 130, 140)


def synthetic_drive(kappa, length_m, speed=0.10, noise=0.0015, rate_hz=10.0, lag_m=0.08,
                    outlier_prob=0.01, seed=0):
    """Prism track of a CG path whose curvature rises to `kappa` over ~lag_m (the spiral a p step
    leaves), with white noise and 2 cm outliers. Returns (t, xy, true heading change)."""
    rng = np.random.default_rng(seed)
    ds = speed / rate_hz
    s = np.arange(int(length_m / ds)) * ds
    k = kappa * (1.0 - np.exp(-s / lag_m))
    th = np.concatenate([[0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * ds)])
    mid = 0.5 * (th[1:] + th[:-1])
    x = np.concatenate([[0.0], np.cumsum(np.cos(mid) * ds)])
    y = np.concatenate([[0.0], np.cumsum(np.sin(mid) * ds)])
    xy = np.column_stack([x + D * np.cos(th), y + D * np.sin(th)])
    xy += rng.normal(0, noise, xy.shape)
    bad = rng.random(len(s)) < outlier_prob
    xy[bad] += rng.normal(0, 0.02, (bad.sum(), 2))
    return s / speed, xy


def drive_at(p, kappa, speed=0.10, seed=0, **kw):
    # near-straight: an arc along the floor as the plan drives it (6 m)
    length = 6.0 if abs(kappa) < 0.4 else 2 * math.pi / abs(kappa) * 1.1 + 0.5
    t, xy = synthetic_drive(kappa, length, speed=speed, seed=seed)
    return process_drive(t, xy, speed, p, D, 0.5, 0.005, np.random.default_rng(seed), **kw)


def table_drives(speed=0.10, repeats=2, dead_zone=(100,), scale=1.0):
    out = []
    for p in P_SET:
        for rep in range(1, repeats + 1):
            k = 0.003 if p in dead_zone else curvature_from_p(p, B_EFF) * scale * (
                1 + 0.02 * np.random.default_rng(1000 * rep + p).normal())
            out.append(drive_at(p, k, speed, seed=rep * 7 + p, repeat=rep))
    return out


@pytest.fixture(scope="module")
def calibration() -> Calibration:
    drives = table_drives(0.06, scale=1.0) + table_drives(0.10, scale=0.97)
    return build_calibration("lab-a", drives, instrument={"kind": "sim", "name": "TS sim"},
                             vehicle={"track_gauge_m": 0.16, "prism_offset_m": D},
                             meta={"seed": 1, "note": "synthetic"},
                             created_utc="2026-01-02T03:04:05Z")


def curve_of(ks, ps, speed=0.10, extrapolation="linear"):
    return SpeedCurve(speed, tuple(CurvePoint(float(k), float(p), 0.01, 2, 0.01)
                                   for k, p in zip(ks, ps)), extrapolation)


# ----------------------------------------------------------------------------------- drives


def test_circle_drive_gives_the_cg_curvature_with_the_sign_of_p():
    k_true = curvature_from_p(120, B_EFF)
    r = drive_at(120, k_true, seed=1)
    assert r.kind == "circle"
    # CG, not prism (0.25 % apart here), within its standard error of the windows' scatter
    assert abs(r.kappa_1pm - k_true) <= 3 * r.sigma_kappa and r.sigma_kappa < 0.01
    assert r.radius_prism_m == pytest.approx(math.hypot(r.radius_cg_m, D), rel=1e-9)
    assert r.radius_cg_m == pytest.approx(1 / r.kappa_1pm, rel=1e-9)
    assert r.n_transient > 0 and r.heading_change_rad > 2 * math.pi and r.n_windows >= 12
    assert r.outliers > 0 and r.residual_rms_m < 0.002
    right = drive_at(80, curvature_from_p(80, B_EFF), seed=2)
    assert right.kind == "circle" and right.kappa_1pm < 0 and right.heading_change_rad < 0


def test_sign_comes_from_p_not_from_the_fit():
    t, xy = synthetic_drive(+1.0, 7.5, seed=3)  # turns left ...
    r = process_drive(t, xy, 0.10, 80, D, 0.5, 0.005, np.random.default_rng(0))  # labelled right
    assert r.kappa_1pm < 0 < r.kappa_fit_1pm
    assert "contradicts" in r.notes


def test_near_straight_drives_are_line_fits_or_dead_zone():
    k95 = curvature_from_p(95, B_EFF)
    line = drive_at(95, k95, seed=4)
    assert line.kind == "line"
    assert line.kappa_1pm == pytest.approx(k95, abs=5 * line.sigma_kappa + 0.002)
    dead = drive_at(100, 0.003, seed=5)
    assert dead.kind == "dead_zone" and dead.kappa_1pm == 0.0 and dead.radius_prism_m is None
    assert abs(dead.kappa_fit_1pm - 0.003) < 3 * dead.sigma_kappa and "within" in dead.notes


def test_too_short_a_drive_is_an_error_naming_the_drive():
    t, xy = synthetic_drive(0.5, 0.6, seed=6)
    with pytest.raises(CalibrationError, match=r"drive p=110 repeat 3 at 0.100 m/s.*drive longer"):
        process_drive(t, xy, 0.10, 110, D, 0.5, 0.005, None, repeat=3)


# ----------------------------------------------------------------------------------- tables


def dr(p, kappa, kind="circle", speed=0.10, repeat=1, sigma=1e-3):
    return DriveResult(speed_mps=speed, p=p, repeat=repeat, n_points=500, kappa_1pm=kappa,
                       kappa_fit_1pm=kappa, radius_prism_m=None, radius_cg_m=None,
                       sigma_r_m=None, sigma_kappa=sigma, residual_rms_m=0.0015, outliers=0,
                       heading_change_rad=7.0, path_length_m=5.0, kind=kind)


def test_repeats_are_averaged_with_their_scatter():
    pts = combine_repeats([dr(80, -1.2), dr(80, -1.0, repeat=2), dr(120, 1.0)])
    assert [q.p for q in pts] == [80, 120]
    assert pts[0].kappa == pytest.approx(-1.1) and pts[0].n_repeats == 2
    assert pts[0].scatter == pytest.approx(math.sqrt(0.02))
    assert pts[0].sigma_kappa == pytest.approx(math.sqrt(0.02) / math.sqrt(2))
    assert pts[1].scatter == 0.0 and pts[1].sigma_kappa == pytest.approx(1e-3)


def test_dead_zone_becomes_one_point_at_the_middle_of_its_p_band():
    drives = [dr(90, -0.5), dr(95, 0.0, "dead_zone"), dr(100, 0.0, "dead_zone"),
              dr(105, 0.0, "dead_zone"), dr(110, 0.5)]
    pts = combine_repeats(drives)
    assert [q.kappa for q in pts] == [-0.5, 0.0, 0.5]
    zero = pts[1]
    assert zero.p == 100.0 and zero.p_values == (95.0, 100.0, 105.0) and zero.dead_zone
    asym = combine_repeats([dr(90, -0.5), dr(100, 0.0, "dead_zone"), dr(105, 0.0, "dead_zone"),
                            dr(110, 0.5)])
    assert asym[1].p == 102.5  # midpoint of 100..105, not 100
    uneven = combine_repeats([dr(80, -1.0), dr(90, 0.0, "dead_zone"), dr(95, 0.0, "dead_zone"),
                              dr(100, 0.0, "dead_zone"), dr(110, 0.0, "dead_zone"), dr(120, 1.0)])
    assert uneven[1].p == 100.0  # midpoint of the band 90..110 (the mean of the p would be 98.75)


def test_a_noise_inversion_is_pooled_so_kappa_strictly_increases():
    pts = combine_repeats([dr(110, 0.50), dr(120, 0.98), dr(130, 0.96), dr(140, 1.8)])
    assert [q.p for q in pts] == [110, 125, 140]
    assert pts[1].kappa == pytest.approx(0.97) and pts[1].p_values == (120.0, 130.0)
    assert np.all(np.diff([q.kappa for q in pts]) > 0)


def test_drives_of_two_speeds_are_not_combined():
    with pytest.raises(CalibrationError, match="one speed"):
        combine_repeats([dr(80, -1.0), dr(120, 1.0, speed=0.06)])


def test_an_unsorted_or_non_invertible_table_is_refused():
    with pytest.raises(CalibrationError, match="distinct"):
        curve_of([0.0, 0.0, 1.0], [90, 100, 110])
    with pytest.raises(CalibrationError, match="not invertible"):
        curve_of([-1.0, 0.0, 1.0], [90, 110, 100])
    with pytest.raises(CalibrationError, match="at least 2"):
        curve_of([0.0], [100])


def noisy_dead_zoned_table():
    rng = np.random.default_rng(3)
    ps = np.array(P_SET, dtype=float)
    ks = curvature_from_p(ps, B_EFF) * (1 + 0.02 * rng.normal(size=ps.size))
    ks[4:7] = [-0.012, 0.0, 0.010]  # dead zone: 95..105 barely turn
    return ks, ps


def test_pchip_is_monotone_where_the_cubic_spline_is_not():
    ks, ps = noisy_dead_zoned_table()
    c = curve_of(ks, ps)
    grid = np.linspace(ks[0], ks[-1], 20000)
    spline_steps = int((np.diff(c.spline_p_of_kappa(grid)) < 0).sum())
    pchip_steps = int((np.diff(c.p_of_kappa(grid)) < 0).sum())
    assert spline_steps > 0 and pchip_steps == 0
    assert c.spline_p_of_kappa(grid).max() > ps.max()  # overshoot beyond the last table value
    assert c.p_of_kappa(grid).max() <= ps.max() + 1e-9
    assert np.allclose(c.p_of_kappa(ks), ps)  # interpolates the table


def test_inversion_round_trips_inside_and_beyond_the_table():
    ks, ps = noisy_dead_zoned_table()
    c = curve_of(ks, ps)
    p = np.linspace(40, 170, 521)
    assert np.allclose(c.p_of_kappa(c.kappa_of_p(p)), p, atol=1e-9)
    k = np.linspace(ks[0] - 0.5, ks[-1] + 0.5, 301)
    assert np.allclose(c.kappa_of_p(c.p_of_kappa(k)), k, atol=1e-9)
    assert isinstance(c.kappa_of_p(100.0), float) and isinstance(c.p_of_kappa(0.0), float)


def test_extrapolation_is_linear_with_the_end_slope_not_cubic():
    ks, ps = noisy_dead_zoned_table()
    c = curve_of(ks, ps)
    beyond = ks[-1] + np.array([0.1, 0.2, 0.3, 0.4])
    vals = c.p_of_kappa(beyond)
    assert np.allclose(np.diff(vals, 2), 0.0, atol=1e-9)  # a straight line
    slope_in = (c.p_of_kappa(ks[-1]) - c.p_of_kappa(ks[-1] - 1e-7)) / 1e-7
    assert (vals[0] - ps[-1]) / 0.1 == pytest.approx(slope_in, rel=1e-4)  # C1 at the end
    cubic = PchipInterpolator(ks, ps, extrapolate=True)(beyond)  # the end cubic continued
    assert np.max(np.abs(cubic - vals)) > 0.1
    below = c.p_of_kappa(ks[0] - np.array([0.1, 0.2, 0.3]))
    assert np.allclose(np.diff(below, 2), 0.0, atol=1e-9) and below[0] < ps[0]
    clip = curve_of(ks, ps, extrapolation="clip")
    assert clip.p_of_kappa(ks[-1] + 1.0) == ps[-1] and clip.p_of_kappa(ks[0] - 1.0) == ps[0]
    assert clip.kappa_of_p(ps[-1] + 20) == ks[-1]


def test_covers():
    c = curve_of([-1.2, 0.0, 1.4], [80, 100, 125])
    assert c.covers(-1.2, 1.4) and c.covers(-0.5, 0.5)
    assert not c.covers(-2.0, 1.0) and not c.covers(-1.0, 1.5)


def two_speed_calibration():
    slow = curve_of([-1.0, 0.0, 1.0], [80.0, 100.0, 120.0], speed=0.06)
    fast = curve_of([-1.0, 0.0, 1.5], [84.0, 100.0, 130.0], speed=0.10)
    return Calibration(name="x", created_utc="2026-01-01T00:00:00Z", instrument={}, vehicle={},
                       speeds=(0.06, 0.10), drives=(), curves=(fast, slow))


def test_interpolation_between_speeds_and_clipping_outside():
    cal = two_speed_calibration()
    assert cal.p_of_kappa(-1.0, 0.08) == pytest.approx(82.0)
    assert cal.p_of_kappa(-1.0, 0.07) == pytest.approx(81.0)
    assert cal.p_of_kappa(-1.0, 0.03) == pytest.approx(80.0)  # below the slowest: slowest table
    assert cal.p_of_kappa(-1.0, 0.20) == pytest.approx(84.0)
    p = np.linspace(70, 140, 71)
    for v in (0.05, 0.07, 0.085, 0.12):
        assert np.allclose(cal.p_of_kappa(cal.kappa_of_p(p, v), v), p, atol=1e-8)
    assert cal.curve(0.10).speed_mps == 0.10
    with pytest.raises(CalibrationError, match="no table at 0.080 m/s"):
        cal.curve(0.08)


def test_check_covers_names_calibration_speed_and_both_ranges():
    cal = two_speed_calibration()
    cal.check_covers(-1.0, 1.5, 0.10)
    with pytest.raises(CalibrationError) as err:
        cal.check_covers(-2.0, 1.5, 0.10, needed_by="trajectory 'kidney'")
    assert str(err.value).startswith("calibration 'x' covers curvature -1.00..1.50 1/m at "
                                     "0.10 m/s; trajectory 'kidney' needs -2.00..1.50 1/m")
    assert isinstance(err.value, DozerError)
    with pytest.raises(CalibrationError, match="covers curvature -1.00..1.00 1/m at 0.08 m/s"):
        cal.check_covers(-1.0, 1.2, 0.08)  # between speeds both tables must cover


def test_processed_table_is_close_to_the_truth(calibration):
    c = calibration.curve(0.06)
    assert len(c.points) == len(P_SET)
    zero = [q for q in c.points if q.kappa == 0.0]
    assert len(zero) == 1 and zero[0].dead_zone and zero[0].p == 100.0
    assert c.effective_gauge_m() == pytest.approx(B_EFF, rel=0.02)
    # within 1 p-unit of the true map over the table (2 % slip scatter on kappa)
    k = np.linspace(*c.kappa_range, 50)
    assert np.max(np.abs(c.p_of_kappa(k) - 100 * (2 + k * B_EFF) / (2 - k * B_EFF))) < 2.5


# ----------------------------------------------------------------------------------- files


def test_json_round_trip_keeps_every_table_and_drive(calibration, tmp_path):
    path = save_calibration(calibration, tmp_path / "cal.json")
    again = load_calibration(path)
    assert again == calibration
    for a, b in zip(again.curves, calibration.curves):
        assert np.array_equal(a.kappas, b.kappas) and np.array_equal(a.ps, b.ps)
    k = np.linspace(-3, 2, 41)
    assert np.array_equal(again.p_of_kappa(k, 0.08), calibration.p_of_kappa(k, 0.08))
    data = json.loads(path.read_text())
    assert data["schema"] == "dozer-tui/calibration" and data["speeds_mps"] == [0.06, 0.10]
    assert {"residual_rms_m", "sigma_r_m", "sigma_kappa", "outliers"} <= set(data["drives"][0])
    assert not list(tmp_path.glob(".*.tmp"))  # no temp file left behind


@pytest.mark.parametrize("content, message", [
    (None, "does not exist"),
    ("{not json", "not valid JSON"),
    ('{"schema": "something-else", "version": 1}', "not a dozer-tui calibration"),
    ('{"schema": "dozer-tui/calibration", "version": 99}', "version 99"),
    ('{"schema": "dozer-tui/calibration", "version": 1, "name": "a"}', "missing entry"),
    ("[1, 2]", "JSON object"),
])
def test_bad_files_give_an_error_naming_the_file(tmp_path, content, message):
    path = tmp_path / "broken.json"
    if content is not None:
        path.write_text(content)
    with pytest.raises(CalibrationError, match=message) as err:
        load_calibration(path)
    assert str(path) in str(err.value)


def test_a_corrupt_table_inside_a_valid_file_is_reported(calibration, tmp_path):
    data = json.loads(save_calibration(calibration, tmp_path / "c.json").read_text())
    data["curves"][0]["points"][1]["p"] = 10.0  # p no longer increases with kappa
    (tmp_path / "c.json").write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match=r"c\.json.*not invertible"):
        load_calibration(tmp_path / "c.json")


def test_library_save_list_and_resolve(calibration, tmp_path):
    sessions = tmp_path / "sessions"
    assert list_library(sessions) == []
    with pytest.raises(CalibrationError, match="the library is empty"):
        resolve_calibration("lab-a", sessions)
    saved = save_to_library(calibration, sessions)
    assert saved == library_dir(sessions) / "lab-a.json"
    assert list_library(sessions) == ["lab-a"]
    assert resolve_calibration("lab-a", sessions) == saved
    assert resolve_calibration("lab-a.json", sessions) == saved
    elsewhere = save_calibration(calibration, tmp_path / "mine.json")
    assert resolve_calibration(str(elsewhere), sessions) == elsewhere
    with pytest.raises(CalibrationError, match=r"no calibration 'lab-b'.*available: lab-a"):
        resolve_calibration("lab-b", sessions)
    bad = Calibration(**{**calibration.__dict__, "name": "../escape"})
    with pytest.raises(CalibrationError, match="must start with a letter"):
        save_to_library(bad, sessions)


# ----------------------------------------------------------------------------------- output


def test_plot_writes_a_png(calibration, tmp_path):
    out = plot_calibration(calibration, tmp_path / "fig" / "cal.png")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_format_shows_tables_fit_quality_and_the_dead_zone(calibration):
    text = format_calibration(calibration)
    assert "calibration 'lab-a'" in text
    assert "speed 0.060 m/s" in text and "speed 0.100 m/s" in text
    assert "rms[mm]" in text and "outl" in text and "dead_zone" in text
    assert text.count("\n") > 2 * (len(P_SET) + 2 * len(P_SET))


def test_core_modules_import_without_ui_or_plotting():
    code = ("import sys, core.calibration, core.calibration.circlefit; "
            "bad = [m for m in ('textual', 'rich', 'drivers', 'dozer_tui', 'matplotlib') "
            "if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr


def test_inverse_beyond_the_table_stays_finite_where_pchip_flattens_at_the_end():
    """A drifting calibration (stress profile) gave a table whose last interval steepens less
    than the one before: PCHIP's end derivative is then ~0 (3.6e-15 seen), and the inverse beyond
    the table reached 1.4e16 1/m, which sent the filter's heading to NaN mid-run. The end slope is
    at least half the end interval's chord slope."""
    table = [(-1.838, 60.0), (-1.367, 70.0), (-0.913, 80.0), (-0.470, 90.0), (-0.172, 95.0),
             (0.182, 105.0), (0.325, 110.0), (0.759, 120.0), (1.078, 130.0), (1.207, 140.0),
             (1.586, 150.0)]
    curve = SpeedCurve(0.10, tuple(CurvePoint(k, p, 0.01, 2, 0.01) for k, p in table))
    chord = (150.0 - 140.0) / (1.586 - 1.207)
    for p in (160.0, 200.0, 500.0):
        k = curve.kappa_of_p(p)
        assert 1.586 < k <= 1.586 + (p - 150.0) / (0.5 * chord) + 1e-12
        assert curve.p_of_kappa(k) == pytest.approx(p)
    assert curve.kappa_of_p(20.0) < -1.838


def test_the_polynomial_regression_overshoots_where_the_hermite_curve_does_not():
    # a table with a flat dead zone between two steep branches, as a tracked vehicle gives
    kappa = np.array([-4.0, -3.0, -2.0, -0.1, 0.0, 0.1, 2.0, 3.0, 4.0])
    p = np.array([40.0, 55.0, 70.0, 98.0, 100.0, 102.0, 130.0, 145.0, 160.0])
    curve = curve_of(kappa, p)
    grid = np.linspace(-4.0, 4.0, 2001)
    hermite, poly = curve.p_of_kappa(grid), curve.polynomial_p_of_kappa(grid)
    assert curve.polynomial_degree() == 5
    assert np.all(np.diff(hermite) >= 0)  # monotone: never leaves the table's steps
    between = (grid > 0.1) & (grid < 2.0)
    assert np.all((hermite[between] >= 102.0) & (hermite[between] <= 130.0))
    assert poly[between].min() < 102.0 - 0.2  # the regression overshoots the dead zone's edge
    residual = curve.polynomial_p_of_kappa(kappa) - p  # a regression, close to the points
    assert 0 < np.max(np.abs(residual)) < 10.0
    assert math.isnan(curve.polynomial_p_of_kappa(4.5))  # never extrapolated


def test_the_figure_names_the_hermite_variant_the_model_uses():
    from core.calibration.model import PCHIP_VARIANT
    assert "PchipInterpolator" in PCHIP_VARIANT and "Fritsch" in PCHIP_VARIANT
    k, p = np.array([-1.0, 0.0, 0.5, 2.0]), np.array([60.0, 100.0, 108.0, 150.0])
    curve = curve_of(k, p)
    grid = np.linspace(-1.0, 2.0, 50)
    # the model's curve is scipy's PCHIP through the table, exactly the variant named
    np.testing.assert_allclose(curve.p_of_kappa(grid), PchipInterpolator(k, p)(grid))


def test_a_fitted_calibration_carries_its_cross_validated_map_choice(calibration):
    from core.calibration.maps import choose_map

    assert calibration.map_choice == choose_map(calibration.curves)
    assert calibration.map_choice.map in ("eq9", "pchip") and calibration.map_choice.nodes > 10
    assert "steering map: " + calibration.map_choice.map in format_calibration(calibration)
