"""What a loaded calibration changes in a run's configuration: the actuator lag it identified
(the filter's motion model and the LQR forms' model) and the effective gauge it fitted (the
ideal eq. (9) map, which the manifest records beside the tables). Which map p <-> kappa the
filter and the controllers get, the tables or eq. (9), is `maps.steering_maps`'s choice."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

from .model import gauge_usable

if TYPE_CHECKING:
    from ..config import Config
    from .model import Calibration


def apply_calibration(cfg: Config, cal: Calibration) -> Config:
    """`cfg` with the calibration's lag in `filter.model_lag_s` and its effective gauge in
    `controller.effective_gauge_m`; a value the calibration lacks (an old file without the lag,
    a table eq. (9) cannot fit) keeps the configured one."""
    gauge_m, _ = cal.effective_gauge()
    controller = cfg.controller
    if gauge_usable(gauge_m):
        controller = replace(controller, effective_gauge_m=gauge_m)
    filt = cfg.filter
    if cal.actuator_lag_s is not None and math.isfinite(cal.actuator_lag_s):
        filt = replace(filt, model_lag_s=float(cal.actuator_lag_s))
    return replace(cfg, controller=controller, filter=filt)
