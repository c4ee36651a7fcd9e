"""What a lateral controller is given each cycle and what it gives back.

The runner builds one `ControlInput` per control cycle (the filtered pose predicted to the command
time, its projection on the path, the speed, the steering map, the period) and asks the
controller for a `ControlOutput`: the steering parameter p, split into its feed-forward and
feedback parts, the track speeds, and the controller's own terms for samples.csv.

Signs: lateral deviation and heading error are positive to the LEFT of the direction of travel,
curvature positive for left turns (p > 100). A controller turns right (lowers p) when left of
the path.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from ..interfaces import with_fast_of
from ..vehicle import KappaOfP, POfKappa, track_speeds_from_p


@with_fast_of  # the runner builds one per cycle: ControlInput.of(**fields)
@dataclass(frozen=True)
class ControlInput:
    """One cycle's view of the vehicle and the path, at the command time `t_s`.

    cg_pose: CG (e [m], n [m], heading [rad] CCW), predicted to t_s by the filter (without a
    filter: the measured point with the path's heading). guided_e_m / guided_n_m: the point whose
    deviation is regulated (the prism or the CG, as the trajectory says), guided_offset_m its
    distance ahead of the CG. station_m, lat_dev_m, heading_err_rad (vehicle heading minus the
    path's at the foot point, wrapped to [-pi, pi)), kappa_1pm: the guided point's projection.
    kappa_ahead_1pm: the path curvature at station + v * lookahead_s (the feed-forward's).
    to_end_m: path length left on an open path (inf on a closed one). curvature_at and
    path_pose_at: the path's curvature / pose (e, n, heading) at a station, for preview laws.
    """

    t_s: float
    period_s: float
    cg_pose: tuple[float, float, float]
    guided_e_m: float
    guided_n_m: float
    guided_offset_m: float
    station_m: float
    lat_dev_m: float
    heading_err_rad: float
    kappa_1pm: float
    kappa_ahead_1pm: float
    to_end_m: float
    speed_mps: float
    p_of_kappa: POfKappa
    kappa_of_p: KappaOfP
    curvature_at: Callable[[float], float]
    path_pose_at: Callable[[float], tuple[float, float, float]]


@dataclass(frozen=True)
class ControlOutput:
    p: float
    p_ff: float
    p_fb: float
    v_left_mps: float
    v_right_mps: float
    clipped: bool  # a track speed hit the maximum (both scaled) or p hit its limits
    terms: dict = field(default_factory=dict)  # the controller's own terms for samples.csv


class Controller(Protocol):
    """A lateral control law. Built once per run (gains computed then); `step` runs per cycle."""

    name: str

    def step(self, x: ControlInput) -> ControlOutput: ...

    def straight_ahead(self, speed_mps: float, kappa: float = 0.0) -> ControlOutput:
        """The command before the first measurement: feed-forward only."""
        ...

    def gains(self) -> dict:
        """The gains as used (for the manifest), plain JSON-able values."""
        ...



def output_for_kappa(kappa_cmd_1pm: float, kappa_ff_1pm: float, x_speed_mps: float,
                     p_of_kappa: POfKappa, p_min: float, p_max: float, vmax_mps: float,
                     terms: dict) -> ControlOutput:
    """The output of a law that commands a curvature: p through the steering map, limited to
    [p_min, p_max]; p_ff is the feed-forward curvature's p, p_fb the rest."""
    p_ff = float(p_of_kappa(kappa_ff_1pm, x_speed_mps)) if kappa_ff_1pm != 0.0 else 100.0
    p_raw = float(p_of_kappa(kappa_cmd_1pm, x_speed_mps))
    p = min(max(p_raw, p_min), p_max)
    v_l, v_r, clipped = track_speeds_from_p(x_speed_mps, p, vmax_mps)
    return ControlOutput(p, p_ff, p - p_ff, v_l, v_r, clipped or p != p_raw, terms)
