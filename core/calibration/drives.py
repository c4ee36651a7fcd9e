"""Automated steering calibration: the plan of constant-p drives and driving it (paper, section 4).

A procedure, not a driver: it sees positions and sends track speeds through the same interfaces
as the lap runner. Each planned drive starts from a pose chosen so that its expected circle stays
on the lab floor; a drive whose circle does not fit drives an arc along the floor and stops before
the floor edge. Before each drive the dozer is put at its start pose by `reposition(pose)`: the
simulator moves the plant, on hardware the operator is asked to carry the dozer there.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..interfaces import DozerError
from ..plant import steady_state_curvature
from ..vehicle import curvature_from_p, p_from_curvature, track_speeds_from_p
from .fitting import build_calibration, process_drive

if TYPE_CHECKING:
    from ..config import CalibrationConfig, Config, PlantConfig
    from ..interfaces import Clock, PositionSource, TrackCommandSink
    from ..trajectory import Trajectory
    from .model import Calibration, DriveResult

# The map used only to plan drive lengths and start poses: the ideal eq. (9) with a generously
# expanded gauge, so the real dozer (which turns less than ideal) still completes its circle.
PLANNING_GAUGE_FACTOR = 1.5
FLOOR_MARGIN_M = 0.25
SETTLE_S = 1.0


@dataclass(frozen=True)
class PlannedDrive:
    index: int
    speed_mps: float
    p: float
    repeat: int
    start_pose: tuple[float, float, float]  # prism E, N, heading
    duration_s: float
    full_circle: bool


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


def plan_calibration(cfg: Config,
                     kappa_range: tuple[float, float] | None = None) -> list[PlannedDrive]:
    cal_cfg = cfg.calibration
    gauge = cfg.vehicle.track_gauge_m
    floor = (cal_cfg.floor_min_e_m, cal_cfg.floor_min_n_m, cal_cfg.floor_max_e_m,
             cal_cfg.floor_max_n_m)
    if floor[2] - floor[0] < 1.0 or floor[3] - floor[1] < 1.0:
        raise DozerError(f"calibration floor {floor} is smaller than 1 x 1 m")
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
            if 2 * radius <= room:
                start = (cx, cy - radius if left else cy + radius, 0.0)
                full = True
                duration = transient_s + need_s
            else:  # arc along the long side of the floor, away from the edge it curves towards
                start = (floor[0] + FLOOR_MARGIN_M, floor[1] + FLOOR_MARGIN_M if left
                         else floor[3] - FLOOR_MARGIN_M, 0.0)
                full = False
                duration = transient_s + need_s
            for rep in range(1, cal_cfg.repeats + 1):
                drives.append(PlannedDrive(len(drives), speed, p, rep, start, duration, full))
    return drives


def inside_floor(cal_cfg: CalibrationConfig, e: float, n: float, margin: float = 0.0) -> bool:
    return (cal_cfg.floor_min_e_m + margin <= e <= cal_cfg.floor_max_e_m - margin
            and cal_cfg.floor_min_n_m + margin <= n <= cal_cfg.floor_max_n_m - margin)


Progress = Callable[[dict], None]


def run_calibration(cfg: Config, source: PositionSource, sink: TrackCommandSink, clock: Clock,
                    reposition: Callable[[tuple[float, float, float]], None], name: str,
                    kappa_range: tuple[float, float] | None = None,
                    progress: Progress | None = None,
                    should_stop: Callable[[], bool] | None = None, seed: int = 0) -> Calibration:
    """Drive the plan and fit it. `progress` gets a dict per update (drive, fractions, message);
    `should_stop` is polled and ends the run with the tracks stopped (DozerError)."""
    plan = plan_calibration(cfg, kappa_range)
    progress = progress or (lambda info: None)
    should_stop = should_stop or (lambda: False)
    rng = np.random.default_rng(seed)
    cal_cfg = cfg.calibration
    d = cfg.vehicle.prism_offset_m
    results: list[DriveResult] = []
    source.start(clock.now())
    total_s = sum(drive.duration_s for drive in plan)
    done_s = 0.0
    try:
        for drive in plan:
            t, xy = _drive(cfg, drive, source, sink, clock, reposition, should_stop,
                           lambda frac, pts: progress({  # pts: the drive's last 600 positions
                               "drive": drive.index + 1, "drives": len(plan), "p": drive.p,
                               "speed_mps": drive.speed_mps, "repeat": drive.repeat,
                               "drive_fraction": frac,
                               "total_fraction": (done_s + frac * drive.duration_s) / total_s,
                               "points": len(pts),
                               "xy": pts,
                               "message": f"drive {drive.index + 1}/{len(plan)}: p = {drive.p:g} "
                                          f"at {drive.speed_mps:.2f} m/s, repeat {drive.repeat}"}))
            done_s += drive.duration_s
            result = process_drive(t, xy, drive.speed_mps, drive.p, d, cal_cfg.transient_length_m,
                                   rng=rng, repeat=drive.repeat)
            results.append(result)
            progress({"drive": drive.index + 1, "drives": len(plan), "p": drive.p,
                      "speed_mps": drive.speed_mps, "repeat": drive.repeat, "drive_fraction": 1.0,
                      "total_fraction": done_s / total_s, "result": result,
                      "message": f"drive {drive.index + 1}/{len(plan)} fitted: {result.kind}, "
                                 f"kappa = {result.kappa_1pm:+.4f} 1/m"})
    finally:
        sink.stop_tracks(clock.now())
        source.stop()
    return build_calibration(name, results, instrument=source.identity(),
                             vehicle={"track_gauge_m": cfg.vehicle.track_gauge_m,
                                      "prism_offset_m": d},
                             meta={"plan": [drive.__dict__ for drive in plan]})


def _drive(cfg: Config, drive: PlannedDrive, source: PositionSource, sink: TrackCommandSink,
           clock: Clock, reposition: Callable[[tuple[float, float, float]], None],
           should_stop: Callable[[], bool],
           report: Callable[[float, list[tuple[float, float]]], None],
           ) -> tuple[np.ndarray, np.ndarray]:
    """One planned drive: stop, reposition, settle, then hold p until its time is up or the
    prism nears the floor edge. Returns the measurement epochs [s] and positions (n, 2) [m]."""
    cal_cfg = cfg.calibration
    sink.stop_tracks(clock.now())
    reposition(drive.start_pose)
    t_settle = clock.now() + SETTLE_S
    while clock.now() < t_settle:  # let stale positions from before the move pass
        source.poll(clock.now())
        clock.sleep_until(min(t_settle, clock.now() + 0.05))
    source.poll(clock.now())
    v_l, v_r, _ = track_speeds_from_p(drive.speed_mps, drive.p, cfg.vehicle.max_track_speed_mps)
    t_start = clock.now()
    t_end = t_start + drive.duration_s
    times: list[float] = []
    pts: list[tuple[float, float]] = []
    last_arrival = t_start
    sink.send(t_start, v_l, v_r)
    next_report = t_start
    while True:
        now = clock.now()
        if should_stop():
            raise DozerError("calibration stopped by the operator; tracks stopped")
        for m in source.poll(now):
            last_arrival = now
            if m.t_meas_s >= t_start:
                times.append(m.t_meas_s)
                pts.append((m.e_m, m.n_m))
        if now - last_arrival > cfg.run.max_measurement_age_s + 2.0:
            raise DozerError(f"calibration drive {drive.index + 1}: no position for "
                             f"{now - last_arrival:.1f} s; tracks stopped. Check the prism lock")
        off_floor = pts and not inside_floor(cal_cfg, pts[-1][0], pts[-1][1], FLOOR_MARGIN_M / 2)
        if now >= t_end or off_floor:
            break
        sink.send(now, v_l, v_r)  # keeps the interface box's watchdog fed
        if now >= next_report:
            report(min(1.0, (now - t_start) / drive.duration_s), list(pts[-600:]))
            next_report = now + 1.0
        hint = source.next_arrival_hint(now)
        wake = now + cfg.run.poll_period_s if hint is None else max(now, min(hint, now + 0.1))
        clock.sleep_until(wake)
    sink.stop_tracks(clock.now())
    return np.asarray(times), np.asarray(pts).reshape(-1, 2)


def true_curvature_response(plant_cfg: PlantConfig, speed_mps: float, p: float,
                            max_track_speed_mps: float) -> float:
    """The simulator plant's noise-free steady-state CG curvature for a constant p (for tests)."""
    v_l, v_r, _ = track_speeds_from_p(speed_mps, p, max_track_speed_mps)
    return steady_state_curvature(plant_cfg, v_l, v_r)


def trajectory_kappa_range(trajectories: Iterable[Trajectory]) -> tuple[float, float]:
    """The curvature range [1/m] the trajectories need, always including 0 (straights)."""
    lo, hi = 0.0, 0.0
    for traj in trajectories:
        k = traj.points(0.05)["curvature_1pm"]
        lo, hi = min(lo, float(k.min())), max(hi, float(k.max()))
    return lo, hi
