"""`lqr`: a discrete LQR on the path-relative model plus the curvature feed-forward at the
look-ahead station ([controller.lqr]).

The path-relative model (linearised, CG at speed v, guided point d ahead), shared with `preview`:
  d/dt int(e) = e,  de/dt = v psi + d v delta,  dpsi/dt = v delta,  ddelta/dt = (u - delta) / tau
with e the guided point's lateral deviation, psi the heading error, delta the actual curvature
(after the first-order actuator lag tau) minus the path's, u the commanded curvature minus the
path's. The gains are computed once, at construction, for the run's speed and control period.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from .base import ControlInput, ControlOutput, LawSetup
from .curvature import CurvatureLaw, heading_error

if TYPE_CHECKING:
    from ..config import LqrWeights


def path_model(speed_mps: float, offset_m: float, lag_s: float, period_s: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """The path-relative model (module docstring) discretised with a zero-order hold at
    period_s: (A, B), states (int e, e, psi, delta), input u."""
    v, d = speed_mps, offset_m
    tau = max(lag_s, 1e-3)
    a = np.array([[0.0, 1.0, 0.0, 0.0],
                  [0.0, 0.0, v, d * v],
                  [0.0, 0.0, 0.0, v],
                  [0.0, 0.0, 0.0, -1.0 / tau]])
    b = np.array([[0.0], [0.0], [0.0], [1.0 / tau]])
    m = np.zeros((5, 5))
    m[:4, :4], m[:4, 4:] = a, b
    phi = expm(m * period_s)
    return phi[:4, :4], phi[:4, 4:]


def lqr_gains(w: LqrWeights, speed_mps: float, offset_m: float, lag_s: float, period_s: float):
    """(K, P, A, B) of the discrete LQR on the path model: u = -K x minimises
    sum x'Qx + u'Ru with Q = diag(q_integral, q_dev, q_heading, q_lag), R = r_kappa."""
    A, B = path_model(speed_mps, offset_m, lag_s, period_s)
    Q = np.diag([w.q_integral, w.q_dev, w.q_heading, w.q_lag])
    R = np.array([[w.r_kappa]])
    P = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P, A, B


class Lqr(CurvatureLaw):
    """LQR on (int e, e, psi, delta) plus the curvature feed-forward at the look-ahead station.
    The lag state delta is the controller's own model: its commanded curvature through the
    first-order lag, minus the path's curvature at the foot point."""

    name = "lqr"
    table = "lqr"
    term_columns = ("lqr_integral_m_s", "lqr_kappa_act_1pm")

    def __init__(self, setup: LawSetup) -> None:
        super().__init__(setup)
        self.weights: LqrWeights = setup.params
        self.lag_s = lag_s = setup.lag_s
        self.period_s = period_s = setup.period_s
        K, self._P, self._A, self._B = lqr_gains(self.weights, setup.speed_mps,
                                                 setup.guided_offset_m, lag_s, period_s)
        self.K = [float(k) for k in K[0]]
        self._integral = 0.0
        self._kappa_act = 0.0  # the modelled actual curvature
        self._kappa_cmd = 0.0  # the last command (held until now)
        self._last_t: float | None = None
        self._dt = 0.0

    def gains(self) -> dict:
        w = self.weights
        return {"weights": {"q_integral": w.q_integral, "q_dev": w.q_dev,
                            "q_heading": w.q_heading, "q_lag": w.q_lag, "r_kappa": w.r_kappa},
                "K": self.K, "period_s": self.period_s, "lag_s": self.lag_s}

    def straight_ahead(self, speed_mps: float, kappa: float = 0.0) -> ControlOutput:
        out = super().straight_ahead(speed_mps, kappa)
        self._kappa_cmd = kappa if self.feedforward else 0.0
        return out

    def _advance(self, x: ControlInput) -> float:
        """Bring the integral and the modelled curvature to x.t_s; returns the elapsed time."""
        dt = 0.0 if self._last_t is None else max(0.0, x.t_s - self._last_t)
        self._last_t = x.t_s
        decay = math.exp(-dt / self.lag_s) if self.lag_s > 0 else 0.0
        self._kappa_act = self._kappa_cmd + (self._kappa_act - self._kappa_cmd) * decay
        lim = self.cfg.integral_limit_m_s
        self._integral = min(max(self._integral + x.lat_dev_m * dt, -lim), lim)
        self._dt = dt
        return dt

    def _feedback(self, x: ControlInput, kappa_ref: float) -> float:
        k = self.K
        delta = self._kappa_act - kappa_ref
        return -(k[0] * self._integral + k[1] * x.lat_dev_m + k[2] * heading_error(x)
                 + k[3] * delta)

    def _finish(self, x: ControlInput, kappa_cmd: float, kappa_ff: float, terms: dict) -> ControlOutput:
        out = self.output(kappa_cmd, kappa_ff, x.speed_mps, terms)
        if out.p in (self.cfg.p_min, self.cfg.p_max):
            self._integral -= x.lat_dev_m * self._dt  # frozen while saturated: no windup
        self._kappa_cmd = self.limit(kappa_cmd)
        return out

    def step(self, x: ControlInput) -> ControlOutput:
        self._advance(x)
        kappa_ref = x.kappa_1pm if self.feedforward else 0.0
        kappa_ff = x.kappa_ahead_1pm if self.feedforward else 0.0
        u = self._feedback(x, kappa_ref)
        return self._finish(x, kappa_ff + u, kappa_ff,
                            {"lqr_integral_m_s": self._integral, "lqr_kappa_act_1pm": self._kappa_act})
