"""The emulated GeoCOM instrument's model: profiles, configuration, fault switches, and the
physics (ATR lock with field of view and prediction, continuous EDM epochs with noise, SYSTIME).

`InstrumentModel` holds the instrument's state as the RPCs leave it and steps the lock model and
the EDM on the emulator's clock; drivers.geocom_emulator.server serves it over GeoCOM. Figures
from data sheets are marked [unverified] where we could not check them against an instrument.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

from core.numeric import TWO_PI, wrap_pi

from ..prism_paths import PrismPath, circle_path

# --------------------------------------------------------------------------------------------------
# Profiles and configuration


@dataclass(frozen=True)
class GeoComProfile:
    """What identifies an instrument model and its accuracy (datasheet values are [unverified])."""

    key: str
    instrument_name: str
    serial_no: int = 123456
    geocom_version: tuple[int, int, int] = (1, 50, 0)
    firmware: tuple[int, int, int] = (8, 50, 0)
    device_class: int = 203  # TPS_CLASS_1201
    device_type: int = 2062  # TCR 0x2 + MOT 0x4 + ATR 0x8 + PS 0x800
    sigma_ang_rad: float = 4.85e-6  # 1"
    sigma_d_a_m: float = 0.003
    sigma_d_b_ppm: float = 1.5
    t_edm_s: float = 0.15


PROFILES: dict[str, GeoComProfile] = {
    "tcrp1201": GeoComProfile("tcrp1201", "TCRP1201 R300"),
    # TS30: device class unknown to us (placeholder 0), 0.5", EDM figures [unverified]
    "ts30": GeoComProfile("ts30", 'TS30 0.5" R1000', serial_no=365001, firmware=(3, 0, 0),
                          device_class=0, sigma_ang_rad=2.42e-6, sigma_d_a_m=0.005,
                          sigma_d_b_ppm=2.0, t_edm_s=0.10),
}

# prism constants in metres [unverified values]
PRISM_CONSTANTS_M = {0: 0.0, 1: 0.0175, 2: 0.0, 3: 0.0231, 7: 0.030, 8: 0.0, 9: 0.0, 10: 0.0}


@dataclass(frozen=True)
class EmulatorConfig:
    """The emulator's time and physics model. All times in seconds.

    `None` values come from the profile. Tests shorten t_fa_s / t_search_* / t_edm_s.
    d_min_lock_m: 1.5 m by default so a lab track works; Leica's figure for LOCK on a 360 prism
    is 5 m (a TS12P data sheet) - set 5.0 to model it.
    """

    t_proc_s: float = 0.008
    t_proc_meas_s: float = 0.015
    simulate_wire: bool = True
    t_fa_s: float = 1.5
    t_search_min_s: float = 1.0
    t_search_per_rad_s: float = 4.0
    t_inc_s: float = 0.3
    t_single_s: float = 0.5
    t_edm_s: float | None = None
    tau_ang_s: float = 0.005
    tau_ad_s: float = 0.03
    t_stale_s: float = 1.0
    t_pred_s: float = 1.0
    tick_s: float = 0.005
    omega_max_rad_s: float = 0.8
    fov_half_rad: float = 0.013
    d_min_lock_m: float = 1.5
    d_max_lock_m: float = 600.0
    sigma_ang_rad: float | None = None
    sigma_d_a_m: float | None = None
    sigma_d_b_ppm: float | None = None
    noise: bool = True
    drift_ppm: float = 0.0
    systime_start_ms: int = 60_000
    queue_max: int = 8
    licence: bool = True
    mounted_prism_type: int = 3  # the physical prism: its constant is the truth
    axis_enh: tuple[float, float, float] = (0.0, 0.0, 0.0)  # true trunnion-axis centre, grid
    hz_circle_offset_rad: float = 0.0  # physical orientation of the horizontal circle
    initial_pointing: str | tuple[float, float] = "prism"  # or raw (Hz, V) in rad
    initial_pointing_error_rad: float = 0.003
    seed: int = 1

    def scaled(self, factor: float) -> EmulatorConfig:
        """Long actions (FineAdjust, Search, inclination, single distance) `factor` times faster."""
        return replace(self, t_fa_s=self.t_fa_s * factor, t_search_min_s=self.t_search_min_s * factor,
                       t_search_per_rad_s=self.t_search_per_rad_s * factor,
                       t_inc_s=self.t_inc_s * factor, t_single_s=self.t_single_s * factor)


@dataclass
class Faults:
    """Fault injection. Counters are consumed one reply at a time; p_* are probabilities.
    `asleep` and the reply faults act in the server; `occluded` / `occluded_fn` hide the prism."""

    p_drop: float = 0.0
    p_delay: float = 0.0
    delay_s: float = 2.0
    p_corrupt: float = 0.0
    p_garbage: float = 0.0
    drop_next: int = 0
    delay_next: int = 0
    corrupt_next: int = 0
    corrupt_where: str = "value"  # "value" | "trid"
    split_next: int = 0
    split_pause_s: float = 0.05
    asleep: bool = False
    occluded: bool = False
    occluded_fn: Callable[[float], bool] | None = None





@dataclass
class _Epoch:
    d_m: float
    hz_raw: float
    v: float
    t_s: float
    systime_ms: int
    enh: tuple[float, float, float]


class InstrumentModel:
    """The instrument's state and physics on the emulator's clock (no I/O).

    profile: "tcrp1201" | "ts30" or a GeoComProfile; prism_at: truth callable (default: a
    circle), called for times up to a few tens of ms in the past; config: EmulatorConfig;
    clock: seconds (default time.monotonic); emulator time counts from construction.
    The server's RPC handlers set the state (user ATR/LOCK, EDM mode, station, ...) and call
    `_advance()` before they read it.
    """

    def __init__(self, profile: str | GeoComProfile = "tcrp1201",
                 prism_at: PrismPath | None = None, config: EmulatorConfig | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if isinstance(profile, str):
            try:
                profile = PROFILES[profile.lower()]
            except KeyError:
                raise ValueError(f"unknown GeoCOM profile {profile!r}; use one of {sorted(PROFILES)}") from None
        self.profile = profile
        self.config = cfg = config or EmulatorConfig()
        self.prism_at = prism_at or circle_path()
        self._clock = clock
        self._t0 = clock()
        self.faults = Faults()
        self._rng = random.Random(cfg.seed)
        self.t_edm_s = cfg.t_edm_s if cfg.t_edm_s is not None else profile.t_edm_s
        self.sigma_ang = cfg.sigma_ang_rad if cfg.sigma_ang_rad is not None else profile.sigma_ang_rad
        self.sigma_d_a = cfg.sigma_d_a_m if cfg.sigma_d_a_m is not None else profile.sigma_d_a_m
        self.sigma_d_b = cfg.sigma_d_b_ppm if cfg.sigma_d_b_ppm is not None else profile.sigma_d_b_ppm
        # instrument state, as the RPCs set it
        self.atr_user = False
        self.lock_user = False
        self.status = 0  # MOT lock status: 0 locked out, 1 locked in, 2 prediction
        self.fine_adjusted = False
        self.incline_switch = 1
        self.edm_mode = 2
        self.edm_running = False
        self.edm_continuous = False
        self._next_epoch_t = 0.0
        self._single_t: float | None = None
        self.last: _Epoch | None = None
        self._prev_epoch_enh: tuple | None = None
        self.station = (0.0, 0.0, 0.0, 0.0)
        self.hz_offset = 0.0
        self.reflector_height = 0.0
        self.prism_type = 3
        self.prism_corr = PRISM_CONSTANTS_M.get(3, 0.0)
        # telescope (raw circle readings)
        self._t_model = 0.0
        hz, v, _ = self._polar_true(0.0)
        if cfg.initial_pointing == "prism":
            err = cfg.initial_pointing_error_rad
            self.tel_hz, self.tel_v = hz + err, v - err * 0.5
        else:
            self.tel_hz, self.tel_v = cfg.initial_pointing
        self._tel_rate = (0.0, 0.0)
        self._pred_rate = (0.0, 0.0)
        self._t_pred_start = 0.0

    # ---- time ------------------------------------------------------------------------------------

    def now(self) -> float:
        """Emulator time: seconds since construction on `clock`."""
        return self._clock() - self._t0

    def clock_time(self, t_emu_s: float) -> float:
        """Emulator time -> the `clock` the emulator was given."""
        return t_emu_s + self._t0

    def systime_ms(self, t_s: float | None = None) -> int:
        """SYSTIME (ms since power-on, signed 32-bit, drifting by drift_ppm)."""
        t = self.now() if t_s is None else t_s
        ms = int(self.config.systime_start_ms + t * 1000.0 * (1.0 + self.config.drift_ppm * 1e-6))
        ms &= 0xFFFFFFFF
        return ms - (1 << 32) if ms >= (1 << 31) else ms

    def time_of_systime(self, ms: int) -> float:
        """Inverse of systime_ms (emulator seconds), valid for ~24 days after start."""
        d = (int(ms) - self.config.systime_start_ms) & 0xFFFFFFFF
        return d / 1000.0 / (1.0 + self.config.drift_ppm * 1e-6)

    # ---- geometry and the lock model -------------------------------------------------------------

    def _gauss(self, sigma: float) -> float:
        return self._rng.gauss(0.0, sigma) if self.config.noise and sigma > 0 else 0.0

    def _polar_true(self, t: float) -> tuple[float, float, float]:
        """Raw circle reading Hz, zenith angle V, slope distance from the true axis to the prism."""
        e, n, h = self.prism_at(t)
        ae, an, ah = self.config.axis_enh
        de, dn, dh = e - ae, n - an, h - ah
        hd = math.hypot(de, dn)
        az = math.atan2(de, dn)
        return ((az - self.config.hz_circle_offset_rad) % TWO_PI, math.atan2(hd, dh),
                math.sqrt(hd * hd + dh * dh))

    def _occluded(self, t: float) -> bool:
        f = self.faults
        return f.occluded or (f.occluded_fn is not None and f.occluded_fn(t))

    def _in_window(self, hz, v, d, t, hz0, v0, half_hz, half_v) -> bool:
        fov = self.config.fov_half_rad
        ok_angle = abs(wrap_pi(hz - hz0)) * math.sin(v) <= half_hz + fov and \
            abs(v - v0) <= half_v + fov
        return ok_angle and self.config.d_min_lock_m <= d <= self.config.d_max_lock_m and \
            not self._occluded(t)

    def _pointing_error(self, hz, v) -> float:
        return math.hypot(wrap_pi(hz - self.tel_hz) * math.sin(v), v - self.tel_v)

    def _lose_lock(self) -> None:
        self.status = 0
        self.fine_adjusted = False
        self._tel_rate = (0.0, 0.0)

    def _advance(self) -> None:
        """Step the lock model and the EDM in ticks up to now."""
        cfg = self.config
        t_now = self.now()
        if self.status == 0 and not self.edm_running:
            self._t_model = t_now
            return
        dt = cfg.tick_s
        while self._t_model + dt <= t_now:
            self._t_model += dt
            self._tick(self._t_model, dt)

    def _tick(self, t: float, dt: float) -> None:
        cfg = self.config
        hz, v, d = self._polar_true(t)
        if self.status == 1:
            rate_before = self._tel_rate  # the smooth tracking rate, before this tick's chase
            step = cfg.omega_max_rad_s * dt
            dhz = max(-step, min(step, wrap_pi(hz - self.tel_hz)))
            dv = max(-step, min(step, v - self.tel_v))
            self.tel_hz = (self.tel_hz + dhz) % TWO_PI
            self.tel_v += dv
            self._tel_rate = (dhz / dt, dv / dt)
            if self._pointing_error(hz, v) > cfg.fov_half_rad or self._occluded(t) or \
                    not cfg.d_min_lock_m <= d <= cfg.d_max_lock_m:
                self.status = 2
                self._t_pred_start = t
                self._pred_rate = rate_before
        elif self.status == 2:
            self.tel_hz = (self.tel_hz + self._pred_rate[0] * dt) % TWO_PI
            self.tel_v += self._pred_rate[1] * dt
            if self._pointing_error(hz, v) <= cfg.fov_half_rad and not self._occluded(t) and \
                    cfg.d_min_lock_m <= d <= cfg.d_max_lock_m:
                self.status = 1
            elif t - self._t_pred_start > cfg.t_pred_s:
                self._lose_lock()
        if self.edm_running:
            if self.edm_continuous:
                while self._next_epoch_t <= t:
                    if self.status == 1:
                        self._record_epoch(self._next_epoch_t)
                    self._next_epoch_t += self.t_edm_s
            elif self._single_t is not None and self._single_t <= t:
                if self.status == 1 or self._pointing_error(hz, v) <= cfg.fov_half_rad:
                    self._record_epoch(self._single_t)
                self._single_t = None
                self.edm_running = False

    def _record_epoch(self, t_d: float) -> None:
        _, _, d_true = self._polar_true(t_d)
        hz_a, v_a, _ = self._polar_true(t_d - self.config.tau_ad_s)  # angle-distance latency
        c_true = PRISM_CONSTANTS_M.get(self.config.mounted_prism_type, 0.0)
        sigma_d = self.sigma_d_a + self.sigma_d_b * 1e-6 * d_true
        d = d_true + (self.prism_corr - c_true) + self._gauss(sigma_d)
        hz_a += self._gauss(self.sigma_ang)
        v_a += self._gauss(self.sigma_ang)
        enh = self._enh(self._oriented(hz_a), v_a, d)
        if self.last is not None:
            self._prev_epoch_enh = self.last.enh
        self.last = _Epoch(d, hz_a, v_a, t_d, self.systime_ms(t_d), enh)

    def _oriented(self, hz_raw: float) -> float:
        return (hz_raw - self.hz_offset) % TWO_PI

    def _current_raw_angles(self, t: float, noise: bool = True) -> tuple[float, float]:
        if self.status == 1:
            hz, v, _ = self._polar_true(t - self.config.tau_ang_s)
        else:
            hz, v = self.tel_hz, self.tel_v
        if noise:
            hz, v = hz + self._gauss(self.sigma_ang), v + self._gauss(self.sigma_ang)
        return hz, v

    def _current_angles(self, t: float) -> tuple[float, float]:
        hz, v = self._current_raw_angles(t)
        return self._oriented(hz), v

    def _enh(self, hz: float, v: float, d: float) -> tuple[float, float, float]:
        e0, n0, h0, hi = self.station
        return (e0 + d * math.sin(v) * math.sin(hz), n0 + d * math.sin(v) * math.cos(hz),
                h0 + hi + d * math.cos(v) - self.reflector_height)
