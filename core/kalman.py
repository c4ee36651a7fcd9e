"""Extended Kalman filter on the tracked-vehicle model.

State: CG position and heading (x = E, y = N, theta CCW) at the filter epoch. Process input: the
commanded track speeds, passed through a first-order lag (the actuator, which the filter must
model or it does worse than no filter), turned into curvature through the steering calibration
(or the ideal eq. (9) with an effective gauge) and into speed with the mean slip. Measurement:
the prism, `prism_offset_m` ahead of the CG, at its measurement epoch.

Latency: each measurement is fused at its own epoch (predict there with the command history,
update), and the control law reads a copy predicted to "now". Gate: Mahalanobis distance
against chi-square; after `max_consecutive_rejects` rejections in a row the next measurement is
accepted with inflated covariance, so the filter cannot lock itself out.
"""

from __future__ import annotations

import bisect
import math
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from .config import FilterConfig
from .interfaces import Measurement
from .vehicle import KappaOfP, arc_increment, cg_from_prism, mean_speed, p_from_speeds, prism_position

MAX_SUBSTEP_S = 0.05


class _Ekf(ExtendedKalmanFilter):
    """filterpy's EKF with the motion done by DozerFilter (the model is not x' = F x + B u)."""

    def predict_x(self, u=0):
        pass


class DozerFilter:
    def __init__(self, cfg: FilterConfig, prism_offset_m: float, kappa_of_p: KappaOfP) -> None:
        self.cfg = cfg
        self.prism_offset_m = prism_offset_m
        self.kappa_of_p = kappa_of_p
        self.ekf = _Ekf(dim_x=3, dim_z=2)
        self.ekf.R = np.eye(2) * cfg.sigma_meas_m ** 2
        self.t_s: float | None = None  # filter epoch
        self._v_model = (0.0, 0.0)  # lagged track speeds at the filter epoch
        self._cmd_t: list[float] = []
        self._cmd_v: list[tuple[float, float]] = []
        self.rejects_in_row = 0
        self.rejected = 0
        self.accepted = 0
        self.forced = 0

    @property
    def initialised(self) -> bool:
        return self.t_s is not None

    def initialise(self, m: Measurement, heading_rad: float) -> None:
        """Start at the first measurement, with the heading taken from the path at the start."""
        c = self.cfg
        x, y = cg_from_prism(m.e_m, m.n_m, heading_rad, self.prism_offset_m)
        self.ekf.x = np.array([x, y, heading_rad])
        self.ekf.P = np.diag([c.init_sigma_pos_m ** 2, c.init_sigma_pos_m ** 2,
                              c.init_sigma_heading_rad ** 2])
        self.t_s = m.t_meas_s
        self._v_model = self._command_at(m.t_meas_s)

    def command(self, t_s: float, v_left_mps: float, v_right_mps: float) -> None:
        """Record a command sent to the tracks (the model's input from t_s on)."""
        self._cmd_t.append(t_s)
        self._cmd_v.append((v_left_mps, v_right_mps))
        if len(self._cmd_t) > 64 and self.t_s is not None:
            # keep the last command before the filter epoch and everything after it
            keep = max(0, bisect.bisect_right(self._cmd_t, self.t_s) - 1)
            del self._cmd_t[:keep]
            del self._cmd_v[:keep]

    def _command_at(self, t_s: float) -> tuple[float, float]:
        i = bisect.bisect_right(self._cmd_t, t_s + 1e-12) - 1
        return self._cmd_v[i] if i >= 0 else (0.0, 0.0)

    def _motion(self, x, v_model, t_a, t_b, with_cov: bool):
        """Propagate (state, lagged speeds) from t_a to t_b; the covariance too if with_cov.

        The mean goes through exact arc sub-steps (split at every command change); the
        covariance takes one step for the whole interval: the motion Jacobians of the
        sub-steps compose additively ([[1,0,-dy],[0,1,dx],[0,0,1]]), and the process noise of
        the interval is added at its mean heading. Intervals are one measurement period long.
        """
        c = self.cfg
        tau = c.model_lag_s
        i0 = bisect.bisect_right(self._cmd_t, t_a)
        i1 = bisect.bisect_left(self._cmd_t, t_b)
        edges = [t_a, *self._cmd_t[i0:i1], t_b]
        px, py, th = float(x[0]), float(x[1]), float(x[2])
        vml, vmr = v_model
        sum_dx = sum_dy = sum_qv = sum_qw = 0.0
        for t0, t1 in zip(edges[:-1], edges[1:]):
            if t1 <= t0:
                continue
            cl, cr = self._command_at(t0)
            n = max(1, math.ceil((t1 - t0) / MAX_SUBSTEP_S - 1e-9))
            dt = (t1 - t0) / n
            decay = math.exp(-dt / tau) if tau > 0 else 0.0
            for _ in range(n):
                nl = cl + (vml - cl) * decay
                nr = cr + (vmr - cr) * decay
                vl, vr = (vml + nl) / 2.0, (vmr + nr) / 2.0
                vml, vmr = nl, nr
                v_mean = mean_speed(vl, vr)
                kappa = self.kappa_of_p(p_from_speeds(vl, vr), v_mean) if vl > 1e-6 else 0.0
                v = v_mean * (1.0 - c.slip_mean)
                omega = kappa * v
                dx, dy, h = arc_increment(th, v, omega, dt)  # |h| < 0.05 rad per sub-step
                px, py, th = px + dx, py + dy, th + h
                if with_cov:
                    sum_dx += dx
                    sum_dy += dy
                    sum_qv += (c.sigma_speed_rel * abs(v) + 1e-4) ** 2 * dt
                    sum_qw += (c.sigma_omega_base_radps + c.sigma_omega_rel * abs(omega)) ** 2 * dt
        if with_cov:
            mid = (float(x[2]) + th) / 2
            cm, sm = math.cos(mid), math.sin(mid)
            F = np.array([[1.0, 0.0, -sum_dy], [0.0, 1.0, sum_dx], [0.0, 0.0, 1.0]])
            Q = np.array([[sum_qv * cm * cm, sum_qv * cm * sm, 0.0],
                          [sum_qv * cm * sm, sum_qv * sm * sm, 0.0],
                          [0.0, 0.0, sum_qw]])
            self.ekf.P = F @ self.ekf.P @ F.T + Q
        return np.array([px, py, th]), (vml, vmr)

    def _hx(self, x):
        return np.array(prism_position(x[0], x[1], float(x[2]), self.prism_offset_m))

    def _H(self, x):
        return np.array([[1.0, 0.0, -self.prism_offset_m * math.sin(x[2])],
                         [0.0, 1.0, self.prism_offset_m * math.cos(x[2])]])

    def update(self, m: Measurement) -> bool:
        """Fuse a measurement at its epoch. Returns False if the gate rejected it."""
        if self.t_s is None:
            raise RuntimeError("filter not initialised")
        if m.t_meas_s > self.t_s:
            x, self._v_model = self._motion(self.ekf.x.copy(), self._v_model, self.t_s, m.t_meas_s,
                                            with_cov=True)
            self.ekf.x = x
            self.t_s = m.t_meas_s
        z = np.array([m.e_m, m.n_m])
        H = self._H(self.ekf.x)
        S = H @ self.ekf.P @ H.T + self.ekf.R
        nu = z - self._hx(self.ekf.x)
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        d2 = float((S[1, 1] * nu[0] ** 2 - (S[0, 1] + S[1, 0]) * nu[0] * nu[1]
                    + S[0, 0] * nu[1] ** 2) / det)
        if d2 > self.cfg.gate_chi2:
            if self.rejects_in_row < self.cfg.max_consecutive_rejects:
                self.rejects_in_row += 1
                self.rejected += 1
                return False
            # lock-out guard: the model has drifted away from the data; trust the data again
            self.ekf.P = self.ekf.P * 10.0 + np.diag([d2 * self.cfg.sigma_meas_m ** 2] * 2 + [0.0])
            self.forced += 1
        self.rejects_in_row = 0
        self.ekf.update(z, self._H, self._hx)
        self.accepted += 1
        return True

    def predict_to(self, t_s: float) -> tuple[float, float, float]:
        """CG pose predicted to t_s from the filter epoch (a copy: the filter is not changed)."""
        if self.t_s is None:
            raise RuntimeError("filter not initialised")
        if t_s <= self.t_s:
            x = self.ekf.x
        else:
            x, _ = self._motion(self.ekf.x, self._v_model, self.t_s, t_s,
                                with_cov=False)
        return float(x[0]), float(x[1]), float(x[2])

    def prism_of(self, pose: tuple[float, float, float]) -> tuple[float, float]:
        x, y, th = pose
        return prism_position(x, y, th, self.prism_offset_m)
