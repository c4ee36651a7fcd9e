"""`pure-pursuit`: the arc the guided point follows through the path point `lookahead_m` ahead of
its foot point ([controller.pure_pursuit])."""

from __future__ import annotations

import math

from .base import ControlInput, ControlOutput, LawSetup
from .curvature import CurvatureLaw


def arc_curvature(ahead_m: float, left_m: float, offset_m: float) -> float:
    """The CG's curvature that carries a point `offset_m` ahead of the CG on the body's axis
    through the target at (`ahead_m`, `left_m`) from the CG in the body's frame.

    The body turns about a centre on the CG's normal, at 1/kappa to the left; the guided point
    circles it at sqrt(1/kappa^2 + d^2), and so must the target: |T|^2 - 2 T_left / kappa = d^2,
    kappa = 2 T_left / (|T|^2 - d^2). With d = 0 it is the textbook 2 sin(alpha) / L. The
    textbook form from the guided point with the body's heading reads the guided point's own
    slant in a turn (atan(kappa d) to the axis, 0.09 rad on the oval's arcs) as a bearing to
    steer off: a curvature error of 2 * 0.09 / L, so its look-ahead had to stay a few cm."""
    denom = ahead_m * ahead_m + left_m * left_m - offset_m * offset_m
    return 2.0 * left_m / denom if denom > 1e-9 else 0.0


class PurePursuit(CurvatureLaw):
    """kappa of the CG such that the guided point's circle passes through the path point
    `lookahead_m` ahead of the guided point's foot point (`arc_curvature`)."""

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
        ce, cn, heading = x.cg_pose
        de, dn = te - ce, tn - cn
        c, s = math.cos(heading), math.sin(heading)
        ahead, left = de * c + dn * s, -de * s + dn * c
        kappa = arc_curvature(ahead, left, x.guided_offset_m)
        # the bearing of the target from the guided point, against the heading (as before)
        alpha = math.atan2(tn - x.guided_n_m, te - x.guided_e_m) - heading
        return self.output(kappa, 0.0, x.speed_mps, {"pp_alpha_rad": alpha})
