"""`stanley`: kappa = kappa_ff - k_heading (psi + atan(k_dev e / v)) ([controller.stanley])."""

from __future__ import annotations

import math

from .base import ControlInput, ControlOutput, LawSetup
from .curvature import CurvatureLaw, heading_error


class Stanley(CurvatureLaw):
    """The front-axle law of Stanley (Thrun et al. 2006) with the guided point as the front axle
    and a curvature gain in place of the steering angle."""

    name = "stanley"
    table = "stanley"
    term_columns = ("stanley_steer_rad",)

    def __init__(self, setup: LawSetup) -> None:
        super().__init__(setup)
        self.g = setup.params

    def gains(self) -> dict:
        return {"k_heading_1pm": self.g.k_heading_1pm, "k_dev_1ps": self.g.k_dev_1ps}

    def step(self, x: ControlInput) -> ControlOutput:
        g = self.g
        steer = heading_error(x) + math.atan(g.k_dev_1ps * x.lat_dev_m / max(x.speed_mps, 1e-3))
        kappa_ff = x.kappa_ahead_1pm if self.feedforward else 0.0
        return self.output(kappa_ff - g.k_heading_1pm * steer, kappa_ff, x.speed_mps,
                           {"stanley_steer_rad": steer})
