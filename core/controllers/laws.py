"""Curvature laws: `pure-pursuit`, `stanley`, `lqr` and `preview` (the LQR with preview over the
curvature ahead). Each commands a curvature; the steering map turns it into p.

Path-relative model shared by the LQR forms (linearised, CG at speed v, guided point d ahead):
  d/dt int(e) = e,  de/dt = v psi + d v delta,  dpsi/dt = v delta,  ddelta/dt = (u - delta) / tau
with e the guided point's lateral deviation, psi the heading error, delta the actual curvature
(after the first-order actuator lag tau) minus the path's, u the commanded curvature minus the
path's. The gains are computed once, at construction, for the run's speed and control period.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from ..config import ControllerConfig, LqrWeights
from ..vehicle import KappaOfP, POfKappa
from .base import ControlInput, ControlOutput, output_for_kappa


def heading_error(x: ControlInput) -> float:
    """The heading error against the one the guided point has on the path in steady turning:
    a point d ahead of the CG on a circle of curvature kappa moves at atan(kappa d) to the body
    axis, so the body heads that much inside the tangent at the guided point's foot (0.09 rad
    on the oval's 0.75 m arcs with the prism guided)."""
    return x.heading_err_rad + math.atan(x.kappa_1pm * x.guided_offset_m)


class CurvatureLaw:
    """What the curvature laws share: the feed-forward switch, the curvature limits of
    [p_min, p_max] at the run's speed, the map to p."""

    name = ""
    term_columns: tuple[str, ...] = ()

    def __init__(self, cfg: ControllerConfig, speed_mps: float, p_of_kappa: POfKappa,
                 kappa_of_p: KappaOfP, max_track_speed_mps: float) -> None:
        self.cfg = cfg
        self.p_of_kappa = p_of_kappa
        self.vmax = max_track_speed_mps
        self.feedforward = cfg.precontrol and cfg.feedforward
        self.kappa_min = float(kappa_of_p(cfg.p_min, speed_mps))
        self.kappa_max = float(kappa_of_p(cfg.p_max, speed_mps))

    def limit(self, kappa_1pm: float) -> float:
        return min(max(kappa_1pm, self.kappa_min), self.kappa_max)

    def output(self, kappa_cmd: float, kappa_ff: float, speed_mps: float, terms: dict) -> ControlOutput:
        c = self.cfg
        return output_for_kappa(self.limit(kappa_cmd), kappa_ff, speed_mps, self.p_of_kappa,
                                c.p_min, c.p_max, self.vmax, terms)

    def straight_ahead(self, speed_mps: float, kappa: float = 0.0) -> ControlOutput:
        k = kappa if self.feedforward else 0.0
        return self.output(k, k, speed_mps, {})


class PurePursuit(CurvatureLaw):
    """The arc from the guided point through the path point `lookahead_m` ahead of its foot
    point: kappa = 2 sin(alpha) / L, alpha the bearing of that point from the heading, L its
    distance. (Pursued from the CG instead, with the look-ahead counted from the prism's foot
    point, it tracked 30 % worse on the training seeds: the CG's arc is not the prism's.)"""

    name = "pure-pursuit"
    term_columns = ("pp_alpha_rad",)

    def __init__(self, cfg: ControllerConfig, speed_mps: float, p_of_kappa: POfKappa,
                 kappa_of_p: KappaOfP, max_track_speed_mps: float) -> None:
        super().__init__(cfg, speed_mps, p_of_kappa, kappa_of_p, max_track_speed_mps)
        self.lookahead_m = cfg.pure_pursuit.lookahead_m

    def gains(self) -> dict:
        return {"lookahead_m": self.lookahead_m}

    def step(self, x: ControlInput) -> ControlOutput:
        te, tn, _ = x.path_pose_at(x.station_m + self.lookahead_m)
        de, dn = te - x.guided_e_m, tn - x.guided_n_m
        dist = math.hypot(de, dn)
        alpha = math.atan2(dn, de) - x.cg_pose[2]
        kappa = 2.0 * math.sin(alpha) / dist if dist > 1e-6 else 0.0
        return self.output(kappa, 0.0, x.speed_mps, {"pp_alpha_rad": alpha})


class Stanley(CurvatureLaw):
    """kappa = kappa_ff - k_heading (psi + atan(k_dev e / v)): the front-axle law of Stanley
    (Thrun et al. 2006) with the guided point as the front axle and a curvature gain in place of
    the steering angle."""

    name = "stanley"
    term_columns = ("stanley_steer_rad",)

    def gains(self) -> dict:
        g = self.cfg.stanley
        return {"k_heading_1pm": g.k_heading_1pm, "k_dev_1ps": g.k_dev_1ps}

    def step(self, x: ControlInput) -> ControlOutput:
        g = self.cfg.stanley
        steer = heading_error(x) + math.atan(g.k_dev_1ps * x.lat_dev_m / max(x.speed_mps, 1e-3))
        kappa_ff = x.kappa_ahead_1pm if self.feedforward else 0.0
        return self.output(kappa_ff - g.k_heading_1pm * steer, kappa_ff, x.speed_mps,
                           {"stanley_steer_rad": steer})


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
    term_columns = ("lqr_integral_m_s", "lqr_kappa_act_1pm")

    def __init__(self, cfg: ControllerConfig, speed_mps: float, p_of_kappa: POfKappa,
                 kappa_of_p: KappaOfP, max_track_speed_mps: float, *, period_s: float,
                 lag_s: float, offset_m: float, weights: LqrWeights | None = None) -> None:
        super().__init__(cfg, speed_mps, p_of_kappa, kappa_of_p, max_track_speed_mps)
        self.weights = weights or cfg.lqr
        self.lag_s = lag_s
        self.period_s = period_s
        K, self._P, self._A, self._B = lqr_gains(self.weights, speed_mps, offset_m, lag_s, period_s)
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


class PreviewLqr(Lqr):
    """`preview`: the LQR with the path's curvature changes over `horizon_s` ahead as a known
    disturbance (optimal preview control): u = -K x - sum_j Kw_j w_{k+j}, with w_k the change of
    the path curvature over period k, Kw_j = (R + B'PB)^-1 B' (A - BK)'^j P E. The preview sum
    is the feed-forward: it starts turning early by as much as the lag and the offset need."""

    name = "preview"

    def __init__(self, cfg: ControllerConfig, speed_mps: float, p_of_kappa: POfKappa,
                 kappa_of_p: KappaOfP, max_track_speed_mps: float, *, period_s: float,
                 lag_s: float, offset_m: float) -> None:
        super().__init__(cfg, speed_mps, p_of_kappa, kappa_of_p, max_track_speed_mps,
                         period_s=period_s, lag_s=lag_s, offset_m=offset_m, weights=cfg.preview)
        A, B, P = self._A, self._B, self._P
        K = np.array([self.K])
        S = float(self.weights.r_kappa + (B.T @ P @ B)[0, 0])
        E = np.array([[0.0], [0.0], [0.0], [-1.0]])  # a step of the path curvature lowers delta
        ac_t = (A - B @ K).T
        n = max(1, int(round(self.weights.horizon_s / period_s)))
        kw, m = [], P @ E
        for _ in range(n):
            kw.append(float((B.T @ m)[0, 0]) / S)
            m = ac_t @ m
        self.Kw = kw
        self.step_m = speed_mps * period_s

    def gains(self) -> dict:
        g = super().gains()
        g["weights"]["horizon_s"] = self.weights.horizon_s
        g["Kw"] = self.Kw
        return g

    def step(self, x: ControlInput) -> ControlOutput:
        self._advance(x)
        if not self.feedforward:
            u = self._feedback(x, 0.0)
            return self._finish(x, u, 0.0, {"lqr_integral_m_s": self._integral,
                                            "lqr_kappa_act_1pm": self._kappa_act})
        kappa_now = x.kappa_1pm
        preview = 0.0
        k_prev = kappa_now
        s, h = x.station_m, self.step_m
        curv = x.curvature_at
        for j, kw in enumerate(self.Kw, start=1):
            k_next = curv(s + h * j)
            preview -= kw * (k_next - k_prev)
            k_prev = k_next
        u = self._feedback(x, kappa_now)
        kappa_ff = kappa_now + preview
        return self._finish(x, kappa_ff + u, kappa_ff,
                            {"lqr_integral_m_s": self._integral, "lqr_kappa_act_1pm": self._kappa_act})
