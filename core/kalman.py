"""Extended Kalman filter on the tracked-vehicle model.

State: CG position and heading (x = E, y = N, theta CCW) at the filter epoch. Process input: the
commanded track speeds, passed through a first-order lag (the actuator, which the filter must
model or it does worse than no filter), turned into curvature through the steering calibration
(or the ideal eq. (9) with an effective gauge) and into speed with the mean slip. Measurement:
the prism, `prism_offset_m` ahead of the CG, at its measurement epoch.

Optional terms, each off by default (docs/estimation.md says what each buys): the skid
(`icr_shift_m`: the body slides sideways, v_y = -x_ICR omega, as the plant's does) and a coloured
turn-rate disturbance (`omega_bias_corr_s`, `sigma_omega_bias_radps`: a fourth state b, an
Ornstein-Uhlenbeck process added to the model's turn rate, for the tracks' correlated speed noise
and the map's error). Off, they leave every operation of the three-state filter as it was.

Latency: each measurement is fused at its own epoch (predict there with the command history,
update), and the control law reads a copy predicted to "now". Gate: Mahalanobis distance
against chi-square; after `max_consecutive_rejects` rejections in a row the next measurement is
accepted with inflated covariance, so the filter cannot lock itself out.

Speed: filterpy holds the state and does the update's algebra, specialised to this one
measurement model (`_Ekf.update_prism`). Every matrix product stays a numpy (BLAS) product in
filterpy's order, and the 2x2 inverse calls the LAPACK routines scipy.linalg.inv would, so the
numbers are the same to the last bit; the scalar work around them (motion sub-steps, Jacobian,
innovation, gate) is plain float arithmetic.
"""

from __future__ import annotations

import bisect
import math
from math import cos as _cos
from math import sin as _sin

import numpy as np
import scipy.linalg
from filterpy.kalman import ExtendedKalmanFilter
from numpy import dot
from scipy.linalg.lapack import dgetrf, dgetri, dpotrf, dpotri

from .config import FilterConfig
from .interfaces import Measurement
from .vehicle import KappaOfP, cg_from_prism, prism_position

MAX_SUBSTEP_S = 0.05


def inverse_2x2(s: np.ndarray) -> np.ndarray:
    """scipy.linalg.inv(s) for a 2x2 innovation covariance, bit for bit, without its generic
    checks: scipy inverts an exactly symmetric matrix by Cholesky (potrf, potri) and any other
    dense one by LU (getrf, getri); those LAPACK calls are made here directly. Anything else (a
    zero off-diagonal, a non-finite entry, a failed factorisation) goes to scipy.linalg.inv
    itself, with its errors and warnings. (scipy also estimates the condition number, for a
    warning only: an innovation covariance holds the measurement noise on its diagonal.)"""
    (a, b), (c, d) = s.tolist()
    if b != 0.0 and c != 0.0 and math.isfinite(a + b + c + d):
        if b == c:
            factor, info = dpotrf(s, lower=0, clean=1)
            if info == 0:
                inv, info = dpotri(factor, lower=0)
                if info == 0:
                    inv[1, 0] = inv[0, 1]
                    return inv
        else:
            lu, piv, info = dgetrf(s)
            if info == 0:
                inv, info = dgetri(lu, piv)
                if info == 0:
                    return inv
    return scipy.linalg.inv(s)


class _Ekf(ExtendedKalmanFilter):
    """filterpy's EKF with the motion done by DozerFilter (the model is not x' = F x + B u)."""

    def predict_x(self, u=0):
        pass

    def update_prism(self, z: np.ndarray, H: np.ndarray, y: np.ndarray) -> None:
        """filterpy's `update` for the given Jacobian H and innovation y = z - h(x), operation
        for operation (the same products in the same order: the same numbers), without what a
        fixed 2-D measurement does not need: argument handling, calling h and its Jacobian again
        (the gate computed both), scipy's generic inverse (`inverse_2x2`) and the copies (x and
        P are replaced by every step here, never changed in place)."""
        R = self.R
        PHT = dot(self.P, H.T)
        self.S = dot(H, PHT) + R
        self.SI = inverse_2x2(self.S)
        self.K = PHT.dot(self.SI)
        self.y = y
        self.x = self.x + dot(self.K, y)
        # filterpy's Joseph form: P = (I-KH)P(I-KH)' + KRK'
        I_KH = self._I - dot(self.K, H)
        self.P = dot(I_KH, self.P).dot(I_KH.T) + dot(self.K, R).dot(self.K.T)
        self._log_likelihood = self._likelihood = self._mahalanobis = None
        self.z = z
        self.x_post = self.x
        self.P_post = self.P


class DozerFilter:
    def __init__(self, cfg: FilterConfig, prism_offset_m: float, kappa_of_p: KappaOfP,
                 station_en_m: tuple[float, float] | None = None) -> None:
        """station_en_m: where the total station stands (E, N) in the filter's frame, for each
        measurement's line of sight. With it and a `sigma_cross_m`, the measurement noise is
        `sigma_meas_m` along the line of sight (the distance) and `sigma_cross_m` across it
        (the angles); without either, `sigma_meas_m` in every direction."""
        self.cfg = cfg
        self.prism_offset_m = prism_offset_m
        self.kappa_of_p = kappa_of_p
        # the coloured turn-rate disturbance: a fourth state (both its settings positive)
        self._bias = cfg.omega_bias_corr_s > 0 and cfg.sigma_omega_bias_radps > 0
        dim = 4 if self._bias else 3
        self.ekf = _Ekf(dim_x=dim, dim_z=2)
        self.ekf.R = np.eye(2) * cfg.sigma_meas_m ** 2
        self._station = station_en_m if cfg.sigma_cross_m > 0 else None
        # the motion Jacobian, process noise and measurement Jacobian are refilled in place
        # each step (cheaper than building them from nested lists); only their few varying
        # entries are written
        self._F = np.eye(dim)
        self._Q = np.zeros((dim, dim))
        self._H = np.eye(2, dim)
        self.t_s: float | None = None  # filter epoch
        self._v_model = (0.0, 0.0)  # lagged track speeds at the filter epoch
        self._cmd_t: list[float] = []
        self._cmd_v: list[tuple[float, float]] = []
        self.rejects_in_row = 0
        self.rejected = 0
        self.accepted = 0
        self.forced = 0
        # the last update's innovation (E, N) [m], its covariance S (ee, en, nn) [m^2] and its
        # normalised square d2 (NIS), before the gate: read by a replay (core.estimation)
        self.innovation: tuple[float, float, float, float, float, float] | None = None

    @property
    def initialised(self) -> bool:
        return self.t_s is not None

    def initialise(self, m: Measurement, heading_rad: float) -> None:
        """Start at the first measurement, with the heading taken from the path at the start."""
        c = self.cfg
        x, y = cg_from_prism(m.e_m, m.n_m, heading_rad, self.prism_offset_m)
        self.ekf.x = np.array([x, y, heading_rad, 0.0] if self._bias else [x, y, heading_rad])
        self.ekf.P = np.diag([c.init_sigma_pos_m ** 2, c.init_sigma_pos_m ** 2,
                              c.init_sigma_heading_rad ** 2]
                             + ([c.sigma_omega_bias_radps ** 2] if self._bias else []))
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

    def _motion(self, x: list[float], v_model, t_a, t_b, with_cov: bool):
        """Propagate (state, lagged speeds) from t_a to t_b; the covariance too if with_cov.

        The mean goes through exact arc sub-steps (split at every command change); the
        covariance takes one step for the whole interval: the motion Jacobians of the
        sub-steps compose additively ([[1,0,-dy],[0,1,dx],[0,0,1]]), and the process noise of
        the interval is added at its mean heading. Intervals are one measurement period long.

        x is (E, N, heading[, turn-rate disturbance]) as floats; returns the propagated state as
        a list of floats and the lagged speeds. The skid turns each step's displacement by the
        sideways speed v_y = -x_ICR omega; the disturbance b decays over each sub-step by
        exp(-dt / T) and adds its sub-step mean to omega (its Jacobian column follows it).
        """
        c = self.cfg
        tau = c.model_lag_s
        grip = 1.0 - c.slip_mean
        neg_icr = -c.icr_shift_m
        bias = self._bias
        b = x[3] if bias else 0.0
        # d(heading) / d(b at t_a), d(E, N) / d(b at t_a), b now over b at t_a
        g = sum_bx = sum_by = 0.0
        b_rel = 1.0
        kappa_of_p = self.kappa_of_p
        i0 = bisect.bisect_right(self._cmd_t, t_a)
        i1 = bisect.bisect_left(self._cmd_t, t_b)
        edges = [t_a, *self._cmd_t[i0:i1], t_b]
        px, py, th = x[0], x[1], x[2]
        vml, vmr = v_model
        sum_dx = sum_dy = sum_qv = sum_qw = 0.0
        for k in range(len(edges) - 1):
            t0, t1 = edges[k], edges[k + 1]
            if t1 <= t0:
                continue
            cl, cr = self._command_at(t0)
            n = max(1, math.ceil((t1 - t0) / MAX_SUBSTEP_S - 1e-9))
            dt = (t1 - t0) / n
            decay = math.exp(-dt / tau) if tau > 0 else 0.0
            if bias:
                decay_b = math.exp(-dt / c.omega_bias_corr_s)
                w_b = 0.5 * (1.0 + decay_b)  # the sub-step mean of b, in units of its start
            for _ in range(n):
                nl = cl + (vml - cl) * decay
                nr = cr + (vmr - cr) * decay
                vl, vr = (vml + nl) / 2.0, (vmr + nr) / 2.0
                vml, vmr = nl, nr
                # vehicle.mean_speed, p_from_speeds and arc_increment written out, operation for
                # operation (three calls were a third of the sub-step), so the numbers are the
                # same to the bit and a run stays byte-identical on one machine
                v_mean = (vl + vr) / 2.0
                kappa = kappa_of_p(100.0 * vr / vl, v_mean) if vl > 1e-6 else 0.0
                v = v_mean * grip
                omega = kappa * v
                if bias:
                    omega += b * w_b
                h = omega * dt  # |h| < 0.05 rad per sub-step
                mid = th + 0.5 * h
                cv = dt * (1.0 - h * h / 24.0) * v
                if neg_icr:  # the skid, as the plant's step: the chord of (v_x, v_y)
                    cy = dt * (1.0 - h * h / 24.0) * (neg_icr * omega)
                    cm, sm = _cos(mid), _sin(mid)
                    dx, dy = cv * cm - cy * sm, cv * sm + cy * cm
                else:
                    dx, dy = cv * _cos(mid), cv * _sin(mid)
                px, py, th = px + dx, py + dy, th + h
                if bias:
                    if with_cov:  # the sensitivities to b at t_a along the sub-steps
                        dh = dt * w_b * b_rel  # d(h) / d(b at t_a)
                        gm = g + 0.5 * dh  # d(mid) / d(b at t_a)
                        sum_bx -= dy * gm
                        sum_by += dx * gm
                        if neg_icr:  # the skid's sideways speed grows with omega
                            sum_bx -= neg_icr * dh * sm
                            sum_by += neg_icr * dh * cm
                        g += dh
                        b_rel *= decay_b
                    b *= decay_b
                if with_cov:
                    sum_dx += dx
                    sum_dy += dy
                    sum_qv += (c.sigma_speed_rel * abs(v) + 1e-4) ** 2 * dt
                    sum_qw += (c.sigma_omega_base_radps + c.sigma_omega_rel * abs(omega)) ** 2 * dt
        if with_cov:
            mid = (x[2] + th) / 2
            cm, sm = math.cos(mid), math.sin(mid)
            F, Q = self._F, self._Q
            F[0, 2], F[1, 2] = -sum_dy, sum_dx
            Q[0, 0], Q[1, 1], Q[2, 2] = sum_qv * cm * cm, sum_qv * sm * sm, sum_qw
            Q[0, 1] = Q[1, 0] = sum_qv * cm * sm
            if bias:
                F[0, 3], F[1, 3], F[2, 3], F[3, 3] = sum_bx, sum_by, g, b_rel
                Q[3, 3] = c.sigma_omega_bias_radps ** 2 * (1.0 - b_rel * b_rel)
            self.ekf.P = F @ self.ekf.P @ F.T + Q
        if bias:
            return [px, py, th, b], (vml, vmr)
        return [px, py, th], (vml, vmr)

    def update(self, m: Measurement) -> bool:
        """Fuse a measurement at its epoch. Returns False if the gate rejected it."""
        if self.t_s is None:
            raise RuntimeError("filter not initialised")
        ekf = self.ekf
        x = ekf.x.tolist()
        if m.t_meas_s > self.t_s:
            x, self._v_model = self._motion(x, self._v_model, self.t_s, m.t_meas_s, with_cov=True)
            ekf.x = np.array(x)
            self.t_s = m.t_meas_s
        if self._station is not None:
            ekf.R = self._measurement_noise(m)
        d = self.prism_offset_m
        s, c = _sin(x[2]), _cos(x[2])
        H = self._H
        H[0, 2], H[1, 2] = -d * s, d * c
        he, hn = prism_position(x[0], x[1], x[2], d)
        nu_e, nu_n = m.e_m - he, m.n_m - hn
        (s00, s01), (s10, s11) = (H @ ekf.P @ H.T + ekf.R).tolist()
        det = s00 * s11 - s01 * s10
        d2 = (s11 * nu_e ** 2 - (s01 + s10) * nu_e * nu_n + s00 * nu_n ** 2) / det
        self.innovation = (nu_e, nu_n, s00, s01, s11, d2)
        if d2 > self.cfg.gate_chi2:
            if self.rejects_in_row < self.cfg.max_consecutive_rejects:
                self.rejects_in_row += 1
                self.rejected += 1
                return False
            # lock-out guard: the model has drifted away from the data; trust the data again
            ekf.P = ekf.P * 10.0 + np.diag([d2 * self.cfg.sigma_meas_m ** 2] * 2
                                           + [0.0] * (len(x) - 2))
            self.forced += 1
        self.rejects_in_row = 0
        ekf.update_prism(np.array([m.e_m, m.n_m]), H, np.array([nu_e, nu_n]))
        self.accepted += 1
        return True

    def _measurement_noise(self, m: Measurement) -> np.ndarray:
        """R of one measurement: the variance sigma_meas_m^2 along the line of sight from the
        station, sigma_cross_m^2 across it (a total station's distance and angle noise)."""
        de, dn = m.e_m - self._station[0], m.n_m - self._station[1]
        dist = math.hypot(de, dn)
        var_r, var_t = self.cfg.sigma_meas_m ** 2, self.cfg.sigma_cross_m ** 2
        if dist < 1e-6:  # on the station itself: no direction, the larger noise everywhere
            return np.eye(2) * max(var_r, var_t)
        ue, un = de / dist, dn / dist
        cross = (var_r - var_t) * ue * un
        return np.array([[var_r * ue * ue + var_t * un * un, cross],
                         [cross, var_r * un * un + var_t * ue * ue]])

    def predict_to(self, t_s: float) -> tuple[float, float, float]:
        """CG pose predicted to t_s from the filter epoch (a copy: the filter is not changed)."""
        if self.t_s is None:
            raise RuntimeError("filter not initialised")
        x = self.ekf.x.tolist()
        if t_s > self.t_s:
            x, _ = self._motion(x, self._v_model, self.t_s, t_s, with_cov=False)
        return x[0], x[1], x[2]

    def prism_of(self, pose: tuple[float, float, float]) -> tuple[float, float]:
        x, y, th = pose
        return prism_position(x, y, th, self.prism_offset_m)
