"""Calibration under drift and honest defaults: the windowed curvature and its standard error,
the lag from the start transients, the stored lag and gauge, and laps through a calibration of a
plant whose hidden values are not the defaults."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from core.calibration import apply_calibration, format_calibration
from core.calibration.drift import combine_lags, start_lag, windowed_curvature
from core.calibration.drives import drift_duration_s, plan_calibration, trajectory_kappa_range, true_curvature_response
from core.calibration.store import calibration_to_dict, load_calibration, save_calibration
from core.config import build_config
from core.trajectory import load_trajectory
from dozer_tui.assembly import run_simulated
from dozer_tui.services import calibrate_simulated

# one speed, the default p set, a 2 % target: the drives are a quarter as long as the lab's
QUICK = {"speeds_mps": [0.1], "target_sigma_rel": 0.02}


def coverage(cal, cfg) -> tuple[int, int, list]:
    """Nodes whose true steady-state curvature (the plant's, through the simulated box's
    voltage round trip, as driven) lies within 2 standard errors of the fitted one."""
    inside, total, misses = 0, 0, []
    for curve in cal.curves:
        for q in curve.points:
            truth = np.mean([true_curvature_response(cfg.plant, curve.speed_mps, p,
                                                     cfg.vehicle.max_track_speed_mps, cfg.voltage)
                             for p in q.p_values])
            total += 1
            if abs(q.kappa - truth) <= 2.0 * q.sigma_kappa:
                inside += 1
            else:
                misses.append((curve.speed_mps, q.p, q.kappa, truth, q.sigma_kappa))
    return inside, total, misses


@pytest.mark.parametrize("profile", ["nominal", "stress"])
def test_true_curvature_within_two_standard_errors_at_nine_nodes_in_ten(profile):
    cfg = build_config(profile, overrides={"calibration": QUICK, "run": {"seed": 3}})
    cal = calibrate_simulated(cfg, "drift", progress=lambda info: None)
    inside, total, misses = coverage(cal, cfg)
    assert total >= 8
    assert inside >= 0.9 * total, misses
    # the windows keep nearly every point (the former single circle fit discarded up to 66 %)
    circles = [d for d in cal.drives if d.kind == "circle"]
    assert sum(d.outliers for d in circles) < 0.02 * sum(d.n_points for d in circles)
    assert all(d.n_windows >= cfg.calibration.windows for d in cal.drives)


def test_the_standard_error_is_the_scatter_of_repeated_drives():
    # twelve drives of one p under the stress profile's drift: the reported standard error
    # must describe how far the drives really fall from each other (and from the truth)
    cfg = build_config("stress", overrides={"run": {"seed": 5}, "calibration": {
        "speeds_mps": [0.1], "p_values": [60, 80], "repeats": 12, "stop_at_target": False,
        "max_drive_s": 120.0}})
    cal = calibrate_simulated(cfg, "honest", progress=lambda info: None)
    drives = [d for d in cal.drives if d.p == 80]
    k = np.array([d.kappa_1pm for d in drives])
    se = np.array([d.sigma_kappa for d in drives])
    assert 0.6 < k.std(ddof=1) / se.mean() < 1.6
    truth = true_curvature_response(cfg.plant, 0.1, 80, cfg.vehicle.max_track_speed_mps,
                                    cfg.voltage)
    assert abs(k.mean() - truth) < 3.0 * k.std(ddof=1) / math.sqrt(len(k))


def test_windowed_curvature_of_a_wandering_circle():
    # a prism circle whose curvature wanders slowly (the speed noise), sampled with 1.5 mm noise
    rng = np.random.default_rng(7)
    ds, n = 0.01, 4000
    kappa = 1.0 + 0.1 * np.convolve(rng.normal(size=n), np.ones(100) / 10.0, mode="same")
    th = np.cumsum(kappa * ds)
    xy = np.column_stack([np.cumsum(np.cos(th) * ds), np.cumsum(np.sin(th) * ds)])
    xy += rng.normal(0.0, 0.0015, xy.shape)
    w = windowed_curvature(xy, 20)
    assert w.n_windows == 20 and w.n_used > 0.98 * n
    assert abs(w.kappa_1pm - kappa.mean()) < 3.0 * w.sigma_kappa
    assert 0.002 < w.sigma_kappa < 0.05  # the drift is in it, not only the white noise


def test_start_lag_of_a_synthetic_step():
    tau, v, t0 = 0.4, 0.1, 5.0
    t = np.arange(4.0, 12.0, 0.1)
    dt = np.clip(t - t0, 0.0, None)
    s = v * (dt - tau * (1.0 - np.exp(-dt / tau)))
    r = 1.0  # a left circle of 1 m from the origin
    xy = np.column_stack([r * np.sin(s / r), r * (1.0 - np.cos(s / r))])
    xy += np.random.default_rng(1).normal(0.0, 0.0005, xy.shape)
    fit = start_lag(t, xy, t0, 1.0 / r)
    assert fit.lag_s == pytest.approx(tau, rel=0.05) and fit.speed_mps == pytest.approx(v, rel=0.02)
    assert start_lag(t[t >= t0], xy[t >= t0], t0, 1.0) is None  # no rest position: no lag
    assert combine_lags([0.3, 0.31, 0.29, 5.0, None])[0] == pytest.approx(0.305)
    assert combine_lags([]) == (None, None)


def test_plan_is_long_enough_for_the_target_on_circles_up_to_two_metres():
    for profile in ("nominal", "stress"):
        cfg = build_config(profile)
        for d in plan_calibration(cfg, trajectory_kappa_range([load_trajectory("oval")])):
            kappa = true_curvature_response(cfg.plant, d.speed_mps, d.p,
                                            cfg.vehicle.max_track_speed_mps)
            if d.full_circle and abs(kappa) >= 0.5:  # R <= 2 m
                assert d.duration_s >= min(drift_duration_s(cfg, d.speed_mps, d.p),
                                           cfg.calibration.max_drive_s)
                assert d.check_after_s <= d.duration_s


def test_defaults_do_not_know_the_plants_hidden_values():
    for profile in ("nominal", "stress"):
        cfg = build_config(profile)
        assert cfg.controller.effective_gauge_m == cfg.vehicle.track_gauge_m  # geometric
        assert cfg.filter.model_lag_s == 0.2 != cfg.plant.actuator_lag_s
    cfg = build_config("nominal", overrides={"vehicle": {"track_gauge_m": 0.2}})
    assert cfg.controller.effective_gauge_m == 0.2


CHANGED_PLANT = {"gauge_expansion": 1.25, "actuator_lag_s": 0.40, "speed_noise_rel": 0.02}


def test_a_calibration_of_a_changed_plant_recovers_its_lag_and_tracks_as_the_true_values(
        tmp_path):
    base = {"plant": CHANGED_PLANT, "run": {"seed": 4, "laps": 2}}
    cfg = build_config("nominal", overrides={**base, "calibration": QUICK})
    oval = load_trajectory("oval")
    cal = calibrate_simulated(cfg, "changed", trajectory_kappa_range([oval]),
                              progress=lambda info: None)
    assert cal.actuator_lag_s == pytest.approx(0.40, rel=0.20)
    assert cal.actuator_lag_sigma_s is not None and cal.actuator_lag_sigma_s < 0.05
    gauge_m, gauge_sigma_m = cal.effective_gauge()
    assert gauge_m > 1.15 * cfg.vehicle.track_gauge_m and 0 < gauge_sigma_m < 0.01
    applied = apply_calibration(cfg, cal)
    assert applied.filter.model_lag_s == cal.actuator_lag_s
    assert applied.controller.effective_gauge_m == gauge_m

    _, through_cal, _ = run_simulated(cfg, tmp_path, calibration=cal, per_cycle_files=False)
    true_values = build_config("nominal", overrides={**base, "filter": {"model_lag_s": 0.40},
                                                     "controller": {"effective_gauge_m": 0.2}})
    _, with_truth, _ = run_simulated(true_values, tmp_path, per_cycle_files=False)
    rms_cal = through_cal["true_rms_mm"]["all"]["total"]
    rms_true = with_truth["true_rms_mm"]["all"]["total"]
    assert rms_cal <= 1.10 * rms_true, (rms_cal, rms_true)


def test_lag_and_gauge_are_stored_shown_and_old_files_still_read(tmp_path):
    cfg = build_config("nominal", overrides={"calibration": {
        "speeds_mps": [0.1], "p_values": [60, 140], "repeats": 1, "target_sigma_rel": 0.05}})
    cal = calibrate_simulated(cfg, "stored", progress=lambda info: None)
    path = save_calibration(cal, tmp_path / "new.json")
    back = load_calibration(path)
    assert back.actuator_lag_s == cal.actuator_lag_s
    assert back.drives[0].lag_s == cal.drives[0].lag_s and back.drives[0].n_windows > 0
    data = json.loads(path.read_text())
    assert data["version"] == 3 and data["effective_gauge_m"] == pytest.approx(
        cal.effective_gauge()[0])
    text = format_calibration(back)
    assert "actuator lag: 0." in text and "effective gauge:" in text and "SE[%]" in text
    # a version-1 file: no lag, no windows; read as it is, and the configured lag stays
    old = calibration_to_dict(cal)
    old["version"] = 1
    for key in ("actuator_lag_s", "actuator_lag_sigma_s", "effective_gauge_m",
                "effective_gauge_sigma_m", "steering_map"):
        del old[key]
    for d in old["drives"]:
        for key in ("lag_s", "lag_sigma_s", "n_windows"):
            del d[key]
    (tmp_path / "old.json").write_text(json.dumps(old))
    legacy = load_calibration(tmp_path / "old.json")
    assert legacy.actuator_lag_s is None and legacy.drives[0].n_windows == 0
    assert apply_calibration(cfg, legacy).filter.model_lag_s == cfg.filter.model_lag_s
    assert "not identified" in format_calibration(legacy)
