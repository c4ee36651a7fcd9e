"""`pure-pursuit`: the arc from the guided point through the path point `lookahead_m` ahead of
its foot point ([controller.pure_pursuit])."""

from __future__ import annotations

import math

from .base import ControlInput, ControlOutput, LawSetup
from .curvature import CurvatureLaw


class PurePursuit(CurvatureLaw):
    """kappa = 2 sin(alpha) / L, alpha the bearing of the point ahead from the heading, L its
    distance. (Pursued from the CG instead, with the look-ahead counted from the prism's foot
    point, it tracked 30 % worse on the training seeds: the CG's arc is not the prism's.)"""

    name = "pure-pursuit"
    table = "pure_pursuit"
    term_columns = ("pp_alpha_rad",)

    def __init__(self, setup: LawSetup) -> None:
        super().__init__(setup)
        self.lookahead_m = setup.params.lookahead_m

    def gains(self) -> dict:
        return {"lookahead_m": self.lookahead_m}

    def step(self, x: ControlInput) -> ControlOutput:
        te, tn, _ = x.path_pose_at(x.station_m + self.lookahead_m)
        de, dn = te - x.guided_e_m, tn - x.guided_n_m
        dist = math.hypot(de, dn)
        alpha = math.atan2(dn, de) - x.cg_pose[2]
        kappa = 2.0 * math.sin(alpha) / dist if dist > 1e-6 else 0.0
        return self.output(kappa, 0.0, x.speed_mps, {"pp_alpha_rad": alpha})
