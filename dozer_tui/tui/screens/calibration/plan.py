"""The calibration plan as the operator edits and reads it: parsing the form's fields into a
config, the plan in a few lines, the curvatures it must cover, a fitted drive as a table row."""

from __future__ import annotations

import dataclasses
import math

from core.calibration import DriveResult
from core.calibration.drives import SETTLE_S, PlannedDrive, trajectory_kappa_range
from core.config import BOUNDS, CalibrationConfig, Config, LabConfig
from core.trajectory import builtin_names, load_trajectory
from core.trajectory.transform import for_run
from dozer_tui.options import RunOptions

from ...widgets.fields import range_text

# the fit first (p, speed, curvature, radius), so that a 40-column table shows it whole
FIT_COLUMNS = ("p", "cm/s", "kappa", "R m", "rms mm", "s_r mm", "outl", "rep", "kind")


class PlanFieldError(ValueError):
    """A plan field's value fails: `field` is the id of the field to mark."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


def parse_numbers(text: str, what: str, field: str, key: str, scale: float = 1.0,
                  unit: str = "") -> tuple[float, ...]:
    """'6, 10' -> (6.0, 10.0), each in BOUNDS[key]'s range (typed value times `scale`);
    PlanFieldError with a message for the operator."""
    span = range_text(key, scale, unit)
    parts = [t for t in text.replace(";", ",").replace(" ", ",").split(",") if t]
    try:
        values = tuple(float(t) for t in parts)
    except ValueError:
        raise PlanFieldError(field, f"{what}: numbers separated by commas, got '{text}'") from None
    if not values:
        raise PlanFieldError(field, f"{what}: empty; type numbers in {span}")
    bad = [v for v in values if not (math.isfinite(v) and BOUNDS[key].admits(v * scale))]
    if bad:
        raise PlanFieldError(field, f"{what} {bad[0]:g} is out of range {span}")
    return values


def edited_config(cfg: Config, speeds_cm_s: str, p_values: str, repeats: str) -> Config:
    """The config with the operator's plan edits (speeds in cm/s); PlanFieldError if one is
    bad (the ranges of core.config.BOUNDS, and what a table needs)."""
    speeds = tuple(sorted({v / 100.0 for v in parse_numbers(
        speeds_cm_s, "speeds", "speeds", "calibration.speeds_mps", 0.01, "cm/s")}))
    ps = parse_numbers(p_values, "p values", "ps", "calibration.p_values")
    if any(p >= 200 for p in ps):
        raise PlanFieldError("ps", "p values: below 200 (p = 100 drives straight)")
    if len({p for p in ps if p != 100}) < 2:  # a table needs two curvatures per speed
        raise PlanFieldError("ps", "p values: at least two other than 100")
    span = range_text("calibration.repeats")
    try:
        n = int(repeats)
    except ValueError:
        raise PlanFieldError("repeats", f"repeats: '{repeats}' is not a whole number; "
                                        f"type one in {span}") from None
    if not BOUNDS["calibration.repeats"].admits(n):
        raise PlanFieldError("repeats", f"repeats {n} is out of range {span}")
    cal = dataclasses.replace(cfg.calibration, speeds_mps=speeds, p_values=ps, repeats=n)
    return dataclasses.replace(cfg, calibration=cal)


def library_kappa_range(options: RunOptions) -> tuple[float, float]:
    """Curvatures of the trajectory library: the built-ins and the chosen trajectory."""
    trajs = [load_trajectory(n) for n in builtin_names()]
    try:
        trajs.append(options.trajectory_obj if options.trajectory_obj is not None
                     else for_run(load_trajectory(options.trajectory), options.to_config()))
    except Exception:
        pass  # a bad trajectory choice is reported on its own screen
    return trajectory_kappa_range(trajs)


def duration_text(seconds: float) -> str:
    minutes = int(round(seconds / 60.0))
    return f"{minutes // 60} h {minutes % 60:02d} min" if minutes >= 60 else f"{minutes} min"


def driving_time_s(cal_cfg: CalibrationConfig,
                   drives: list[PlannedDrive]) -> tuple[float, float]:
    """(expected, at most) seconds of driving: with `stop_at_target` a drive ends once its
    heading change is driven and its curvature's target met, expected at `check_after_s`; its
    planned `duration_s` is the bound for the noisiest dozer, not what a drive takes."""
    most = sum(d.duration_s + SETTLE_S for d in drives)
    if not cal_cfg.stop_at_target:
        return most, most
    return sum(d.check_after_s + SETTLE_S for d in drives), most


def total_fraction(info: dict) -> float:
    """The calibration's progress by drives done (the one under way by its own fraction),
    not by planned maxima: after the first of two drives it reads 50 %."""
    drives = int(info.get("drives") or 0)
    if drives <= 0:
        return float(info.get("total_fraction", 0.0))
    done = max(int(info.get("drive") or 1) - 1, 0)
    return min((done + float(info.get("drive_fraction", 0.0))) / drives, 1.0)


def plan_text(cal_cfg: CalibrationConfig, drives: list[PlannedDrive] | None = None,
              kappa_range: tuple[float, float] | None = None, lab: LabConfig | None = None) -> str:
    """The plan in a few short lines: drives and duration, speeds, repeats, p values (with the
    extension to the library's curvatures), drive length, floor (`lab`; None: the default)."""
    lab = lab or LabConfig()
    speeds = ", ".join(f"{v * 100:g}" for v in cal_cfg.speeds_mps)
    if drives is None:
        planned = sorted(cal_cfg.p_values)
        n = len(cal_cfg.speeds_mps) * len(planned) * cal_cfg.repeats
        head = f"[b]Plan[/b]  {n} drives"
    else:
        planned = sorted({d.p for d in drives})
        n = len(drives)
        expected_s, most_s = driving_time_s(cal_cfg, drives)
        head = (f"[b]Plan[/b]  {n} drives, about {duration_text(expected_s)} of driving"
                + (f" (at most {duration_text(most_s)})" if most_s > expected_s + 30 else ""))
    repeats = f"{cal_cfg.repeats} repeat{'s' if cal_cfg.repeats != 1 else ''}"
    lines = [head, f" speeds {speeds} cm/s, {repeats}",
             f" p {', '.join(f'{p:g}' for p in planned)}"]
    added = [p for p in planned if p not in cal_cfg.p_values]
    if kappa_range is not None:
        extra = f"+{', '.join(f'{p:g}' for p in added)}" if added else "nothing added"
        lines.append(f"   ({extra} for the library's curvature "
                     f"{kappa_range[0]:+.2f}..{kappa_range[1]:+.2f} 1/m)")
    lines += [f" each >= {cal_cfg.min_heading_change_rad:.1f} rad and >= "
              f"{cal_cfg.min_path_length_m:.1f} m, plus moving the dozer",
              f" floor E {lab.floor_min_e_m:g}..{lab.floor_max_e_m:g} m, "
              f"N {lab.floor_min_n_m:g}..{lab.floor_max_n_m:g} m"]
    return "\n".join(lines)


def radius_text(radius_m: float) -> str:
    """A radius in at most 5 characters (mm resolution where it fits): a wide radius (a drive
    near straight) widening its column pushed `rms mm` out of the table at 80 columns."""
    for decimals in (3, 2, 1):
        text = f"{radius_m:.{decimals}f}"
        if len(text) <= 5:
            return text
    return f"{radius_m:.0f}"


def fit_row(r: DriveResult) -> tuple[str, ...]:
    """A fitted drive as a row of FIT_COLUMNS."""
    def mm(x):
        return "-" if x is None or not math.isfinite(x) else f"{x * 1e3:.2f}"

    return (f"{r.p:g}", f"{r.speed_mps * 100:.0f}", f"{r.kappa_1pm:+.4f}",
            "-" if r.radius_prism_m is None else radius_text(r.radius_prism_m),
            mm(r.residual_rms_m), mm(r.sigma_r_m), str(r.outliers), str(r.repeat), r.kind)
