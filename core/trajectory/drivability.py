"""Drivability of a trajectory for the configured dozer, checked at load, before a session exists.

A trajectory is refused (TrajectoryError, exit 2) when
- its curvature needs a steering ratio p beyond the controller's limits (p_min .. p_max by the
  ideal eq. (9) with the effective gauge), keeping STEERING_HEADROOM of the range for the feedback,
  or beyond a pivot turn;
- the outer track would have to run faster than the maximum track speed at the chosen speed;
- its curvature changes faster than the steering follows: from straight to the tightest drivable
  curvature within the distance the dozer covers in one actuator lag (curvature jumps at element
  joints are allowed: the pre-control steps, the feedback absorbs the transient);
- it is open and shorter than its run-in ([run] run_in_m, left out of the tables), one measured
  stretch (MEASURED_POSITIONS positions at the run's speed) and the distance the dozer needs to
  stop from the run's speed (one measurement period, then the actuator lag);
- it runs back over itself (two stretches closer than OVERLAP_M, parallel or antiparallel
  within 30 degrees, that are not neighbours along the path); a crossing, as in the eight, is fine.
Each refusal names the station, in the design's own stationing when the trajectory has one
(LandXML staStart), and what to change. Open paths are allowed; `describe_closure` labels them.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from ..numeric import wrap_pi
from .closure import DEFAULT_TOLERANCE, ClosureTolerance
from .geometry import TrajectoryError
from .transform import check_on_floor

if TYPE_CHECKING:
    from ..config import Config
    from .path import Trajectory

STEERING_HEADROOM = 0.8  # the path may need at most this fraction of the steerable curvature
OVERLAP_M = 0.16  # two stretches closer than this (about the track gauge) overlap
# An open path's measured stretch holds at least this many positions: the RMS of n independent
# deviations has a relative standard error of 1 / sqrt(2 n), 7 % for 100.
MEASURED_POSITIONS = 100
_OVERLAP_COS = math.cos(math.radians(30.0))
_SAMPLE_M = 0.005  # curvature samples along the path
_OVERLAP_SAMPLE_M = 0.02  # position samples for the overlap search
_SCALE_HINT = "a larger model scale (--scale 1:N with a smaller N)"


def curvature_limit_1pm(cfg: Config, speed_mps: float | None = None) -> float:
    """The largest |curvature| [1/m] a path may need: the tighter of the p limits and the track
    speed limit at speed_mps (default cfg.run.speed_mps), times STEERING_HEADROOM."""
    v = cfg.run.speed_mps if speed_mps is None else speed_mps
    return STEERING_HEADROOM * min(_steerable_1pm(cfg), _track_speed_limit_1pm(cfg, v))


def _steerable_1pm(cfg: Config) -> float:
    """The largest |curvature| [1/m] the p limits steer, at any speed."""
    b = cfg.controller.effective_gauge_m
    # eq. (9): kappa = 2 (p - 100) / (B (100 + p)); the tighter side of p_min .. p_max
    return min(2.0 * (cfg.controller.p_max - 100.0) / (b * (100.0 + cfg.controller.p_max)),
               2.0 * (100.0 - cfg.controller.p_min) / (b * (100.0 + cfg.controller.p_min)))


def _track_speed_limit_1pm(cfg: Config, speed_mps: float) -> float:
    """The largest |curvature| [1/m] at which the outer track, v (1 + |kappa| B / 2), stays within
    the maximum track speed."""
    return 2.0 * (cfg.vehicle.max_track_speed_mps / speed_mps - 1.0) / cfg.controller.effective_gauge_m


def stop_distance_m(cfg: Config) -> float:
    """How far [m] the dozer runs on after the stop is due, from cfg.run.speed_mps: until the next
    position shows it (one measurement period), then the tracks' first-order lag (v tau)."""
    return cfg.run.speed_mps * (1.0 / cfg.total_station.rate_hz + cfg.filter.model_lag_s)


def measured_stretch_m(cfg: Config) -> float:
    """The shortest stretch [m] an open path's tables are measured on: MEASURED_POSITIONS
    positions at the run's speed."""
    return MEASURED_POSITIONS * cfg.run.speed_mps / cfg.total_station.rate_hz


def station_text(traj: Trajectory, s_m: float) -> str:
    """'station 3.456 m', or in the design's own stationing 'station 1003.456 m (3.456 m along the
    path)'."""
    design = traj.design
    sta = None if design is None else design.station_m(s_m)
    if sta is None or abs(sta - s_m) < 5e-4:
        return f"station {s_m:.3f} m"
    return f"station {sta:.3f} m ({s_m:.3f} m along the path)"


def check_drivable(traj: Trajectory, cfg: Config) -> None:
    """Raise TrajectoryError naming the station, the reason and the remedy if the dozer cannot
    drive traj (or, first, with its size against the floor's if it does not fit on the lab floor)."""
    check_on_floor(traj, cfg)
    s = np.arange(0.0, traj.length_m, _SAMPLE_M)
    k = np.asarray(traj.curvature_at(s))
    i = int(np.argmax(np.abs(k)))
    _check_radius(traj, cfg, float(s[i]), float(k[i]))
    dk = np.abs(traj.curvature_rate_at(s))
    j = int(np.argmax(dk))
    _check_rate(traj, cfg, float(s[j]), float(dk[j]))
    _check_open_length(traj, cfg)
    _check_overlap(traj)


def _check_radius(traj: Trajectory, cfg: Config, s_m: float, k: float) -> None:
    limit = curvature_limit_1pm(cfg)
    if abs(k) <= limit:
        return
    v = cfg.run.speed_mps
    b = cfg.controller.effective_gauge_m
    kb = abs(k) * b
    if kb >= 2.0:
        need = "a turn tighter than a pivot turn"
    else:
        need = f"p = {100.0 * (2.0 + k * b) / (2.0 - k * b):.0f} %"
    steerable = STEERING_HEADROOM * _steerable_1pm(cfg)
    if abs(k) <= steerable:  # the track speed limit binds: slower steers it
        # STEERING_HEADROOM * 2 (vmax / v - 1) / B >= |k|
        v_ok = cfg.vehicle.max_track_speed_mps / (1.0 + abs(k) * b / (2.0 * STEERING_HEADROOM))
        remedy = (f"lower the speed to at most {_floor3(v_ok)} m/s ([run] speed_mps, --speed), or "
                  f"widen the curve by {abs(k) / limit:.2f} times: {_SCALE_HINT}")
    else:
        remedy = (f"no speed steers it: widen the curve by at least {abs(k) / steerable:.2f} times "
                  f"(radius {1.0 / steerable:.3f} m): {_SCALE_HINT}, a section without this curve "
                  f"(--stations) or wider p limits ([controller] p_min, p_max)")
    raise TrajectoryError(
        f"{traj.source}: not drivable at {station_text(traj, s_m)}: radius {1.0 / abs(k):.4f} m needs "
        f"{need}; the tightest radius the dozer steers at {v:g} m/s is "
        f"{1.0 / limit:.3f} m (p {cfg.controller.p_min:g} .. {cfg.controller.p_max:g} %, maximum "
        f"track speed {cfg.vehicle.max_track_speed_mps:g} m/s, {100 * (1 - STEERING_HEADROOM):.0f} % "
        f"kept for the feedback): {remedy}")


def _rate_limit(cfg: Config, speed_mps: float) -> float:
    """The fastest curvature change [1/m per m] the steering follows at speed_mps: the tightest
    curvature within the distance covered in one actuator lag."""
    lag = cfg.filter.model_lag_s
    return math.inf if lag <= 0.0 else curvature_limit_1pm(cfg, speed_mps) / (speed_mps * lag)


def _check_rate(traj: Trajectory, cfg: Config, s_m: float, dk: float) -> None:
    v = cfg.run.speed_mps
    rate_limit = _rate_limit(cfg, v)
    if dk <= rate_limit:
        return
    lo, hi = 0.0, v  # the limit grows as the speed falls: bisect for the speed that follows dk
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _rate_limit(cfg, mid) >= dk else (lo, mid)
    slower = f"lower the speed to at most {_floor3(lo)} m/s ([run] speed_mps, --speed), or " if lo >= 1e-3 else ""
    raise TrajectoryError(
        f"{traj.source}: not drivable at {station_text(traj, s_m)}: the curvature changes by "
        f"{dk:.1f} 1/m per m; the steering follows at most {rate_limit:.1f} 1/m per m at "
        f"{v:g} m/s (actuator lag {cfg.filter.model_lag_s:g} s): {slower}longer transitions: "
        f"{_SCALE_HINT} (the change falls with the square of the scale) or longer clothoids in the "
        f"design")


def _check_open_length(traj: Trajectory, cfg: Config) -> None:
    if traj.closed:
        return
    run_in, measured, stop = cfg.run.run_in_m, measured_stretch_m(cfg), stop_distance_m(cfg)
    need = run_in + measured + stop
    if traj.length_m >= need:
        return
    v = cfg.run.speed_mps
    raise TrajectoryError(
        f"{traj.source}: not drivable: the open path is {traj.length_m:.3f} m long (it ends at "
        f"{station_text(traj, traj.length_m)}); it needs at least {need:.3f} m: {run_in:g} m run-in "
        f"([run] run_in_m), {measured:.3f} m measured ({MEASURED_POSITIONS} positions at "
        f"{cfg.total_station.rate_hz:g} Hz and {v:g} m/s) and {stop:.3f} m to stop (actuator lag "
        f"{cfg.filter.model_lag_s:g} s): a longer section (--stations), {_SCALE_HINT}, or a lower "
        f"speed ([run] speed_mps, --speed)")


def _floor3(v: float) -> str:
    """v rounded down to 3 decimals (a speed that is within the limit as printed)."""
    return f"{math.floor(v * 1000.0) / 1000.0:.3f}"


def _check_overlap(traj: Trajectory) -> None:
    n = max(8, math.ceil(traj.length_m / _OVERLAP_SAMPLE_M))
    s = np.arange(n) * (traj.length_m / n)
    e, north, th = traj.pose_at(s)
    pairs = cKDTree(np.column_stack([e, north])).query_pairs(OVERLAP_M, output_type="ndarray")
    if len(pairs) == 0:
        return
    i, j = pairs[:, 0], pairs[:, 1]
    along = np.abs(s[j] - s[i])
    if traj.closed:
        along = np.minimum(along, traj.length_m - along)
    c = np.cos(th[i] - th[j])
    # neighbours along the path are always close: only stretches further apart than a half turn
    # of the overlap distance count
    bad = (along > math.pi * OVERLAP_M) & (np.abs(c) > _OVERLAP_COS)
    if not np.any(bad):
        return
    m = int(np.flatnonzero(bad)[0])
    a, b = int(i[m]), int(j[m])
    d = math.hypot(e[a] - e[b], north[a] - north[b])
    if c[m] < 0.0:
        how = "in reverse"
        remedy = (f"the tracks would run over the same ground: a section that goes one way (--stations), "
                  f"or the return at least {OVERLAP_M:g} m away")
    else:
        how = "in the same direction"
        remedy = "a section that passes once (--stations)"
        e0, n0, h0 = traj.pose_at(0.0)
        e1, n1, h1 = traj.pose_at(traj.length_m)
        gap = math.hypot(e1 - e0, n1 - n0)
        if not traj.closed and gap < OVERLAP_M:  # its end runs onto its start: a loop left open
            remedy = (f"if it is a loop (its end is {gap * 1e3:.3g} mm and "
                      f"{abs(float(wrap_pi(h1 - h0))) * 1e3:.3g} mrad from its start), a closure "
                      f"tolerance that admits it ([run] closure_tol_m, closure_tol_rad); else {remedy}")
    raise TrajectoryError(
        f"{traj.source}: not drivable: the path runs back over itself {how} at "
        f"{station_text(traj, float(s[b]))}, {d * 1e3:.0f} mm from {station_text(traj, float(s[a]))} "
        f"(closer than {OVERLAP_M:g} m): {remedy}")


def describe_closure(traj: Trajectory, tol: ClosureTolerance = DEFAULT_TOLERANCE) -> str:
    """'yes', 'yes, within 1 mm / 1 mrad: ...' (the misclosure of a loop closed by `closure`), or
    'no (open: the end is ... from the start)', with the closure tolerance when the end is near."""
    if traj.closed:
        return "yes" if traj.closure is None else f"yes, {traj.closure.describe()}"
    e0, n0, h0 = traj.pose_at(0.0)
    e1, n1, h1 = traj.pose_at(traj.length_m)
    gap = math.hypot(e1 - e0, n1 - n0)
    if gap >= 10.0 * max(tol.m, 1e-3):
        return f"no (open: the end is {gap:.3f} m from the start)"
    dh = abs(float(wrap_pi(h1 - h0)))
    return (f"no (open: the end is {gap * 1e3:.3f} mm and {dh * 1e3:.3f} mrad from the start; a loop "
            f"closes within {tol.text()}, [run] closure_tol_m and closure_tol_rad)")
