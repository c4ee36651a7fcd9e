"""What the curvature laws (`pure-pursuit`, `stanley`, `lqr`, `preview`) share: each commands a
curvature, limited to what [p_min, p_max] give at the run's speed, and the steering map turns
it into p."""

from __future__ import annotations

import math

from .base import ControlInput, ControlOutput, LawSetup, output_for_kappa


def heading_error(x: ControlInput) -> float:
    """The heading error against the one the guided point has on the path in steady turning:
    a point d ahead of the CG on a circle of curvature kappa moves at atan(kappa d) to the body
    axis, so the body heads that much inside the tangent at the guided point's foot (0.09 rad
    on the oval's 0.75 m arcs with the prism guided)."""
    return x.heading_err_rad + math.atan(x.kappa_1pm * x.guided_offset_m)


class CurvatureLaw:
    """The feed-forward switch, the curvature limits of [p_min, p_max] at the run's speed, the
    map to p. A law derives from it and gives `step`."""

    name = ""
    term_columns: tuple[str, ...] = ()

    def __init__(self, setup: LawSetup) -> None:
        cfg = setup.controller
        self.cfg = cfg
        self.p_of_kappa = setup.p_of_kappa
        self.vmax = setup.max_track_speed_mps
        self.feedforward = cfg.precontrol and cfg.feedforward
        self.kappa_min = float(setup.kappa_of_p(cfg.p_min, setup.speed_mps))
        self.kappa_max = float(setup.kappa_of_p(cfg.p_max, setup.speed_mps))

    def limit(self, kappa_1pm: float) -> float:
        return min(max(kappa_1pm, self.kappa_min), self.kappa_max)

    def output(self, kappa_cmd: float, kappa_ff: float, speed_mps: float, terms: dict) -> ControlOutput:
        c = self.cfg
        return output_for_kappa(self.limit(kappa_cmd), kappa_ff, speed_mps, self.p_of_kappa,
                                c.p_min, c.p_max, self.vmax, terms)

    def straight_ahead(self, speed_mps: float, kappa: float = 0.0) -> ControlOutput:
        k = kappa if self.feedforward else 0.0
        return self.output(k, k, speed_mps, {})
