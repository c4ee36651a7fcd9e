"""Drivability of a trajectory for the configured dozer, checked at load, before a session exists.

A trajectory is refused (TrajectoryError, exit 2) when
- its curvature needs a steering ratio p beyond the controller's limits (p_min .. p_max by the
  ideal eq. (9) with the effective gauge), keeping STEERING_HEADROOM of the range for the feedback,
  or beyond a pivot turn;
- the outer track would have to run faster than the maximum track speed at the chosen speed;
- its curvature changes faster than the steering follows: from straight to the tightest drivable
  curvature within the distance the dozer covers in one actuator lag (curvature jumps at element
  joints are allowed: the pre-control steps, the feedback absorbs the transient);
- it runs back over itself (two stretches closer than OVERLAP_M, parallel or antiparallel
  within 30 degrees, that are not neighbours along the path); a crossing, as in the eight, is fine.
Open paths are allowed; `describe_closure` labels them.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from .geometry import TrajectoryError
from .transform import check_on_floor

if TYPE_CHECKING:
    from ..config import Config
    from .path import Trajectory

STEERING_HEADROOM = 0.8  # the path may need at most this fraction of the steerable curvature
OVERLAP_M = 0.16  # two stretches closer than this (about the track gauge) overlap
_OVERLAP_COS = math.cos(math.radians(30.0))
_SAMPLE_M = 0.005  # curvature samples along the path
_OVERLAP_SAMPLE_M = 0.02  # position samples for the overlap search


def curvature_limit_1pm(cfg: Config) -> float:
    """The largest |curvature| [1/m] a path may need: the tighter of the p limits and the track
    speed limit at cfg.run.speed_mps, times STEERING_HEADROOM."""
    b = cfg.controller.effective_gauge_m
    # eq. (9): kappa = 2 (p - 100) / (B (100 + p)); the tighter side of p_min .. p_max
    k_p = min(2.0 * (cfg.controller.p_max - 100.0) / (b * (100.0 + cfg.controller.p_max)),
              2.0 * (100.0 - cfg.controller.p_min) / (b * (100.0 + cfg.controller.p_min)))
    # outer track v (1 + |kappa| B / 2) at most the maximum track speed
    k_v = 2.0 * (cfg.vehicle.max_track_speed_mps / cfg.run.speed_mps - 1.0) / b
    return STEERING_HEADROOM * min(k_p, k_v)


def check_drivable(traj: Trajectory, cfg: Config) -> None:
    """Raise TrajectoryError naming the station and the reason if the dozer cannot drive traj
    (or, first, with its size against the floor's if it does not fit on the lab floor)."""
    check_on_floor(traj, cfg)
    limit = curvature_limit_1pm(cfg)
    s = np.arange(0.0, traj.length_m, _SAMPLE_M)
    k = np.asarray(traj.curvature_at(s))
    i = int(np.argmax(np.abs(k)))
    if abs(k[i]) > limit:
        b = cfg.controller.effective_gauge_m
        kb = abs(k[i]) * b
        if kb >= 2.0:
            need = "a turn tighter than a pivot turn"
        else:
            p = 100.0 * (2.0 + k[i] * b) / (2.0 - k[i] * b)
            need = f"p = {p:.0f} %"
        raise TrajectoryError(
            f"{traj.source}: not drivable at station {s[i]:.3f} m: radius {1.0 / abs(k[i]):.4f} m needs "
            f"{need}; the tightest radius the dozer steers at {cfg.run.speed_mps:g} m/s is "
            f"{1.0 / limit:.3f} m (p {cfg.controller.p_min:g} .. {cfg.controller.p_max:g} %, maximum "
            f"track speed {cfg.vehicle.max_track_speed_mps:g} m/s, {100 * (1 - STEERING_HEADROOM):.0f} % "
            f"kept for the feedback)")
    rate_limit = limit / (cfg.run.speed_mps * cfg.filter.model_lag_s)
    dk = np.abs(traj.curvature_rate_at(s))
    j = int(np.argmax(dk))
    if dk[j] > rate_limit:
        raise TrajectoryError(
            f"{traj.source}: not drivable at station {s[j]:.3f} m: the curvature changes by "
            f"{dk[j]:.1f} 1/m per m; the steering follows at most {rate_limit:.1f} 1/m per m at "
            f"{cfg.run.speed_mps:g} m/s (actuator lag {cfg.filter.model_lag_s:g} s)")
    _check_overlap(traj)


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
    if np.any(bad):
        m = int(np.flatnonzero(bad)[0])
        a, b = int(i[m]), int(j[m])
        how = "in reverse" if c[m] < 0.0 else "in the same direction"
        d = math.hypot(e[a] - e[b], north[a] - north[b])
        raise TrajectoryError(
            f"{traj.source}: not drivable: the path runs back over itself {how} at station "
            f"{s[b]:.3f} m, {d * 1e3:.0f} mm from station {s[a]:.3f} m (closer than {OVERLAP_M:g} m)")


def describe_closure(traj: Trajectory) -> str:
    """'yes', or 'no (open: the end is X m from the start)'."""
    if traj.closed:
        return "yes"
    e0, n0, _ = traj.pose_at(0.0)
    e1, n1, _ = traj.pose_at(traj.length_m)
    return f"no (open: the end is {math.hypot(e1 - e0, n1 - n0):.3f} m from the start)"

