"""Lateral control laws behind one interface (`base.Controller`), one file each: `pid` (the
paper's, the default), `pure-pursuit`, `stanley`, `lqr` and `preview`, and plug-ins from outside
the project (`package.module:Class`, `path/to/file.py:Class`), all found through `registry`.
`build_controller` makes the one a config names. This module stays light (no scipy): the CLI
checks names through it."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .base import ControlInput, ControlLawError, Controller, ControlOutput, LawSetup, output_for_kappa
from .registry import BUILT_IN, CONTROLLERS, Law, resolve_law

if TYPE_CHECKING:
    from ..config import Config
    from ..vehicle import KappaOfP, POfKappa

__all__ = ["BUILT_IN", "CONTROLLERS", "ControlInput", "ControlLawError", "ControlOutput",
           "Controller", "Law", "LawSetup", "build_controller", "control_period_s",
           "guided_point_for", "law_record", "output_for_kappa", "resolve_law", "term_columns"]


def term_columns(cfg: Config) -> tuple[str, ...]:
    """The samples.csv columns of the configured law's own terms (beyond p_ff, p_fb).
    ConfigError if the law cannot be found or loaded."""
    return resolve_law(cfg.controller.name).term_columns


def law_record(cfg: Config, law: Controller) -> dict:
    """For the manifest: where the configured law came from (`origin`), its params as
    configured and the gains as `law`, built from cfg, uses them."""
    return resolve_law(cfg.controller.name).record(cfg, law)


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
    """The law cfg.controller.name names, built with its gains for the run's speed, the control
    period, the filter's model lag and the guided point's offset ahead of the CG [m].
    ConfigError if it cannot be loaded or built."""
    law = resolve_law(cfg.controller.name)
    return law.build(LawSetup(cfg, law.params(cfg), speed_mps=cfg.run.speed_mps,
                              period_s=control_period_s(cfg), lag_s=cfg.filter.model_lag_s,
                              guided_offset_m=guided_offset_m, p_of_kappa=p_of_kappa,
                              kappa_of_p=kappa_of_p))
