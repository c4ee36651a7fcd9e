"""The steering map of a calibrated run: eq. (9) with the fitted gauge or the PCHIP table, chosen
by leave-one-node-out cross-validation, recorded in the calibration file and the manifest, forced
by `[calibration] map`, and old files (no choice recorded) kept on their PCHIP table."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
from pathlib import Path

import numpy as np
import pytest

from core.calibration import (
    Calibration,
    CalibrationError,
    CurvePoint,
    SpeedCurve,
    apply_calibration,
    calibration_to_dict,
    load_calibration,
    save_calibration,
)
from core.calibration.drives import true_curvature_response
from core.calibration.maps import MAP_SETTINGS, choose_map, steering_maps
from core.config import BOUNDS, ConfigError, build_config
from core.estimation import load_recording, replay
from core.runner import plan_lap_run
from core.trajectory import load_trajectory
from core.vehicle import curvature_from_p, p_from_curvature
from dozer_tui.cli import main

P_VALUES = (60, 70, 80, 90, 95, 105, 110, 120, 130, 140, 150)
SPEEDS = (0.06, 0.10)


def _table(speed_mps: float, kappa_of_p, rel_se: float, rng) -> SpeedCurve:
    """Nodes at P_VALUES: kappa_of_p(p) plus noise of their standard error (rel_se of the
    curvature, at least 0.01 1/m); neighbours that do not increase are dropped, as pooling would
    merge them."""
    points: list[CurvePoint] = []
    for p in P_VALUES:
        k = kappa_of_p(p)
        se = max(rel_se * abs(k), 0.01)
        q = CurvePoint(k + se * rng.standard_normal(), float(p), se, 2, se)
        if not points or q.kappa > points[-1].kappa:
            points.append(q)
    return SpeedCurve(speed_mps, tuple(points))


def _stress_tables(seed: int) -> list[SpeedCurve]:
    """Noisy stress nodes: the stress plant's true steady-state curvature as driven (through the
    box's voltages and the tracks' 2 mm/s quantisation), 1.5 % standard errors."""
    cfg = build_config("stress")
    rng = np.random.default_rng(seed)

    def truth(v):
        return lambda p: true_curvature_response(cfg.plant, v, p, cfg.vehicle.max_track_speed_mps,
                                                 cfg.voltage)
    return [_table(v, truth(v), 0.015, rng) for v in SPEEDS]


def _calibration(curves, name="synthetic", choice=True) -> Calibration:
    return Calibration(name, "2026-12-24T00:00:00Z", {}, {"track_gauge_m": 0.16,
                                                        "prism_offset_m": 0.07},
                       tuple(c.speed_mps for c in curves), (), tuple(curves), actuator_lag_s=0.3,
                       map_choice=choose_map(curves) if choice else None)


def test_cross_validation_picks_eq9_on_noisy_stress_nodes_and_records_why():
    choice = choose_map(_stress_tables(0))
    assert choice.map == "eq9"
    errors = choice.cv_error_1pm
    assert errors["eq9"] < errors["pchip"]
    assert choice.nodes >= 15  # the inner nodes of both tables
    assert f"{errors['eq9']:.4f}" in choice.reason and f"{errors['pchip']:.4f}" in choice.reason
    assert "leave one p node out" in choice.method
    # not one lucky draw: most noise draws of the same dozer give the same answer
    assert sum(choose_map(_stress_tables(seed)).map == "eq9" for seed in range(1, 11)) >= 9


def test_the_chosen_eq9_map_is_closer_to_the_truth_than_the_pchip_table():
    cfg = build_config("stress")
    smooth_plant = dataclasses.replace(cfg.plant, quantisation_mps=0.0)  # the map under the steps
    cal = _calibration(_stress_tables(0))
    gauge_m, _ = cal.effective_gauge()
    curve = cal.curve(0.10)
    p = np.linspace(curve.points[0].p, curve.points[-1].p, 201)
    truth = np.array([true_curvature_response(smooth_plant, 0.10, x, 1.0) for x in p])
    eq9_worst = np.max(np.abs(curvature_from_p(p, gauge_m) - truth))
    pchip_worst = np.max(np.abs(curve.kappa_of_p(p) - truth))
    assert eq9_worst < 0.02 < pchip_worst, (eq9_worst, pchip_worst)


def test_pchip_is_kept_where_eq9_does_not_describe_the_dozer():
    # a dozer that drives straight over a wide band of p (a dead band eq. (9) has not), measured
    # precisely: the table's shape is real, and the cross-validation must keep it
    rng = np.random.default_rng(3)
    band = 2.0 * 12.0 / 212.0

    def dead_band(p):
        g = 2.0 * (p - 100.0) / (100.0 + p)
        return float(np.sign(g) * max(abs(g) - band, 0.0) / 0.2)
    curves = [_table(v, dead_band, 0.003, rng) for v in SPEEDS]
    choice = choose_map(curves)
    assert choice.map == "pchip", choice
    assert choice.cv_error_1pm["pchip"] < choice.cv_error_1pm["eq9"]
    assert "more than one standard error" in choice.reason


def test_too_few_nodes_keep_the_table():
    curve = SpeedCurve(0.1, (CurvePoint(-1.0, 70.0, 0.01, 2, 0.0),
                             CurvePoint(1.0, 130.0, 0.01, 2, 0.0)))
    choice = choose_map([curve])
    assert choice.map == "pchip" and "too few" in choice.reason


def test_the_choice_is_stored_and_a_file_from_before_it_keeps_its_pchip_table(tmp_path):
    cal = _calibration(_stress_tables(0))
    back = load_calibration(save_calibration(cal, tmp_path / "new.json"))
    assert back.map_choice == cal.map_choice and back.map_choice.map == "eq9"
    data = calibration_to_dict(cal)
    assert data["version"] == 3 and data["steering_map"]["map"] == "eq9"
    # a version-2 file: no steering_map; it loads, and its runs keep the PCHIP table
    old = dict(data, version=2)
    del old["steering_map"]
    (tmp_path / "old.json").write_text(json.dumps(old))
    legacy = load_calibration(tmp_path / "old.json")
    assert legacy.map_choice is None
    cfg = build_config("stress")
    plan = plan_lap_run(cfg, load_trajectory("oval"), legacy)
    assert plan.steering_map["map"] == "pchip"
    assert plan.steering_map["chosen_by"] == "calibration file"
    assert plan.p_of_kappa(0.5, 0.1) == legacy.p_of_kappa(0.5, 0.1)


def test_the_plan_steers_through_the_chosen_map_and_the_configuration_can_force_one():
    cal = _calibration(_stress_tables(0))
    oval = load_trajectory("oval")
    cfg = build_config("stress")
    plan = plan_lap_run(cfg, oval, cal)
    gauge_m = cal.effective_gauge()[0]
    assert plan.steering_map["map"] == "eq9"
    assert plan.steering_map["chosen_by"] == "cross-validation"
    assert plan.steering_map["cross_validation"]["cv_error_1pm"] == cal.map_choice.cv_error_1pm
    assert plan.cfg.controller.effective_gauge_m == gauge_m
    assert plan.p_of_kappa(0.8, 0.1) == p_from_curvature(0.8, gauge_m)
    assert plan.kappa_of_p(120.0, 0.1) == curvature_from_p(120.0, gauge_m)
    forced = build_config("stress", overrides={"calibration": {"map": "pchip"}})
    plan = plan_lap_run(forced, oval, cal)
    assert plan.steering_map["map"] == "pchip" and plan.steering_map["chosen_by"] == "config"
    assert plan.p_of_kappa(0.8, 0.1) == cal.p_of_kappa(0.8, 0.1)


def test_eq9_cannot_be_forced_on_tables_it_cannot_fit():
    # every node in the dead zone: no gauge
    curve = SpeedCurve(0.1, (CurvePoint(-1.0, 70.0, 0.0, 2, 0.0),
                             CurvePoint(1.0, 130.0, 0.0, 2, 0.0)))
    cal = _calibration([curve])
    cfg = apply_calibration(build_config(overrides={"calibration": {"map": "eq9"}}), cal)
    with pytest.raises(CalibrationError, match="map = \"eq9\" cannot be used"):
        steering_maps(cfg, cal)


def test_the_map_setting_has_a_range():
    assert set(BOUNDS["calibration.map"].choices) == set(MAP_SETTINGS)
    with pytest.raises(ConfigError, match="calibration.map"):
        build_config(overrides={"calibration": {"map": "spline"}})


def _batch(sessions_dir: Path, *args: str) -> Path:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        assert main(["--batch", "--laps", "1", "--seed", "3", "--sim-profile", "stress",
                     "--sessions-dir", str(sessions_dir), *args]) == 0
    return Path(out.getvalue().strip().splitlines()[-1].removeprefix("session: "))


def test_the_manifest_names_the_map_and_a_replay_runs_through_it(tmp_path):
    cal_file = save_calibration(_calibration(_stress_tables(0)), tmp_path / "eq9.json")
    session = _batch(tmp_path / "s", "--calibration", str(cal_file))
    manifest = json.loads((session / "manifest.json").read_text())
    record = manifest["steering_map"]
    assert record["map"] == "eq9" and record["chosen_by"] == "cross-validation"
    assert set(record["cross_validation"]["cv_error_1pm"]) == {"eq9", "pchip"}
    assert "eq. (9)" in record["reason"]
    # the replay takes the run's map (else its filtered states would differ)
    rec = load_recording(session)
    result = replay(rec)
    with open(session / "samples.csv") as fh:
        header = fh.readline().strip().split(",")
        column = header.index("pred_cg_e_m")
        recorded = [line.rstrip("\n").split(",")[column] for line in fh]
    assert [repr(v) for v in result.pred_e.tolist()] == recorded
    forced = tmp_path / "pchip.toml"
    forced.write_text('[calibration]\nmap = "pchip"\n')
    session = _batch(tmp_path / "s", "--calibration", str(cal_file), "--config", str(forced))
    record = json.loads((session / "manifest.json").read_text())["steering_map"]
    assert record["map"] == "pchip" and record["chosen_by"] == "config"
