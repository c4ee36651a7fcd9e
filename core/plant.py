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
from collections import deque

import numpy as np
from scipy.signal import lfilter

from .config import PlantConfig
from .interfaces import TruthSample
from .vehicle import prism_position


class Plant:
    """True dozer motion. Thread-safe: emulators on real clocks may call it from several threads."""

    HISTORY_S = 10.0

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
        self._hist_t: deque[np.ndarray] = deque()
        self._hist_pose: deque[np.ndarray] = deque()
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
            if n > 0:
                self._integrate(n)

    def _integrate(self, n: int) -> None:
        cfg = self.cfg
        dt = cfg.step_s
        k = np.arange(1, n + 1)[:, None]
        # first-order lag, exact for a constant command over the chunk
        decay = math.exp(-dt / cfg.actuator_lag_s) if cfg.actuator_lag_s > 0 else 0.0
        v_act = self._v_cmd + (self._v_act - self._v_cmd) * decay ** k  # (n, 2)
        # OU speed noise per track: n[j+1] = a n[j] + sqrt(1-a^2) sigma w
        a = math.exp(-dt / cfg.speed_noise_corr_s)
        if cfg.speed_noise_rel > 0:
            w = self._rng.standard_normal((n, 2)) * (math.sqrt(1 - a * a) * cfg.speed_noise_rel)
            noise, _ = lfilter([1.0], [1.0, -a], w, axis=0, zi=(a * self._noise)[None, :])
        else:
            noise = np.zeros((n, 2))
        v = v_act * (1.0 + noise)
        v_sum = v[:, 0] + v[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            sigma = np.where(np.abs(v_sum) > 1e-9, (v[:, 1] - v[:, 0]) / v_sum, 0.0)
        sigma = np.clip(sigma, -1.0, 1.0)
        # the outer track (right in a left turn) slips more, the inner less: it turns less
        slip_r = cfg.slip_mean + cfg.slip_turning_gain * sigma
        slip_l = cfg.slip_mean - cfg.slip_turning_gain * sigma
        v_l = v[:, 0] * (1.0 - slip_l)
        v_r = v[:, 1] * (1.0 - slip_r)
        omega = (v_r - v_l) / (cfg.gauge_expansion * cfg.track_gauge_m)
        v_x = (v_l + v_r) / 2.0
        v_y = -cfg.icr_shift_m * omega
        h = omega * dt
        theta_start = self._theta + np.concatenate(([0.0], np.cumsum(h)[:-1]))
        mid = theta_start + h / 2.0
        c = np.sinc(h / (2.0 * np.pi))
        cm, sm = np.cos(mid), np.sin(mid)
        dx = dt * c * (v_x * cm - v_y * sm)
        dy = dt * c * (v_x * sm + v_y * cm)
        xs = self._x + np.cumsum(dx)
        ys = self._y + np.cumsum(dy)
        thetas = theta_start + h
        times = self.t_s + dt * k[:, 0]
        self._x, self._y, self._theta = float(xs[-1]), float(ys[-1]), float(thetas[-1])
        self._v_act = v_act[-1].copy()
        self._noise = noise[-1].copy()
        self.t_s = float(times[-1])
        self._append_history(times, np.column_stack((xs, ys, thetas)))

    def _append_history(self, times: np.ndarray, poses: np.ndarray) -> None:
        self._hist_t.append(times)
        self._hist_pose.append(poses)

    def _history(self) -> tuple[np.ndarray, np.ndarray]:
        """The recorded (times, poses), joined into one array and trimmed to HISTORY_S."""
        if len(self._hist_t) > 1:
            times = np.concatenate(self._hist_t)
            poses = np.concatenate(self._hist_pose)
            keep = times >= self.t_s - self.HISTORY_S
            keep[-1] = True
            times, poses = times[keep], poses[keep]
            self._hist_t = deque([times])
            self._hist_pose = deque([poses])
        return self._hist_t[0], self._hist_pose[0]

    def pose_at(self, t_s: float) -> tuple[float, float, float]:
        """CG pose (e, n, heading) at time t_s, interpolated between steps; advances if needed."""
        with self._lock:
            if t_s > self.t_s:
                self.advance_to(t_s)
            times, poses = self._history()
            idx = int(np.searchsorted(times, t_s))
            if idx <= 0:
                pose = poses[0]
            elif idx >= len(times):
                pose = poses[-1]
            else:
                f = (t_s - times[idx - 1]) / (times[idx] - times[idx - 1])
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
            self._hist_t.clear()
            self._hist_pose.clear()
            self._append_history(np.array([self.t_s]), np.array([[self._x, self._y, self._theta]]))
