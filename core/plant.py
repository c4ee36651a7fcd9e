"""The simulator's true dozer: what the tracks really do with a command.

Per track: dead band and quantisation of the command, first-order actuator lag, multiplicative
Ornstein-Uhlenbeck speed noise, longitudinal slip that grows with the turning rate (outer track
slips more), saturation at the maximum track speed. Body: yaw rate from the speed difference over an
expanded effective gauge (chi * B), lateral skid from the ICR shift, exact arc integration on a
fixed step grid (the vehicle model's `track_arc_increment`, written out in the step loop). Fault
injection, to rehearse the runner's safety stops: from `track_fault_at_s` on, a stuck track stands
still and ignores every command (a stalled drive: the other track alone cannot hold the path), a
runaway sends both tracks to the maximum speed whatever they are told (stop included). The software
side never reads this module's parameters; it only sees the simulated instruments built on top of
it.

The plant advances lazily: whoever needs its state at time t (the simulated total station, the
simulated interface box, the truth recorder) calls `advance_to(t)`. Steps between command changes
are integrated in one loop over the chunk. A short history of poses answers `pose_at(t)` for past
epochs, which is what a total station with latency needs.
"""

from __future__ import annotations

import bisect
import itertools
import math
import threading

import numpy as np

from .config import PlantConfig
from .interfaces import ConfigError, TruthSample
from .vehicle import body_velocities, cg_from_prism, prism_position


class Plant:
    """True dozer motion. Thread-safe: emulators on real clocks may call it from several threads.

    Steps are integrated in plain Python: the chunks between two commands are ~20 steps long,
    where numpy's per-call overhead costs more than the arithmetic.
    """

    HISTORY_S = 10.0
    TRACK_FAULTS = ("none", "left-stuck", "right-stuck", "runaway")

    def __init__(self, cfg: PlantConfig, start_pose: tuple[float, float, float], seed: int = 0,
                 t0_s: float = 0.0) -> None:
        if cfg.track_fault not in self.TRACK_FAULTS:
            raise ConfigError(f"plant.track_fault: unknown fault {cfg.track_fault!r} "
                              f"(known: {', '.join(self.TRACK_FAULTS)})")
        self.cfg = cfg
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, 101]))
        self._lock = threading.RLock()
        self.t_s = float(t0_s)
        self._x, self._y, self._theta = (float(v) for v in start_pose)
        self._act_l = self._act_r = 0.0  # track speeds after the actuator lag
        self._cmd_l = self._cmd_r = 0.0  # after dead band, quantisation and saturation
        self._noise_l = self._noise_r = 0.0
        self._lag_decay = math.exp(-cfg.step_s / cfg.actuator_lag_s) if cfg.actuator_lag_s > 0 else 0.0
        self._ou_a = math.exp(-cfg.step_s / cfg.speed_noise_corr_s)
        self._ou_b = math.sqrt(1 - self._ou_a ** 2) * cfg.speed_noise_rel
        self._inv_gauge = 1.0 / (cfg.gauge_expansion * cfg.track_gauge_m)
        self._w: list[float] = []  # noise draws, left and right in turn
        self._w_pos = 0
        self._hist_keep = int(self.HISTORY_S / cfg.step_s) + 2
        self._ht: list[float] = [self.t_s]
        self._hp: list[tuple[float, float, float]] = [(self._x, self._y, self._theta)]

    @staticmethod
    def start_pose_for_prism(prism_e_m: float, prism_n_m: float, heading_rad: float,
                             prism_offset_m: float) -> tuple[float, float, float]:
        """CG pose that puts the prism on (prism_e_m, prism_n_m) facing heading_rad."""
        return (*cg_from_prism(prism_e_m, prism_n_m, heading_rad, prism_offset_m), heading_rad)

    def command(self, t_s: float, v_left_mps: float, v_right_mps: float) -> None:
        """Apply a new track-speed command from time t_s on (at the next step boundary)."""
        with self._lock:
            self.advance_to(t_s)
            fault = self.cfg.track_fault if t_s >= self.cfg.track_fault_at_s else "none"
            if fault == "runaway":
                self._cmd_l = self._cmd_r = self.cfg.max_track_speed_mps
                return
            self._cmd_l = 0.0 if fault == "left-stuck" else _actuator_command(self.cfg, v_left_mps)
            self._cmd_r = 0.0 if fault == "right-stuck" else _actuator_command(self.cfg, v_right_mps)

    def advance_to(self, t_s: float) -> None:
        with self._lock:
            n = math.ceil((t_s - self.t_s) / self.cfg.step_s - 1e-9)
            if n > 0:
                self._integrate(n)

    def _integrate(self, n: int) -> None:
        cfg = self.cfg
        dt = cfg.step_s
        decay, a = self._lag_decay, self._ou_a
        noisy = cfg.speed_noise_rel > 0
        grip, gain = 1.0 - cfg.slip_mean, cfg.slip_turning_gain  # 1 - i0: the mean slip's share kept
        inv_gauge, neg_icr = self._inv_gauge, -cfg.icr_shift_m
        cos, sin = math.cos, math.sin
        cl, cr = self._cmd_l, self._cmd_r
        al, ar = self._act_l, self._act_r
        nl, nr = self._noise_l, self._noise_r
        x, y, th, t = self._x, self._y, self._theta, self.t_s
        ht, hp = self._ht, self._hp
        ht_append, hp_append = ht.append, hp.append
        if noisy:  # this chunk's noise draws, a (left, right) pair per step
            if self._w_pos + 2 * n > len(self._w):
                fresh = (self._rng.standard_normal(max(8192, 2 * n)) * self._ou_b).tolist()
                self._w = self._w[self._w_pos:] + fresh
                self._w_pos = 0
            it = iter(self._w[self._w_pos:self._w_pos + 2 * n])
            draws = zip(it, it)  # zip reuses its pair tuple: no allocation per step
            self._w_pos += 2 * n
        else:  # zero draws leave the noise at exactly 0.0, and a speed times 1.0 is itself
            draws = itertools.repeat((0.0, 0.0), n)
        for wl, wr in draws:
            al = cl + (al - cl) * decay  # first-order lag, exact per step
            ar = cr + (ar - cr) * decay
            nl = a * nl + wl  # multiplicative Ornstein-Uhlenbeck speed noise per track
            nr = a * nr + wr
            vl = al * (1.0 + nl)
            vr = ar * (1.0 + nr)
            vs = vl + vr
            sigma = (vr - vl) / vs if vs > 1e-9 or vs < -1e-9 else 0.0
            sigma = -1.0 if sigma < -1.0 else (1.0 if sigma > 1.0 else sigma)
            # the outer track (right in a left turn) slips more, the inner less: it turns less
            turn = gain * sigma
            vl *= grip + turn
            vr *= grip - turn
            # vehicle.track_arc_increment(th, vl, vr, inv_gauge, icr, dt) written out, operation
            # for operation (the call was a fifth of the step; test_plant checks the two agree)
            omega = (vr - vl) * inv_gauge
            v_x = (vl + vr) * 0.5
            v_y = neg_icr * omega
            h = omega * dt
            mid = th + 0.5 * h
            c = dt * (1.0 - h * h / 24.0)
            cm, sm = cos(mid), sin(mid)
            x += c * (v_x * cm - v_y * sm)
            y += c * (v_x * sm + v_y * cm)
            th += h
            t += dt
            ht_append(t)
            hp_append((x, y, th))
        self._act_l, self._act_r = al, ar
        self._noise_l, self._noise_r = nl, nr
        self._x, self._y, self._theta, self.t_s = x, y, th, t
        if len(ht) > 2 * self._hist_keep:
            del ht[:-self._hist_keep]
            del hp[:-self._hist_keep]

    def pose_at(self, t_s: float) -> tuple[float, float, float]:
        """CG pose (e, n, heading) at time t_s, interpolated between steps; advances if needed."""
        with self._lock:
            if t_s > self.t_s:
                self.advance_to(t_s)
            ht, hp = self._ht, self._hp
            i = bisect.bisect_left(ht, t_s)
            if i <= 0:
                return hp[0]
            if i >= len(ht):
                return hp[-1]
            t_a, t_b = ht[i - 1], ht[i]
            f = (t_s - t_a) / (t_b - t_a)
            (xa, ya, tha), (xb, yb, thb) = hp[i - 1], hp[i]
            return xa + f * (xb - xa), ya + f * (yb - ya), tha + f * (thb - tha)

    def prism_at(self, t_s: float) -> tuple[float, float]:
        x, y, th = self.pose_at(t_s)
        return prism_position(x, y, th, self.cfg.prism_offset_m)

    def truth(self, t_s: float) -> TruthSample:
        x, y, th = self.pose_at(t_s)
        pe, pn = prism_position(x, y, th, self.cfg.prism_offset_m)
        return TruthSample.of(t_s=t_s, cg_e_m=x, cg_n_m=y, heading_rad=th, prism_e_m=pe, prism_n_m=pn)

    def track_speeds(self) -> tuple[float, float]:
        """Current actual track speeds after the lag (before noise and slip)."""
        with self._lock:
            return self._act_l, self._act_r

    def reposition(self, pose: tuple[float, float, float]) -> None:
        """Put the (stopped) dozer somewhere else: the operator carrying it during calibration."""
        with self._lock:
            self._x, self._y, self._theta = (float(v) for v in pose)
            self._act_l = self._act_r = self._cmd_l = self._cmd_r = 0.0
            self._ht = [self.t_s]
            self._hp = [(self._x, self._y, self._theta)]


def _actuator_command(cfg: PlantConfig, v_mps: float) -> float:
    """What a track is actually told: dead band, quantisation (round half to even), saturation."""
    v = float(v_mps)
    if abs(v) < cfg.dead_band_mps:
        v = 0.0
    if cfg.quantisation_mps > 0:
        v = round(v / cfg.quantisation_mps) * cfg.quantisation_mps
    return max(-cfg.max_track_speed_mps, min(cfg.max_track_speed_mps, v))


def steady_state_curvature(cfg: PlantConfig, v_left_mps: float, v_right_mps: float) -> float:
    """Noise-free steady-state curvature [1/m] of the CG path for constant track commands.

    The same physics as `Plant._integrate` without noise and lag: what a perfect calibration
    would measure (used to check the calibration against the simulator's truth).
    """
    vl, vr = _actuator_command(cfg, v_left_mps), _actuator_command(cfg, v_right_mps)
    if vl + vr == 0:
        return 0.0
    sigma = max(-1.0, min(1.0, (vr - vl) / (vl + vr)))
    grip, turn = 1.0 - cfg.slip_mean, cfg.slip_turning_gain * sigma
    v_x, v_y, omega = body_velocities(vl * (grip + turn), vr * (grip - turn),
                                      1.0 / (cfg.gauge_expansion * cfg.track_gauge_m), cfg.icr_shift_m)
    return float(omega / math.hypot(v_x, v_y))
