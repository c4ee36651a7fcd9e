"""What a lateral control law is built with, what it is given each cycle and what it gives back.

A law is a class (`Controller` says what it has) built once per run with a `LawSetup`. The
runner builds one `ControlInput` per control cycle (the filtered pose predicted to the command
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
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

from ..interfaces import DozerError, with_fast_of
from ..vehicle import KappaOfP, POfKappa, track_speeds_from_p

if TYPE_CHECKING:
    from ..config import Config, ControllerConfig


class ControlLawError(DozerError):
    """A plug-in law raised, or gave something other than a ControlOutput, during the run: the
    runner ends the run in its safe stop with this as the reason."""


@dataclass(frozen=True)
class LawSetup:
    """What a law is built with, once per run. cfg: the run's whole configuration (the
    [controller] table is `controller`: p_min, p_max, the feed-forward switches, the integral
    limit). params: the law's gains: a built-in law's [controller.TABLE] dataclass when it
    declares a `table`, else a dict of its `params` defaults with [controller.params] applied.
    speed_mps: the run's speed; period_s: the control period (one station measurement); lag_s:
    the tracks' first-order lag as modelled (a calibration's identified lag, else the
    [filter] model_lag_s default); guided_offset_m: the guided point's distance ahead of the CG;
    p_of_kappa / kappa_of_p: the steering map (the calibration's, else the ideal eq. (9))."""

    cfg: Config
    params: Any
    speed_mps: float
    period_s: float
    lag_s: float
    guided_offset_m: float
    p_of_kappa: POfKappa
    kappa_of_p: KappaOfP

    @property
    def controller(self) -> ControllerConfig:
        return self.cfg.controller

    @property
    def max_track_speed_mps(self) -> float:
        return self.cfg.vehicle.max_track_speed_mps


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
    """A lateral control law (docs/controllers.md). The class is called with one `LawSetup` once
    per run (gains computed then; it may be built more than once, so no side effects), then
    `straight_ahead` gives the command before the first measurement and `step` one per cycle.

    Class attributes, all optional: `name` (for the session's folder name), `term_columns`
    (its own samples.csv columns: `step`'s `terms` keys), `params` (its gains' defaults, name ->
    number, bool, text or list: [controller.params] overrides them) or, built-in laws only,
    `table` (the [controller.TABLE] dataclass in core.config holding its gains). `gains`, if
    there, gives the gains as used for the manifest (else the params are recorded)."""

    name: ClassVar[str]
    term_columns: ClassVar[tuple[str, ...]]

    def __init__(self, setup: LawSetup) -> None: ...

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
