"""Automated steering calibration: the plan of constant-p drives (paper, section 4).

Each planned drive starts from a pose chosen so that its expected circle stays on the lab floor;
a drive whose circle does not fit drives an arc along the floor and stops before the floor edge.
The plan is driven by the one control loop: `core.calibration.procedure.CalibrationRun` puts the
dozer at each start pose (`reposition(pose)`: the simulator moves the plant, on hardware the
operator is asked to carry the dozer there), settles, holds p until a stop condition of the
drive (`TargetCheck` among them), and fits it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..interfaces import DozerError
from ..lab import EDGE_MARGIN_M, Floor
from ..plant import steady_state_curvature
from ..vehicle import curvature_from_p, p_from_curvature, track_speeds_from_p
from .fitting import combine_repeats, process_drive
from .model import CalibrationError

if TYPE_CHECKING:
    from ..config import CalibrationConfig, Config, PlantConfig, VoltageConfig
    from ..trajectory import Trajectory
    from .model import DriveResult

# The map used only to plan drive lengths and start poses: the ideal eq. (9) with a generously
# expanded gauge, so the real dozer (which turns less than ideal) still completes its circle.
PLANNING_GAUGE_FACTOR = 1.5
FLOOR_MARGIN_M = EDGE_MARGIN_M  # the circles keep the dozer's body on the floor
SETTLE_S = 1.0
PLANNING_NOISE_CORR_S = 1.0  # correlation time of the track-speed noise the plan assumes
SIGMA_MARGIN = 1.4  # a drive aims at this much below its share of the target (twice the time)
REST_S = 0.6  # positions at rest kept before each drive's command: the start of its lag fit


@dataclass(frozen=True)
class PlannedDrive:
    index: int
    speed_mps: float
    p: float
    repeat: int
    start_pose: tuple[float, float, float]  # prism E, N, heading
    duration_s: float
    full_circle: bool
    check_after_s: float = 0.0  # `stop_at_target` checks from then on (the heading's need met)


def required_p_range(kappa_min: float, kappa_max: float, gauge_m: float) -> tuple[float, float]:
    """p values that cover a curvature range [1/m] with margin (the real dozer turns less than
    eq. (9) says)."""
    g = gauge_m * PLANNING_GAUGE_FACTOR
    return (p_from_curvature(kappa_min * 1.1, g), p_from_curvature(kappa_max * 1.1, g))


def p_set(cal_cfg: CalibrationConfig, kappa_range: tuple[float, float] | None,
          gauge_m: float) -> list[float]:
    """The configured p values, extended in steps of 10 to cover `kappa_range` (1/m)."""
    ps = sorted({float(p) for p in cal_cfg.p_values if p != 100})
    if kappa_range is not None:
        lo, hi = required_p_range(kappa_range[0], kappa_range[1], gauge_m)
        while ps[0] > lo:
            ps.insert(0, ps[0] - 10.0)
        while ps[-1] < hi:
            ps.append(ps[-1] + 10.0)
    return [p for p in ps if p > 0]


def drive_sigma_target_rel(cal_cfg: CalibrationConfig) -> float:
    """The standard error one drive aims at, relative to its curvature: the table point (the
    mean of `repeats` drives) then reaches `target_sigma_rel`. A point's error is
    max(scatter, sigma) / sqrt(n), and the scatter of two repeats is itself uncertain: the
    margin SIGMA_MARGIN keeps most points within the target."""
    return cal_cfg.target_sigma_rel * math.sqrt(cal_cfg.repeats) / SIGMA_MARGIN


def drift_duration_s(cfg: Config, speed_mps: float, p: float) -> float:
    """Driving time [s] after which a drive's curvature reaches `drive_sigma_target_rel` if
    each track's speed has relative noise `planning_noise_rel` with
    PLANNING_NOISE_CORR_S correlation: the curvature then wanders with relative noise
    n sqrt(v_l^2 + v_r^2) / |v_r - v_l|, and its mean over T seconds with
    that times sqrt(2 tau / T)."""
    c = cfg.calibration
    v_l, v_r, _ = track_speeds_from_p(speed_mps, p, cfg.vehicle.max_track_speed_mps)
    if abs(v_r - v_l) < 1e-9:
        return 0.0
    ratio = c.planning_noise_rel * math.hypot(v_l, v_r) / (abs(v_r - v_l)
                                                            * drive_sigma_target_rel(c))
    return 2.0 * PLANNING_NOISE_CORR_S * ratio * ratio


def plan_calibration(cfg: Config,
                     kappa_range: tuple[float, float] | None = None) -> list[PlannedDrive]:
    """The drives of a calibration on the lab floor ([lab]), each circle (or arc) within it."""
    cal_cfg = cfg.calibration
    gauge = cfg.vehicle.track_gauge_m
    lab = Floor.of(cfg)
    floor = (lab.min_e_m, lab.min_n_m, lab.max_e_m, lab.max_n_m)
    if floor[2] - floor[0] < 1.0 or floor[3] - floor[1] < 1.0:
        raise DozerError(f"the lab floor {lab.describe()} is smaller than 1 x 1 m ([lab] floor_*)")
    cx, cy = (floor[0] + floor[2]) / 2, (floor[1] + floor[3]) / 2
    room = min(floor[2] - floor[0], floor[3] - floor[1]) - 2 * FLOOR_MARGIN_M
    drives = []
    for speed in cal_cfg.speeds_mps:
        for p in p_set(cal_cfg, kappa_range, gauge):
            kappa = curvature_from_p(p, gauge * PLANNING_GAUGE_FACTOR)
            radius = abs(1.0 / kappa)
            transient_s = cal_cfg.transient_length_m / speed
            need_s = max(cal_cfg.min_heading_change_rad * radius, cal_cfg.min_path_length_m) / speed
            left = p > 100
            check_after_s = transient_s + need_s
            if 2 * radius <= room + FLOOR_MARGIN_M / 2:  # the drive's stop line, not the plan's
                start = (cx, cy - radius if left else cy + radius, 0.0)
                full = True
                duration = transient_s + min(max(need_s, drift_duration_s(cfg, speed, p)),
                                             cal_cfg.max_drive_s)
            else:  # arc along the long side of the floor, away from the edge it curves towards
                start = (floor[0] + FLOOR_MARGIN_M, floor[1] + FLOOR_MARGIN_M if left
                         else floor[3] - FLOOR_MARGIN_M, 0.0)
                full = False
                duration = check_after_s
            for rep in range(1, cal_cfg.repeats + 1):
                drives.append(PlannedDrive(len(drives), speed, p, rep, start, duration, full,
                                           min(check_after_s, duration)))
    return drives


class TargetCheck:
    """`stop_at_target`: whether a drive's curvature has reached its standard-error target,
    checked once the heading change the plan asks for is driven (`check_after_s`), then every
    CHECK_FRACTION of the rest of the planned time (each check refits the whole drive). The
    first repeat of a p aims at `drive_sigma_target_rel`; the last at the table point's error,
    this drive combined with the `earlier` ones, reaching `target_sigma_rel` (so a point whose
    repeats disagree drives on towards its planned length)."""

    CHECK_FRACTION = 0.1

    def __init__(self, cfg: Config, drive: PlannedDrive, t_start_s: float,
                 earlier: list[DriveResult]) -> None:
        c = cfg.calibration
        self.cfg, self.drive, self.t_start_s, self.earlier = cfg, drive, t_start_s, earlier
        self.target_rel = drive_sigma_target_rel(c)
        self.next_s = t_start_s + drive.check_after_s
        self.every_s = max(self.CHECK_FRACTION * (drive.duration_s - drive.check_after_s), 1.0)

    def reached(self, now_s: float, times: list[float], pts: list) -> bool:
        if now_s < self.next_s:
            return False
        self.next_s = now_s + self.every_s
        c = self.cfg.calibration
        try:
            r = process_drive(times, pts, self.drive.speed_mps, self.drive.p,
                              self.cfg.vehicle.prism_offset_m, c.transient_length_m,
                              n_windows=c.windows, t_command_s=self.t_start_s, fit_lag=False)
        except CalibrationError:
            return False
        if self.drive.repeat >= c.repeats and self.earlier:
            point = combine_repeats([*self.earlier, r])[0]
            return point.kappa != 0.0 and point.sigma_kappa <= c.target_sigma_rel * abs(point.kappa)
        return r.kappa_1pm != 0.0 and r.sigma_kappa <= self.target_rel * abs(r.kappa_1pm)


def true_curvature_response(plant_cfg: PlantConfig, speed_mps: float, p: float,
                            max_track_speed_mps: float,
                            voltage: VoltageConfig | None = None) -> float:
    """The simulator plant's noise-free steady-state CG curvature for a constant p (for tests).
    With `voltage`, the speeds go through the simulated interface box's voltage round trip as
    the driven ones do: at a quantisation tie its last bit decides which step a track gets."""
    v_l, v_r, _ = track_speeds_from_p(speed_mps, p, max_track_speed_mps)
    if voltage is not None:
        v_l = voltage.left.speed(voltage.left.volts(v_l))
        v_r = voltage.right.speed(voltage.right.volts(v_r))
    return steady_state_curvature(plant_cfg, v_l, v_r)


def trajectory_kappa_range(trajectories: Iterable[Trajectory]) -> tuple[float, float]:
    """The curvature range [1/m] the trajectories need, always including 0 (straights)."""
    lo, hi = 0.0, 0.0
    for traj in trajectories:
        k = traj.points(0.05)["curvature_1pm"]
        lo, hi = min(lo, float(k.min())), max(hi, float(k.max()))
    return lo, hi
