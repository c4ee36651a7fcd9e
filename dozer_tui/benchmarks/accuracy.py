"""The bench's accuracy sections: `rms` (the reference scenario with and without pre-control),
`calibration` (laps through a fitted calibration against the ideal eq. (9)) and `controllers`
(every law on held-out seeds), all on the simulator.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from core.calibration.drives import trajectory_kappa_range, true_curvature_response
from core.config import build_config
from core.trajectory import load_trajectory

from ..assembly import run_simulated
from ..services import calibrate_simulated
from .common import _cells, _ms, _progress


def _scenario(tmp: Path, profile: str, precontrol: bool, seeds, calibration=None, gauge=None,
              filter_on: bool = True) -> dict:
    totals, tables, trues = [], [], []
    for seed in seeds:
        # the paper's law: its PID with and without pre-control
        over = {"run": {"seed": seed, "laps": 4},
                "controller": {"name": "pid", "precontrol": precontrol},
                "filter": {"enabled": filter_on}}
        if gauge is not None:
            over["controller"]["effective_gauge_m"] = gauge
        cfg = build_config(profile, overrides=over, calibrated=calibration is not None)
        result, summary, _ = run_simulated(cfg, tmp / "rms", calibration=calibration)
        if result.status != "completed":
            return {"status": result.status, "reason": result.reason}
        tables.append(_cells(summary["rms_mm"]))
        trues.append(_cells(summary.get("true_rms_mm")))
        totals.append(summary["rms_mm"]["all"]["total"])
    mean = lambda xs: round(sum(xs) / len(xs), 3)  # noqa: E731
    return {"measured_total_mm": mean(totals), "per_seed": tables,
            "true_total_mm": mean([t["total"] for t in trues if t]), "seeds": list(seeds)}


_CALIBRATIONS: dict = {}


def fitted_calibration(profile: str):
    """A calibration driven and fitted on the simulator (seed 99), once per profile and run."""
    if profile not in _CALIBRATIONS:
        cfg = build_config(profile, overrides={"run": {"seed": 99}})
        t0 = time.perf_counter()
        cal = calibrate_simulated(cfg, "bench-" + profile,
                                  trajectory_kappa_range([load_trajectory("oval")]),
                                  progress=lambda info: None)
        _CALIBRATIONS[profile] = (cal, time.perf_counter() - t0)
    return _CALIBRATIONS[profile]


def bench_rms(tmp: Path, seeds) -> dict:
    """The reference scenario (oval, 4 laps, 0.10 m/s, first lap excluded), measured RMS.

    with_precontrol: PID + pre-control through a calibration fitted on the simulator (the
    paper's configuration); with_precontrol_ideal_map: through the ideal eq. (9) with the
    configured effective gauge (what runs when no calibration is loaded);
    without_precontrol: PID only; without_filter: as with_precontrol, raw positions.
    """
    out = {}
    for profile in ("nominal", "stress"):
        cal, _ = fitted_calibration(profile)
        with_ff = _scenario(tmp, profile, True, seeds, calibration=cal)
        ideal = _scenario(tmp, profile, True, seeds)
        without = _scenario(tmp, profile, False, seeds)
        no_filter = _scenario(tmp, profile, True, seeds, calibration=cal, filter_on=False)
        _progress(f"rms {profile}: {with_ff.get('measured_total_mm')} mm with pre-control, "
                  f"{ideal.get('measured_total_mm')} mm through the ideal map, "
                  f"{without.get('measured_total_mm')} mm without, "
                  f"{no_filter.get('measured_total_mm')} mm without the filter")
        gain = None
        if "measured_total_mm" in with_ff and "measured_total_mm" in without:
            gain = round(1 - with_ff["measured_total_mm"] / without["measured_total_mm"], 3)
        out[profile] = {"with_precontrol": with_ff, "with_precontrol_ideal_map": ideal,
                        "without_precontrol": without, "without_filter": no_filter,
                        "precontrol_reduction": gain}
    return out


def calibration_accuracy(cal, cfg) -> dict:
    """Worst error of the fitted table against the simulator plant's true steady-state
    curvature at the driven p values, per speed, as a multiple of the tolerance
    max(2 % of kappa, 0.01 1/m) (<= 1 meets it)."""
    out = {}
    for curve in cal.curves:
        worst = (0.0, None, None, None)
        for point in curve.points:
            for p in point.p_values:
                truth = true_curvature_response(cfg.plant, curve.speed_mps, p,
                                                cfg.vehicle.max_track_speed_mps, cfg.voltage)
                ratio = abs(point.kappa - truth) / max(0.02 * abs(truth), 0.01)
                if ratio > worst[0]:
                    worst = (ratio, p, truth, point.kappa)
        out[str(curve.speed_mps)] = {"worst_ratio": round(worst[0], 2), "at_p": worst[1],
                                     "true_kappa": round(worst[2], 4) if worst[2] is not None else None,
                                     "fitted_kappa": round(worst[3], 4) if worst[3] is not None else None}
    return out


def node_coverage(cal, cfg) -> dict:
    """Each table point against its own standard error: how many hold the plant's true
    steady-state curvature within 2 SE, and the SE in % of the curvature where R <= 2 m."""
    inside, total, se_pct = 0, 0, []
    for curve in cal.curves:
        for q in curve.points:
            truth = sum(true_curvature_response(cfg.plant, curve.speed_mps, p,
                                                cfg.vehicle.max_track_speed_mps, cfg.voltage)
                        for p in q.p_values) / len(q.p_values)
            total += 1
            inside += abs(q.kappa - truth) <= 2 * q.sigma_kappa
            if abs(q.kappa) >= 0.5:
                se_pct.append(100 * q.sigma_kappa / abs(q.kappa))
    return {"within_2_se": inside, "nodes": total,
            "se_pct_r_le_2m": {"median": round(sorted(se_pct)[len(se_pct) // 2], 2),
                               "max": round(max(se_pct), 2),
                               "at_most_1pct": sum(s <= 1.0 for s in se_pct),
                               "nodes": len(se_pct)} if se_pct else None}


def bench_calibration(tmp: Path, seeds) -> dict:
    """Laps through the fitted calibration vs the ideal eq. (9) with the geometric gauge."""
    out = {}
    for profile in ("nominal", "stress"):
        cal, wall = fitted_calibration(profile)
        cfg = build_config(profile)
        fitted = _scenario(tmp, profile, True, seeds, calibration=cal)
        geometric = _scenario(tmp, profile, True, seeds, gauge=cfg.vehicle.track_gauge_m)
        _progress(f"calibration {profile}: fitted {fitted.get('measured_total_mm')} mm, "
                  f"ideal eq. (9) with geometric gauge {geometric.get('measured_total_mm')} mm")
        out[profile] = {"calibration_wall_s": round(wall, 2), "drives": len(cal.drives),
                        "accuracy_vs_truth": calibration_accuracy(cal, cfg),
                        "uncertainty_vs_truth": node_coverage(cal, cfg),
                        "actuator_lag_s": {"fitted": cal.actuator_lag_s,
                                           "sigma": cal.actuator_lag_sigma_s,
                                           "plant": cfg.plant.actuator_lag_s},
                        "fitted_effective_gauge_m": {str(c.speed_mps): round(c.effective_gauge_m(), 4)
                                                     for c in cal.curves},
                        "fitted_calibration": fitted, "ideal_geometric_gauge": geometric}
    return out


CONTROLLER_SEEDS = (11, 12, 13)  # held out: the gains were tuned on seeds 1-3

# What a perfectly identified estimator does with this sensor (an EKF given the plant's hidden
# step model, speed-noise states and map, with a law tuned for it; issue 23): true total RMS [mm]
# through the seed-99 calibration, seeds 11-13, 4 laps, lap 1 out. Each law's true total is
# shown as a ratio to it.
PERFECTLY_IDENTIFIED_MM = {"nominal": 0.470, "stress": 1.064}


def estimate_error_at_command_mm(session_path: Path) -> float | None:
    """The estimate's lateral error at the command time [mm, RMS across the path]: the filter's
    pose predicted to each cycle's command time (what the law acted on) against the plant's
    true prism there, over the counted laps, from a replay of the session with its own settings
    (core.estimation.truth_errors). None without truth or filter."""
    from core.estimation import load_recording, replay, truth_errors

    rec = load_recording(session_path, require_filter=False)
    if not rec.had_filter:
        return None
    errors = truth_errors(replay(rec))
    return errors["command"]["rms_across_mm"] if errors else None


SEGMENTS = ("straight", "clothoid", "circle", "total")


def _mean_cells(tables: list[dict]) -> dict:
    return {k: round(sum(t[k] for t in tables) / len(tables), 3) for k in SEGMENTS}


def bench_controllers(tmp: Path, seeds=CONTROLLER_SEEDS, laps: int = 4) -> dict:
    """Every controller, and the PID without pre-control or either half of it (the paper's
    Table 2), on held-out seeds under both profiles:
    the oval at 0.10 m/s, 4 laps, lap 1 excluded, through a calibration fitted on the simulator
    (`fitted_calibration`: its map, lag and gauge, as a lab run would have them; the defaults
    know none of the plant's hidden values). Measured and true RMS
    per segment, the mean over the seeds, each seed's true total, per-cycle compute p99; a
    table on stderr, with the estimate's lateral error at the command time (RMS across the
    path, `estimate_error_at_command_mm`) and the true total as a ratio to the perfectly
    identified estimator's (PERFECTLY_IDENTIFIED_MM). `goal`: the default controller's true
    total against the best baseline, and against the perfectly identified figure."""
    from core.config import ControllerConfig
    from core.controllers import CONTROLLERS

    variants = [(name, {"name": name}) for name in CONTROLLERS]
    variants += [("pid-no-precontrol", {"name": "pid", "precontrol": False}),  # the paper's Table 2
                 ("pid-no-feedforward", {"name": "pid", "feedforward": False}),  # each half alone
                 ("pid-cg-guided", {"name": "pid", "guided_point": "cg"})]
    out: dict = {"seeds": list(seeds), "laps": laps, "default": ControllerConfig().name}
    lines = [f"{'controller':<18} {'profile':<8} {'measured str/clo/arc/total mm':>31}  "
             f"{'true str/clo/arc/total mm':>27}  {'est@cmd mm':>10}  {'true/ideal':>10}  p99 ms"]
    for profile in ("nominal", "stress"):
        rows = {}
        cal, _ = fitted_calibration(profile)
        for label, ctl in variants:
            measured, true, compute, per_seed, estimate = [], [], [], [], []
            for seed in seeds:
                cfg = build_config(profile, overrides={"run": {"seed": seed, "laps": laps},
                                                       "controller": ctl}, calibrated=True)
                result, summary, path = run_simulated(cfg, tmp / "controllers", calibration=cal)
                if result.status != "completed":
                    rows[label] = {"status": result.status, "reason": result.reason}
                    break
                measured.append(_cells(summary["rms_mm"]))
                true.append(_cells(summary["true_rms_mm"]))
                per_seed.append(true[-1]["total"])
                compute.extend(result.cycle_compute_s)
                estimate.append(estimate_error_at_command_mm(path))
            else:
                known = [e for e in estimate if e is not None]
                t_total = _mean_cells(true)["total"]
                rows[label] = {"measured_mm": _mean_cells(measured), "true_mm": _mean_cells(true),
                               "true_total_per_seed_mm": per_seed,
                               "estimate_error_at_command_mm": (
                                   round(sum(known) / len(known), 3) if known else None),
                               "true_total_vs_perfectly_identified": round(
                                   t_total / PERFECTLY_IDENTIFIED_MM[profile], 3),
                               "cycle_compute_ms_p99": _ms(compute, 99)}
            r = rows[label]
            if "true_mm" in r:
                m, t = r["measured_mm"], r["true_mm"]
                est = r["estimate_error_at_command_mm"]
                lines.append(f"{label:<18} {profile:<8} "
                             + " ".join(f"{m[k]:7.2f}" for k in SEGMENTS) + "  "
                             + " ".join(f"{t[k]:6.2f}" for k in SEGMENTS)
                             + f"  {est if est is not None else float('nan'):10.2f}"
                             + f"  {r['true_total_vs_perfectly_identified']:10.2f}"
                             + f"  {r['cycle_compute_ms_p99']:.3f}")
            else:
                lines.append(f"{label:<18} {profile:<8} {r['status']}: {r['reason']}")
            _progress(lines[-1])
        default = rows.get(out["default"], {}).get("true_mm", {}).get("total")
        baselines = {k: v["true_mm"]["total"] for k, v in rows.items()
                     if k in ("pure-pursuit", "stanley", "lqr") and "true_mm" in v}
        best = min(baselines, key=baselines.get) if baselines else None
        rows["goal"] = {"default_true_total_mm": default, "best_baseline": best,
                        "best_baseline_true_total_mm": baselines.get(best),
                        "reduction": (round(1 - default / baselines[best], 3)
                                      if default and best else None),
                        "perfectly_identified_true_total_mm": PERFECTLY_IDENTIFIED_MM[profile],
                        "default_vs_perfectly_identified": (
                            round(default / PERFECTLY_IDENTIFIED_MM[profile], 3)
                            if default else None)}
        out[profile] = rows
    print("\n".join(lines), file=sys.stderr, flush=True)
    return out
