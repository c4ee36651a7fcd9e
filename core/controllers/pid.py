"""`pid`: the paper's lateral controller, PID on the lateral deviation plus curvature pre-control
(paper, section 3.2).

p = p_ff + p_fb, with p_ff the steering parameter that drives the trajectory's curvature at the
anticipated station (through the steering calibration, or the ideal eq. (9) inverse with an
effective gauge), and p_fb = -(Kp e + Ki int(e) + Kd de/dt): a deviation to the left (e > 0)
lowers p, which turns right. Anti-windup: the integral is clamped and frozen while the output
saturates. The derivative is taken on the deviation through a first-order filter.
"""

from __future__ import annotations

from ..vehicle import track_speeds_from_p
from .base import ControlInput, ControlOutput, LawSetup


class LateralController:
    """Its gains are [controller] gains_precontrol, or gains_feedback_only without pre-control;
    derivative_filter_s and integral_limit_m_s are [controller] keys too."""

    name = "pid"
    term_columns: tuple[str, ...] = ()  # p_ff and p_fb are its terms, as the paper records them

    def __init__(self, setup: LawSetup) -> None:
        self.cfg = setup.controller
        self.gains_ = setup.cfg.gains()
        self.p_of_kappa = setup.p_of_kappa
        self.vmax = setup.max_track_speed_mps
        self.reset()

    def reset(self) -> None:
        self._integral = 0.0
        self._deriv = 0.0
        self._last_e: float | None = None
        self._last_t: float | None = None

    def gains(self) -> dict:
        return {"kp": self.gains_.kp, "ki": self.gains_.ki, "kd": self.gains_.kd,
                "derivative_filter_s": self.cfg.derivative_filter_s,
                "integral_limit_m_s": self.cfg.integral_limit_m_s}

    def feedforward(self, kappa_ahead: float, speed_mps: float) -> float:
        if not (self.cfg.precontrol and self.cfg.feedforward):
            return 100.0
        return float(self.p_of_kappa(kappa_ahead, speed_mps))

    def step(self, x: ControlInput) -> ControlOutput:
        return self.step_on(x.t_s, x.lat_dev_m, x.kappa_ahead_1pm, x.speed_mps)

    def step_on(self, t_s: float, lat_dev_m: float, kappa_ahead: float, speed_mps: float) -> ControlOutput:
        """The law on its four inputs: time [s], deviation [m], curvature ahead [1/m], speed."""
        g = self.gains_
        c = self.cfg
        e = lat_dev_m
        dt = 0.0 if self._last_t is None else max(0.0, t_s - self._last_t)
        if self._last_e is not None and dt > 0:
            raw = (e - self._last_e) / dt
            a = dt / (c.derivative_filter_s + dt) if c.derivative_filter_s > 0 else 1.0
            self._deriv += a * (raw - self._deriv)
        p_ff = self.feedforward(kappa_ahead, speed_mps)
        integral = self._integral + e * dt
        lim = c.integral_limit_m_s
        integral = min(max(integral, -lim), lim)
        p_fb = -(g.kp * e + g.ki * integral + g.kd * self._deriv)
        p_raw = p_ff + p_fb
        p = min(max(p_raw, c.p_min), c.p_max)
        saturated = p != p_raw
        if not saturated:
            self._integral = integral  # frozen while saturated: no windup
        self._last_e, self._last_t = e, t_s
        v_l, v_r, clipped = track_speeds_from_p(speed_mps, p, self.vmax)
        return ControlOutput(p, p_ff, p - p_ff, v_l, v_r, clipped or saturated)

    def straight_ahead(self, speed_mps: float, kappa: float = 0.0) -> ControlOutput:
        """The command before the first measurement: pre-control only."""
        p = self.feedforward(kappa, speed_mps)
        p = min(max(p, self.cfg.p_min), self.cfg.p_max)
        v_l, v_r, clipped = track_speeds_from_p(speed_mps, p, self.vmax)
        return ControlOutput(p, p, 0.0, v_l, v_r, clipped)

