"""The simulator's true dozer: what the tracks really do with a command (reference/control.md 2.4-2.5).

Per track: dead band and quantisation of the command, first-order actuator lag, multiplicative
Ornstein-Uhlenbeck speed noise, longitudinal slip that grows with the turning rate (outer track
slips more), saturation at the maximum track speed. Body: yaw rate from the speed difference over
an expanded effective gauge (chi * B), lateral skid from the ICR shift, exact arc integration on a
fixed step grid. The software side never reads this module's parameters; it only sees the
simulated instruments built on top of it.

The plant advances lazily: whoever needs its state at time t (the simulated total station, the
simulated interface box, the truth recorder) calls `advance_to(t)`. Steps between command changes
are integrated in one vectorised chunk. A short history of poses answers `pose_at(t)` for past
epochs, which is what a total station with latency needs.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from .config import PlantConfig
from .interfaces import TruthSample
from .vehicle import prism_position


class Plant:
    """True dozer motion. Thread-safe: emulators on real clocks may call it from several threads."""

    HISTORY_S = 10.0
    MAX_CHUNK = 2000  # steps integrated in one vectorised piece

    def __init__(self, cfg: PlantConfig, start_pose: tuple[float, float, float], seed: int = 0,
                 t0_s: float = 0.0) -> None:
        self.cfg = cfg
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, 101]))
        self._lock = threading.RLock()
        self.t_s = t0_s
        self._x, self._y, self._theta = (float(v) for v in start_pose)
        self._v_act = np.zeros(2)  # left, right, after the actuator lag
        self._v_cmd = np.zeros(2)  # after dead band and quantisation
        self._noise = np.zeros(2)
        self._steps = np.arange(1, self.MAX_CHUNK + 1, dtype=float)[:, None]
        self._lag_decay = math.exp(-cfg.step_s / cfg.actuator_lag_s) if cfg.actuator_lag_s > 0 else 0.0
        self._ou_a = math.exp(-cfg.step_s / cfg.speed_noise_corr_s)
        self._ou_b = math.sqrt(1 - self._ou_a ** 2) * cfg.speed_noise_rel
        self._inv_gauge = 1.0 / (cfg.gauge_expansion * cfg.track_gauge_m)
        self._w_block = np.empty((0, 2))
        self._w_pos = 0
        self._hist_t = np.empty(4096)
        self._hist_pose = np.empty((4096, 3))
        self._hist_n = 0
        self._append_history(np.array([t0_s]), np.array([[self._x, self._y, self._theta]]))

    @staticmethod
    def start_pose_for_prism(prism_e_m: float, prism_n_m: float, heading_rad: float,
                             prism_offset_m: float) -> tuple[float, float, float]:
        """CG pose that puts the prism on (prism_e_m, prism_n_m) facing heading_rad."""
        return (prism_e_m - prism_offset_m * math.cos(heading_rad),
                prism_n_m - prism_offset_m * math.sin(heading_rad), heading_rad)

    def command(self, t_s: float, v_left_mps: float, v_right_mps: float) -> None:
        """Apply a new track-speed command from time t_s on (at the next step boundary)."""
        with self._lock:
            self.advance_to(t_s)
            cmd = np.array([v_left_mps, v_right_mps], dtype=float)
            cmd = np.where(np.abs(cmd) < self.cfg.dead_band_mps, 0.0, cmd)
            q = self.cfg.quantisation_mps
            if q > 0:
                cmd = np.round(cmd / q) * q
            vmax = self.cfg.max_track_speed_mps
            self._v_cmd = np.clip(cmd, -vmax, vmax)

    def advance_to(self, t_s: float) -> None:
        with self._lock:
            dt = self.cfg.step_s
            n = math.ceil((t_s - self.t_s) / dt - 1e-9)
            while n > 0:
                chunk = min(n, self.MAX_CHUNK)
                self._integrate(chunk)
                n -= chunk

    def _integrate(self, n: int) -> None:
        cfg = self.cfg
        dt = cfg.step_s
        k = self._steps[:n]  # 1..n as a column
        # first-order lag, exact for a constant command over the chunk
        decay = self._lag_decay ** k
        v_act = self._v_cmd + (self._v_act - self._v_cmd) * decay  # (n, 2)
        if cfg.speed_noise_rel > 0:
            # OU noise n[j] = a n[j-1] + b w_j in closed form: a^j (n0 + sum_{i<=j} a^-i b w_i)
            powers = self._ou_a ** k
            noise = powers * (self._noise + np.cumsum(self._draw_noise(n) / powers, axis=0))
            v = v_act * (1.0 + noise)
        else:
            noise = None
            v = v_act
        v0, v1 = v[:, 0], v[:, 1]
        v_sum = v0 + v1
        sigma = np.clip((v1 - v0) / np.where(np.abs(v_sum) > 1e-9, v_sum, np.inf), -1.0, 1.0)
        # the outer track (right in a left turn) slips more, the inner less: it turns less
        turn = cfg.slip_turning_gain * sigma
        v_l = v0 * (1.0 - cfg.slip_mean + turn)
        v_r = v1 * (1.0 - cfg.slip_mean - turn)
        omega = (v_r - v_l) * self._inv_gauge
        v_x = (v_l + v_r) * 0.5
        h = omega * dt
        cum = np.cumsum(h)
        mid = self._theta + cum - 0.5 * h
        h2 = h * h
        c = dt * (1.0 - h2 / 24.0 + h2 * h2 / 1920.0)  # dt * sin(h/2)/(h/2), |h| << 1 here
        cm, sm = np.cos(mid), np.sin(mid)
        v_y = -cfg.icr_shift_m * omega
        xs = self._x + np.cumsum(c * (v_x * cm - v_y * sm))
        ys = self._y + np.cumsum(c * (v_x * sm + v_y * cm))
        thetas = self._theta + cum
        times = self.t_s + dt * k[:, 0]
        self._x, self._y, self._theta = float(xs[-1]), float(ys[-1]), float(thetas[-1])
        self._v_act = v_act[-1].copy()
        if noise is not None:
            self._noise = noise[-1].copy()
        self.t_s = float(times[-1])
        self._append_history(times, np.column_stack((xs, ys, thetas)))

    def _draw_noise(self, n: int) -> np.ndarray:
        """Scaled white noise for n steps, drawn in blocks (same stream whatever the chunking)."""
        if self._w_pos + n > len(self._w_block):
            rest = self._w_block[self._w_pos:]
            fresh = self._rng.standard_normal((max(4096, n), 2)) * self._ou_b
            self._w_block = np.concatenate((rest, fresh))
            self._w_pos = 0
        w = self._w_block[self._w_pos:self._w_pos + n]
        self._w_pos += n
        return w

    def _append_history(self, times: np.ndarray, poses: np.ndarray) -> None:
        """Append to a flat buffer; when it is full, keep the last HISTORY_S only."""
        m = len(times)
        if self._hist_n + m > len(self._hist_t):
            keep_from = int(np.searchsorted(self._hist_t[:self._hist_n], self.t_s - self.HISTORY_S))
            keep_from = min(keep_from, self._hist_n - 1) if self._hist_n else 0
            kept = self._hist_n - keep_from
            size = max(len(self._hist_t), 2 * (kept + m))
            t_new, p_new = np.empty(size), np.empty((size, 3))
            t_new[:kept] = self._hist_t[keep_from:self._hist_n]
            p_new[:kept] = self._hist_pose[keep_from:self._hist_n]
            self._hist_t, self._hist_pose, self._hist_n = t_new, p_new, kept
        self._hist_t[self._hist_n:self._hist_n + m] = times
        self._hist_pose[self._hist_n:self._hist_n + m] = poses
        self._hist_n += m

    def pose_at(self, t_s: float) -> tuple[float, float, float]:
        """CG pose (e, n, heading) at time t_s, interpolated between steps; advances if needed."""
        with self._lock:
            if t_s > self.t_s:
                self.advance_to(t_s)
            times = self._hist_t[:self._hist_n]
            poses = self._hist_pose
            idx = int(np.searchsorted(times, t_s))
            if idx <= 0:
                pose = poses[0]
            elif idx >= len(times):
                pose = poses[self._hist_n - 1]
            else:
                t_a, t_b = times[idx - 1], times[idx]
                f = (t_s - t_a) / (t_b - t_a)
                pose = poses[idx - 1] + f * (poses[idx] - poses[idx - 1])
            return float(pose[0]), float(pose[1]), float(pose[2])

    def prism_at(self, t_s: float) -> tuple[float, float]:
        x, y, th = self.pose_at(t_s)
        return prism_position(x, y, th, self.cfg.prism_offset_m)

    def truth(self, t_s: float) -> TruthSample:
        x, y, th = self.pose_at(t_s)
        pe, pn = prism_position(x, y, th, self.cfg.prism_offset_m)
        return TruthSample(t_s, x, y, th, float(pe), float(pn))

    def track_speeds(self) -> tuple[float, float]:
        """Current actual track speeds after the lag (before noise and slip)."""
        with self._lock:
            return float(self._v_act[0]), float(self._v_act[1])

    def reposition(self, pose: tuple[float, float, float]) -> None:
        """Put the (stopped) dozer somewhere else: the operator carrying it during calibration."""
        with self._lock:
            self._x, self._y, self._theta = (float(v) for v in pose)
            self._v_act[:] = 0.0
            self._v_cmd[:] = 0.0
            self._hist_n = 0
            self._append_history(np.array([self.t_s]), np.array([[self._x, self._y, self._theta]]))


def steady_state_curvature(cfg: PlantConfig, v_left_mps: float, v_right_mps: float) -> float:
    """Noise-free steady-state curvature [1/m] of the CG path for constant track commands.

    The same physics as `Plant._integrate` without noise and lag: what a perfect calibration
    would measure (used to check the calibration against the simulator's truth).
    """
    cmd = np.array([v_left_mps, v_right_mps], dtype=float)
    cmd = np.where(np.abs(cmd) < cfg.dead_band_mps, 0.0, cmd)
    if cfg.quantisation_mps > 0:
        cmd = np.round(cmd / cfg.quantisation_mps) * cfg.quantisation_mps
    vl, vr = np.clip(cmd, -cfg.max_track_speed_mps, cfg.max_track_speed_mps)
    if vl + vr == 0:
        return 0.0
    sigma = max(-1.0, min(1.0, (vr - vl) / (vl + vr)))
    vl_eff = vl * (1.0 - (cfg.slip_mean - cfg.slip_turning_gain * sigma))
    vr_eff = vr * (1.0 - (cfg.slip_mean + cfg.slip_turning_gain * sigma))
    omega = (vr_eff - vl_eff) / (cfg.gauge_expansion * cfg.track_gauge_m)
    v_x = (vl_eff + vr_eff) / 2.0
    v_y = -cfg.icr_shift_m * omega
    return float(omega / math.hypot(v_x, v_y))
