"""Lateral controllers behind one interface (`base.Controller`): `pid` (the paper's, the default),
`pure-pursuit`, `stanley`, `lqr` and `preview` (`laws.py`). `build_controller` makes the one a
config names. This module stays light (no scipy): the CLI checks names through it."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..config import CONTROLLERS
from .base import ControlInput, ControlOutput, Controller
from .pid import LateralController

if TYPE_CHECKING:
    from ..config import Config
    from ..vehicle import KappaOfP, POfKappa

__all__ = ["CONTROLLERS", "ControlInput", "ControlOutput", "Controller", "LateralController",
           "build_controller", "control_period_s", "guided_point_for",
           "term_columns"]

# each controller's own terms in samples.csv, beyond p_ff and p_fb (the classes' term_columns)
TERM_COLUMNS = {"pid": (), "pure-pursuit": ("pp_alpha_rad",), "stanley": ("stanley_steer_rad",),
                "lqr": ("lqr_integral_m_s", "lqr_kappa_act_1pm"),
                "preview": ("lqr_integral_m_s", "lqr_kappa_act_1pm")}


def term_columns(cfg: Config) -> tuple[str, ...]:
    """The samples.csv columns of the configured controller's own terms (beyond p_ff, p_fb).
    cfg comes from core.config.build_config, whose bounds admit only known names."""
    return TERM_COLUMNS[cfg.controller.name]


def guided_point_for(cfg: Config, declared: str) -> str:
    """The point whose deviation is regulated: the CG without pre-control (the paper's shifted
    prism is half of the pre-control), else controller.guided_point, else the trajectory's."""
    c = cfg.controller
    if not c.precontrol:
        return "cg"
    return c.guided_point or declared


def control_period_s(cfg: Config) -> float:
    """The control period the gains are computed for: one total-station measurement."""
    return 1.0 / cfg.total_station.rate_hz


def build_controller(cfg: Config, p_of_kappa: POfKappa, kappa_of_p: KappaOfP,
                     guided_offset_m: float) -> Controller:
    """The controller cfg.controller.name names, with its gains for the run's speed, the control
    period, the filter's model lag and the guided point's offset ahead of the CG [m]."""
    c = cfg.controller
    v, vmax = cfg.run.speed_mps, cfg.vehicle.max_track_speed_mps
    if c.name == "pid":
        return LateralController(c, cfg.gains(), p_of_kappa, vmax)
    from .laws import Lqr, PreviewLqr, PurePursuit, Stanley  # scipy: only when one is used

    if c.name == "pure-pursuit":
        return PurePursuit(c, v, p_of_kappa, kappa_of_p, vmax)
    if c.name == "stanley":
        return Stanley(c, v, p_of_kappa, kappa_of_p, vmax)
    kind = Lqr if c.name == "lqr" else PreviewLqr
    return kind(c, v, p_of_kappa, kappa_of_p, vmax, period_s=control_period_s(cfg),
                lag_s=cfg.filter.model_lag_s, offset_m=guided_offset_m)
