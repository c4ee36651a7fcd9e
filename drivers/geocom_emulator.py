"""A GeoCOM total-station emulator: the instrument side of geocom.md 7.4-7.7.

It reads requests from a byte link (a pty via `drivers.pty_link`, a socket or a pair of fds) and
answers them like a TCRP1201 / TS30 would: station setup state set by RPCs, an ATR lock model
(status 0/1/2, field of view, prediction, minimum lock distance), continuous EDM epochs with noise,
RC 1284/1285/1292 rules, the COM double precision, wire time (10 bits per byte at the configured
baud, simulated even on a pty), a FIFO of 8 requests, and fault injection.

The prism truth is a callable `prism_at(t_s) -> (e, n, h)` in grid metres on the emulator's clock
(seconds since the emulator was created, from `clock`, default time.monotonic); it may be called for
times up to a few tens of ms in the past. Scripted paths: `circle_path`, `line_path`.
"""

from __future__ import annotations

import math
import random
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, replace
from typing import Callable

from .geocom import (
    GRC_ABORT, GRC_ATA_NO_TARGETS, GRC_AUT_NO_TARGET, GRC_AUT_NOT_ENABLED, GRC_COM_PROC_UNAVAIL,
    GRC_IVPARAM, GRC_NA, GRC_TMC_ACCURACY_GUARANTEE, GRC_TMC_ANGLE_OK, GRC_TMC_BUSY,
    GRC_TMC_DIST_ERROR, RPC, GeoByte, Request, decode_double, decode_long, format_reply,
    parse_request,
)

TWO_PI = 2.0 * math.pi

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
    # TS30: class not listed in S1 (placeholder 0), 0.5", EDM figures unverified
    "ts30": GeoComProfile("ts30", 'TS30 0.5" R1000', serial_no=365001, firmware=(3, 0, 0),
                          device_class=0, sigma_ang_rad=2.42e-6, sigma_d_a_m=0.005,
                          sigma_d_b_ppm=2.0, t_edm_s=0.10),
}

# prism constants in metres [unverified values]
PRISM_CONSTANTS_M = {0: 0.0, 1: 0.0175, 2: 0.0, 3: 0.0231, 7: 0.030, 8: 0.0, 9: 0.0, 10: 0.0}


@dataclass(frozen=True)
class EmulatorConfig:
    """The emulator's time and physics model (geocom.md 7.5-7.7). All times in seconds.

    `None` values come from the profile. Tests shorten t_fa_s / t_search_* / t_edm_s.
    d_min_lock_m: 1.5 m by default so a lab track works; Leica's figure for LOCK on a 360 prism
    is 5 m (TS12P data, geocom.md 3.4) - set 5.0 to model it.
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

    def scaled(self, factor: float) -> "EmulatorConfig":
        """Long actions (FineAdjust, Search, inclination, single distance) `factor` times faster."""
        return replace(self, t_fa_s=self.t_fa_s * factor, t_search_min_s=self.t_search_min_s * factor,
                       t_search_per_rad_s=self.t_search_per_rad_s * factor,
                       t_inc_s=self.t_inc_s * factor, t_single_s=self.t_single_s * factor)


@dataclass
class Faults:
    """Fault injection (7.7). Counters are consumed one reply at a time; p_* are probabilities."""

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


# --------------------------------------------------------------------------------------------------
# Scripted prism paths (grid E/N/H)


def circle_path(center_e_m: float = 6.0, center_n_m: float = 0.0, radius_m: float = 2.0,
                speed_mps: float = 0.3, h_m: float = 0.0) -> Callable[[float], tuple]:
    """Counter-clockwise circle at `speed_mps`, starting east of the centre at t = 0."""
    w = speed_mps / radius_m

    def prism_at(t_s: float) -> tuple[float, float, float]:
        a = w * t_s
        return (center_e_m + radius_m * math.cos(a), center_n_m + radius_m * math.sin(a), h_m)

    return prism_at


def line_path(start_en_m: tuple[float, float] = (5.0, -2.0), end_en_m: tuple[float, float] = (5.0, 2.0),
              speed_mps: float = 0.3, h_m: float = 0.0) -> Callable[[float], tuple]:
    """Back and forth between two points at `speed_mps` (triangle wave)."""
    (e0, n0), (e1, n1) = start_en_m, end_en_m
    length = math.hypot(e1 - e0, n1 - n0)
    period = 2.0 * length / speed_mps

    def prism_at(t_s: float) -> tuple[float, float, float]:
        u = (t_s % period) / period * 2.0
        f = u if u <= 1.0 else 2.0 - u
        return (e0 + f * (e1 - e0), n0 + f * (n1 - n0), h_m)

    return prism_at


def static_point(e_m: float = 6.0, n_m: float = 0.0, h_m: float = 0.0) -> Callable[[float], tuple]:
    return lambda t_s: (e_m, n_m, h_m)


# --------------------------------------------------------------------------------------------------


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % TWO_PI - math.pi


class _Abort(Exception):
    pass


@dataclass
class _Epoch:
    d_m: float
    hz_raw: float
    v: float
    t_s: float
    systime_ms: int
    enh: tuple[float, float, float]


@dataclass
class _Pending:
    raw: bytes
    t_s: float  # emulator time the terminator arrived


class GeoComEmulator:
    """The instrument side of GeoCOM (7.4-7.7).

    profile: "tcrp1201" | "ts30" or a GeoComProfile; baud: simulated wire speed; prism_at: truth
    callable (default: a circle); config: EmulatorConfig; clock: seconds (default time.monotonic).
    Attach a link (`attach(FdLink/PtyLink)`), then `start()`; `close()` when done.
    """

    def __init__(self, profile: str | GeoComProfile = "tcrp1201", baud: int = 19200,
                 prism_at: Callable[[float], tuple] | None = None,
                 config: EmulatorConfig | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if isinstance(profile, str):
            try:
                profile = PROFILES[profile.lower()]
            except KeyError:
                raise ValueError(f"unknown GeoCOM profile {profile!r}; use one of {sorted(PROFILES)}")
        self.profile = profile
        self.baud = int(baud)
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
        # link and threads
        self.link = None
        self._rx = bytearray()
        self._queue: deque[_Pending] = deque()
        self._cv = threading.Condition()
        self._abort = threading.Event()
        self._closing = False
        self._worker: threading.Thread | None = None
        self.history: deque[tuple[float, str, str]] = deque(maxlen=20000)  # (t, "RX"|"TX"|..., line)
        self.counters = {"requests": 0, "replies": 0, "dropped": 0, "queue_overflow": 0,
                         "malformed": 0, "beeps": 0, "aborts": 0}
        # instrument state (7.4)
        self.precision = 15
        self.atr_user = False
        self.lock_user = False
        self.status = 0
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

    def _sleep_until(self, t_s: float, abortable: bool = False) -> None:
        while True:
            dt = t_s - self.now()
            if dt <= 0:
                return
            if abortable:
                if self._abort.wait(dt):
                    raise _Abort()
            else:
                time.sleep(dt)

    # ---- link ------------------------------------------------------------------------------------

    def attach(self, link) -> None:
        self.link = link
        link.on_data = self._on_data

    def start(self) -> "GeoComEmulator":
        if self._worker is None:
            self._worker = threading.Thread(target=self._work, name="geocom-emulator", daemon=True)
            self._worker.start()
        if self.link is not None:
            self.link.start()
        return self

    def close(self) -> None:
        with self._cv:
            self._closing = True
            self._cv.notify_all()
        self._abort.set()
        if self._worker is not None and self._worker is not threading.current_thread():
            self._worker.join(timeout=5.0)
        if self.link is not None:
            self.link.close()

    def unplug(self) -> None:
        """Cable unplugged: the driver's port fails with EIO (pty links only)."""
        self.link.vanish()

    def send_garbage(self, data: bytes = b"\x00\xff@@ noise ##\r\n") -> None:
        self._write(data, note="garbage")

    def _write(self, data: bytes, note: str = "TX") -> None:
        self.history.append((self.now(), note, data.decode("ascii", errors="replace").rstrip("\r\n")))
        if self.link is not None:
            self.link.write(data)

    def _on_data(self, data: bytes) -> None:
        t = self.now()
        self._rx += data
        while True:
            nl = self._rx.find(b"\n")
            if nl < 0:
                break
            line = bytes(self._rx[:nl + 1])
            del self._rx[:nl + 1]
            text = line.strip()
            if not text:
                continue  # the optional leading LF
            if text == b"c":
                self.counters["aborts"] += 1
                self._abort.set()
                continue
            self.history.append((t, "RX", text.decode("ascii", errors="replace")))
            with self._cv:
                if len(self._queue) >= self.config.queue_max:
                    self.counters["queue_overflow"] += 1  # "data may be lost": drop the newest
                    continue
                self._queue.append(_Pending(line, t))
                self._cv.notify()

    def _work(self) -> None:
        while True:
            with self._cv:
                while not self._queue and not self._closing:
                    self._cv.wait(0.5)
                if self._closing:
                    return
                item = self._queue.popleft()
            try:
                self._serve(item)
            except Exception as exc:  # noqa: BLE001 - a model bug must not kill the instrument
                self.history.append((self.now(), "ERR", repr(exc)))

    # ---- one request ------------------------------------------------------------------------------

    def _serve(self, item: _Pending) -> None:
        cfg = self.config
        # absolute deadlines so that sleep overshoots do not add up: request wire time (its last
        # byte arrives 10*len/baud after the first), then t_proc, then the reply's wire time
        t_start = item.t_s + (10.0 * len(item.raw) / self.baud if cfg.simulate_wire else 0.0)
        if self.faults.asleep:
            self.counters["dropped"] += 1
            return
        self.counters["requests"] += 1
        req = parse_request(item.raw)
        if req is None:
            self.counters["malformed"] += 1
            self._sleep_until(t_start + cfg.t_proc_s)
            self._reply(b"%R1P,3080,0:0\r\n", t_start + cfg.t_proc_s)
            return
        meas = req.rpc in (RPC.TMC_GetCoordinate, RPC.TMC_GetSimpleMea, RPC.TMC_GetFullMeas)
        t_ready = t_start + (cfg.t_proc_meas_s if meas else cfg.t_proc_s)
        self._sleep_until(t_ready)
        try:
            rc, values = self._dispatch(req)
        except (ValueError, IndexError):
            rc, values = GRC_IVPARAM, ()
        except _Abort:
            rc, values = GRC_ABORT, ()
        t_done = self.now()
        t_base = t_ready if t_done - t_ready < 0.002 else t_done  # the RPC itself waited
        self._reply(format_reply(0, req.trid, rc, values, self.precision), t_base)

    def _reply(self, data: bytes, t_base: float) -> None:
        f = self.faults
        if f.asleep:
            return
        if f.drop_next > 0 or (f.p_drop and self._rng.random() < f.p_drop):
            f.drop_next = max(0, f.drop_next - 1)
            self.counters["dropped"] += 1
            self.history.append((self.now(), "DROP", data.decode().rstrip()))
            return
        if f.corrupt_next > 0 or (f.p_corrupt and self._rng.random() < f.p_corrupt):
            f.corrupt_next = max(0, f.corrupt_next - 1)
            data = self._corrupt(data, f.corrupt_where)
        if f.p_garbage and self._rng.random() < f.p_garbage:
            self.send_garbage()
        if f.delay_next > 0 or (f.p_delay and self._rng.random() < f.p_delay):
            f.delay_next = max(0, f.delay_next - 1)
            self._sleep_until(self.now() + f.delay_s)
            t_base = self.now()
        if self.config.simulate_wire:
            self._sleep_until(t_base + 10.0 * len(data) / self.baud)
        self.counters["replies"] += 1
        if f.split_next > 0:
            f.split_next -= 1
            half = len(data) // 2
            self._write(data[:half])
            time.sleep(f.split_pause_s)
            self._write(data[half:])
        else:
            self._write(data)

    def _corrupt(self, data: bytes, where: str) -> bytes:
        text = data.decode("ascii")
        colon = text.index(":")
        if where == "trid":
            head = text[:colon]
            i = len(head) - 1
            d = head[i]
            new = str((int(d) + 1) % 10)
            return (head[:i] + new + text[colon:]).encode("ascii")
        digits = [i for i, ch in enumerate(text) if ch.isdigit() and i > colon + 1]
        if not digits:
            return data
        i = self._rng.choice(digits)
        return (text[:i] + str((int(text[i]) + 1 + self._rng.randrange(8)) % 10) + text[i + 1:]).encode()

    def answer(self, line: bytes | str) -> bytes:
        """Process one request synchronously (no wire time, no faults): the reply bytes."""
        req = parse_request(line)
        if req is None:
            return b"%R1P,3080,0:0\r\n"
        try:
            rc, values = self._dispatch(req)
        except (ValueError, IndexError):
            rc, values = GRC_IVPARAM, ()
        except _Abort:
            rc, values = GRC_ABORT, ()
        return format_reply(0, req.trid, rc, values, self.precision)

    # ---- the RPCs (7.4) ----------------------------------------------------------------------------

    def _dispatch(self, req: Request) -> tuple[int, tuple]:
        p = req.params
        rpc = req.rpc
        if 9000 <= rpc < 10000 and not self.config.licence:
            return GRC_NA, ()
        handler = self._HANDLERS.get(rpc)
        if handler is None:
            return GRC_COM_PROC_UNAVAIL, ()
        nparams, fn = handler
        if len(p) != nparams and not (nparams == 0 and p == ("",)):
            return GRC_IVPARAM, ()
        return fn(self, p)

    def _h_null(self, p):
        return 0, ()

    def _h_set_precision(self, p):
        n = decode_long(p[0])
        if not 0 <= n <= 15:
            return GRC_IVPARAM, ()
        self.precision = n
        return 0, ()

    def _h_get_precision(self, p):
        return 0, (self.precision,)

    def _h_com_version(self, p):
        return 0, self.profile.geocom_version

    def _h_switch_on(self, p):
        return 5, ()  # already on

    def _h_instrument_no(self, p):
        return 0, (self.profile.serial_no,)

    def _h_instrument_name(self, p):
        return 0, (self.profile.instrument_name,)

    def _h_fw_version(self, p):
        return 0, self.profile.firmware

    def _h_device_config(self, p):
        return 0, (self.profile.device_class, self.profile.device_type)

    def _h_date_time(self, p):
        t = time.localtime()
        return 0, (t.tm_year, GeoByte(t.tm_mon), GeoByte(t.tm_mday), GeoByte(t.tm_hour),
                   GeoByte(t.tm_min), GeoByte(t.tm_sec))

    def _h_lock_status(self, p):
        self._advance()
        return 0, (self.status,)

    def _h_set_atr(self, p):
        on = decode_long(p[0]) != 0
        if on and self.lock_user:  # LOCK changes to ATR mode [S1 p.40]
            self.lock_user = False
            self._lose_lock()
        self.atr_user = on
        return 0, ()

    def _h_get_atr(self, p):
        return 0, (int(self.atr_user),)

    def _h_set_lock(self, p):
        on = decode_long(p[0]) != 0
        self._advance()
        self.lock_user = on
        if on:
            self.atr_user = True
        else:
            self._lose_lock()
            self.edm_running = False  # [emulator convention] tracking aborted stops the EDM too
        return 0, ()

    def _h_get_lock(self, p):
        return 0, (int(self.lock_user),)

    def _h_fine_adjust(self, p):
        # [emulator convention] the prism must be inside the window when the RPC starts; the
        # instrument then follows it and aims at its position when the RPC ends
        w_hz, w_v = decode_double(p[0]), decode_double(p[1])
        self._advance()
        t = self.now()
        hz, v, d = self._polar_true(t)
        found = self._in_window(hz, v, d, t, self.tel_hz, self.tel_v, w_hz / 2.0, w_v / 2.0)
        self._abort.clear()
        self._sleep_until(t + self.config.t_fa_s, abortable=True)
        self._advance()
        t = self.now()
        hz, v, d = self._polar_true(t)
        if found and self._in_window(hz, v, d, t, hz, v, 0.0, 0.0):
            self.tel_hz, self.tel_v = hz, v
            self.fine_adjusted = True
            return 0, ()
        return GRC_AUT_NO_TARGET, ()

    def _h_search(self, p):
        a_hz, a_v = decode_double(p[0]), decode_double(p[1])
        self._advance()
        t = self.now()
        hz, v, d = self._polar_true(t)
        found = self._in_window(hz, v, d, t, self.tel_hz, self.tel_v, a_hz / 2.0, a_v / 2.0)
        cfg = self.config
        self._abort.clear()
        dur = cfg.t_search_min_s + (abs(a_hz) + abs(a_v)) * cfg.t_search_per_rad_s
        self._sleep_until(t + dur, abortable=True)
        self._advance()
        t = self.now()
        hz, v, d = self._polar_true(t)
        if found and self._in_window(hz, v, d, t, hz, v, 0.0, 0.0):
            off = cfg.fov_half_rad * 0.5
            self.tel_hz = hz + self._rng.uniform(-off, off) / max(math.sin(v), 0.1)
            self.tel_v = v + self._rng.uniform(-off, off)
            return 0, ()
        return GRC_AUT_NO_TARGET, ()

    def _h_lock_in(self, p):
        self._advance()
        if not self.lock_user:
            return GRC_AUT_NOT_ENABLED, ()
        if not self.fine_adjusted:
            return GRC_ATA_NO_TARGETS, ()
        if self.status != 1:
            self.status = 1
            self._tel_rate = (0.0, 0.0)
        return 0, ()

    def _h_set_incline(self, p):
        self.incline_switch = decode_long(p[0])
        return 0, ()

    def _h_get_incline(self, p):
        return 0, (self.incline_switch,)

    def _h_do_measure(self, p):
        cmd = decode_long(p[0])
        decode_long(p[1])
        self._advance()
        t = self.now()
        if cmd == 0:
            self.edm_running = False
        elif cmd == 3:
            self.edm_running = False
            self._single_t = None
            self.last = None
            self._prev_epoch_enh = None
        elif cmd in (1, 6, 8):
            continuous = cmd == 8 or self.edm_mode in (6, 7, 8, 9)
            if continuous:
                if not (self.edm_running and self.edm_continuous):
                    self._next_epoch_t = t + self.t_edm_s
                self.edm_running, self.edm_continuous = True, True
            elif self.edm_mode != 0:
                self.edm_running, self.edm_continuous = True, False
                self._single_t = t + self.config.t_single_s
        else:
            return GRC_IVPARAM, ()
        return 0, ()

    def _h_set_edm_mode(self, p):
        mode = decode_long(p[0])
        if self.edm_running:
            return GRC_TMC_BUSY, ()
        if not 0 <= mode <= 14:
            return GRC_IVPARAM, ()
        self.edm_mode = mode
        return 0, ()

    def _h_get_edm_mode(self, p):
        return 0, (self.edm_mode,)

    def _h_set_station(self, p):
        vals = tuple(decode_double(x) for x in p)
        self._advance()
        if self.last is not None or self.edm_running:
            return GRC_TMC_BUSY, ()
        self.station = vals
        return 0, ()

    def _h_get_station(self, p):
        return 0, tuple(float(x) for x in self.station)

    def _h_set_orientation(self, p):
        hz = decode_double(p[0])
        self._advance()
        if self.last is not None:
            return GRC_TMC_BUSY, ()
        hz_raw, _ = self._current_raw_angles(self.now(), noise=False)
        self.hz_offset = (hz_raw - hz) % TWO_PI
        return 0, ()

    def _h_set_height(self, p):
        self.reflector_height = decode_double(p[0])
        return 0, ()

    def _h_get_height(self, p):
        return 0, (float(self.reflector_height),)

    def _h_set_prism_corr(self, p):
        self.prism_corr = decode_double(p[0])
        return 0, ()

    def _h_get_prism_corr(self, p):
        return 0, (float(self.prism_corr),)

    def _h_set_prism_type(self, p):
        t = decode_long(p[0])
        if t not in PRISM_CONSTANTS_M:
            return GRC_IVPARAM, ()
        self.prism_type, self.prism_corr = t, PRISM_CONSTANTS_M[t]
        return 0, ()

    def _h_get_prism_type(self, p):
        return 0, (self.prism_type,)

    def _h_beep(self, p):
        self.counters["beeps"] += 1
        return 0, ()

    def _h_get_angle5(self, p):
        mode = decode_long(p[0])
        self._incline_cost(mode)
        self._advance()
        hz, v = self._current_angles(self.now())
        return 0, (hz, v)

    def _h_get_coordinate(self, p):
        rc, t = self._measure_common(p)
        hz, v = self._current_angles(t)
        cont_time = self.systime_ms(t)
        last = self.last
        if last is None:
            return rc, (0.0, 0.0, 0.0, 0, 0.0, 0.0, 0.0, 0)
        e, n, h = last.enh
        ec, nc, hc = self._enh(hz, v, last.d_m)
        return rc, (e, n, h, last.systime_ms, ec, nc, hc, cont_time)

    def _h_get_simple_mea(self, p):
        rc, t = self._measure_common(p)
        hz, v = self._current_angles(t)
        d = self.last.d_m if self.last is not None else 0.0
        return rc, (hz, v, d)

    def _h_get_full_meas(self, p):
        rc, t = self._measure_common(p)
        hz, v = self._current_angles(t)
        last = self.last
        no_dist = last is None or rc in (GRC_TMC_ANGLE_OK, GRC_TMC_DIST_ERROR)
        d = 0.0 if no_dist else last.d_m
        dist_time = float(last.systime_ms) if last is not None else 0.0
        cross, length = self._gauss(1e-6), self._gauss(1e-6)
        return rc, (hz, v, float(self.sigma_ang), cross, length, 1e-5, d, dist_time)

    def _measure_common(self, p) -> tuple[int, float]:
        """Wait logic and RC rules shared by GetCoordinate / GetSimpleMea / GetFullMeas (7.5)."""
        wait_s = max(0, decode_long(p[0])) / 1000.0
        mode = decode_long(p[1])
        self._incline_cost(mode)
        self._advance()
        if self.last is None and self.edm_running and self.status == 1:
            deadline = self.now() + wait_s
            while self.last is None and self.now() < deadline and self.status == 1:
                self._sleep_until(min(deadline, self.now() + self.config.tick_s))
                self._advance()
        t = self.now()
        last = self.last
        if last is None:
            return (GRC_TMC_ANGLE_OK if self.status == 1 else GRC_TMC_DIST_ERROR), t
        if t - last.t_s > self.config.t_stale_s or self.status != 1:
            return GRC_TMC_ANGLE_OK, t
        moved = self._prev_epoch_enh is not None and \
            math.dist(last.enh, self._prev_epoch_enh) > 0.001
        if moved or math.hypot(*self._tel_rate) > 0.001:
            return GRC_TMC_ACCURACY_GUARANTEE, t
        return 0, t

    def _incline_cost(self, mode: int) -> None:
        if mode == 0:
            self._sleep_until(self.now() + self.config.t_inc_s)

    _HANDLERS = {
        RPC.COM_NullProc: (0, _h_null),
        RPC.COM_SetDoublePrecision: (1, _h_set_precision),
        RPC.COM_GetDoublePrecision: (0, _h_get_precision),
        RPC.COM_GetSWVersion: (0, _h_com_version),
        RPC.COM_SwitchOnTPS: (1, _h_switch_on),
        RPC.CSV_GetInstrumentNo: (0, _h_instrument_no),
        RPC.CSV_GetInstrumentName: (0, _h_instrument_name),
        RPC.CSV_GetSWVersion: (0, _h_fw_version),
        RPC.CSV_GetDeviceConfig: (0, _h_device_config),
        RPC.CSV_GetDateTime: (0, _h_date_time),
        RPC.MOT_ReadLockStatus: (0, _h_lock_status),
        RPC.AUS_SetUserAtrState: (1, _h_set_atr),
        RPC.AUS_GetUserAtrState: (0, _h_get_atr),
        RPC.AUS_SetUserLockState: (1, _h_set_lock),
        RPC.AUS_GetUserLockState: (0, _h_get_lock),
        RPC.AUT_FineAdjust: (3, _h_fine_adjust),
        RPC.AUT_Search: (3, _h_search),
        RPC.AUT_LockIn: (0, _h_lock_in),
        RPC.TMC_SetInclineSwitch: (1, _h_set_incline),
        RPC.TMC_GetInclineSwitch: (0, _h_get_incline),
        RPC.TMC_DoMeasure: (2, _h_do_measure),
        RPC.TMC_SetEdmMode: (1, _h_set_edm_mode),
        RPC.TMC_GetEdmMode: (0, _h_get_edm_mode),
        RPC.TMC_SetStation: (4, _h_set_station),
        RPC.TMC_GetStation: (0, _h_get_station),
        RPC.TMC_SetOrientation: (1, _h_set_orientation),
        RPC.TMC_SetHeight: (1, _h_set_height),
        RPC.TMC_GetHeight: (0, _h_get_height),
        RPC.TMC_SetPrismCorr: (1, _h_set_prism_corr),
        RPC.TMC_GetPrismCorr: (0, _h_get_prism_corr),
        RPC.BAP_SetPrismType: (1, _h_set_prism_type),
        RPC.BAP_GetPrismType: (0, _h_get_prism_type),
        RPC.TMC_GetCoordinate: (2, _h_get_coordinate),
        RPC.TMC_GetSimpleMea: (2, _h_get_simple_mea),
        RPC.TMC_GetAngle5: (1, _h_get_angle5),
        RPC.TMC_GetFullMeas: (2, _h_get_full_meas),
        RPC.BMM_BeepAlarm: (0, _h_beep),
    }

    # ---- geometry and the lock model (7.5, 7.6) --------------------------------------------------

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
        ok_angle = abs(_wrap_pi(hz - hz0)) * math.sin(v) <= half_hz + fov and \
            abs(v - v0) <= half_v + fov
        return ok_angle and self.config.d_min_lock_m <= d <= self.config.d_max_lock_m and \
            not self._occluded(t)

    def _pointing_error(self, hz, v) -> float:
        return math.hypot(_wrap_pi(hz - self.tel_hz) * math.sin(v), v - self.tel_v)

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
            dhz = max(-step, min(step, _wrap_pi(hz - self.tel_hz)))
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


# --------------------------------------------------------------------------------------------------
# Serving


def serve_on_pty(profile: str | GeoComProfile = "tcrp1201", baud: int = 19200,
                 prism_at: Callable[[float], tuple] | None = None,
                 config: EmulatorConfig | None = None,
                 clock: Callable[[], float] = time.monotonic) -> tuple[GeoComEmulator, str]:
    """Start an emulator on a new pty pair; returns (emulator, slave path for the driver)."""
    from .pty_link import PtyLink

    emu = GeoComEmulator(profile, baud, prism_at, config, clock)
    link = PtyLink()
    emu.attach(link)
    emu.start()
    return emu, link.slave_path


def serve_on_fds(read_fd: int, write_fd: int, profile: str | GeoComProfile = "tcrp1201",
                 baud: int = 19200, prism_at=None, config: EmulatorConfig | None = None,
                 keep: object = None) -> GeoComEmulator:
    """Serve on a pair of file descriptors (or one socket's fileno twice, with `keep=sock`)."""
    from .pty_link import FdLink

    emu = GeoComEmulator(profile, baud, prism_at, config)
    emu.attach(FdLink(read_fd, write_fd, keep=keep))
    emu.start()
    return emu


def serve_on_socket(sock, **kwargs) -> GeoComEmulator:
    """Serve on a connected socket (e.g. one end of socket.socketpair(), or an accepted client)."""
    return serve_on_fds(sock.fileno(), sock.fileno(), keep=sock, **kwargs)


def scripted_path(name: str) -> Callable[[float], tuple]:
    if name == "circle":
        return circle_path()
    if name == "line":
        return line_path()
    raise ValueError(f"unknown path {name!r}; use circle or line")


def hold_until_locked(emu: "GeoComEmulator", path: Callable[[float], tuple]) -> Callable[[float], tuple]:
    """The scripted prism stands at its start until the instrument first locks on, as the dozer
    does in the lab while the operator acquires it; then it moves along `path` from t = 0."""
    started: list[float] = []

    def prism_at(t_s: float) -> tuple:
        if not started and emu.status == 1:
            started.append(t_s)
        return path(t_s - started[0] if started else 0.0)

    return prism_at


def main_emulate_geocom(args) -> int:
    """`emulate geocom`: print `port: <path>` and serve until SIGINT/SIGTERM or --seconds."""
    profile = getattr(args, "profile", "tcrp1201") or "tcrp1201"
    baud = int(getattr(args, "baud", 19200) or 19200)
    seconds = getattr(args, "seconds", None)
    emu, path = serve_on_pty(profile, baud, None)
    emu.prism_at = hold_until_locked(emu, scripted_path(getattr(args, "path", "circle") or "circle"))
    stop = threading.Event()
    previous = {}

    def on_signal(signum, frame):
        stop.set()

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    print(f"port: {path}", flush=True)
    print(f"GeoCOM emulator {emu.profile.instrument_name} at {baud} baud (wire time simulated); "
          "Ctrl-C to stop", file=sys.stderr, flush=True)
    try:
        deadline = None if seconds is None else time.monotonic() + float(seconds)
        while not stop.is_set():
            if deadline is not None and time.monotonic() >= deadline:
                break
            stop.wait(0.1 if deadline is None else max(0.0, min(0.1, deadline - time.monotonic())))
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)
        emu.close()
    return 0


# --------------------------------------------------------------------------------------------------
# Benchmark


def wire_limited_rate_hz(request_bytes: float, reply_bytes: float, baud: int, t_proc_s: float) -> float:
    """Polls per second allowed by the link: 1 / (10*(request+reply)/baud + t_proc)."""
    return 1.0 / (10.0 * (request_bytes + reply_bytes) / baud + t_proc_s)


def bench_geocom_rate(baud: int = 19200, seconds: float = 5.0, profile: str = "tcrp1201",
                      verbose: bool = True) -> dict:
    """Track the emulator on a pty for `seconds`; achieved rates vs the wire limit, and latency.

    wire_limited_hz = 1 / (10*(mean GetCoordinate request + reply bytes)/baud + t_proc_meas):
    the back-to-back poll rate the link allows. poll_fraction = achieved polls / wire_limited_hz.
    position_fraction = new epochs per second / min(wire_limited_hz, 1/T_edm).
    latency: true distance epoch (emulator) -> reply fully received, p50/p99; time_map_error:
    mapped t_meas minus the true epoch.
    """
    from .geocom import GeoComSetup, GeoComTotalStation

    cfg = EmulatorConfig().scaled(0.05)
    emu, path = serve_on_pty(profile, baud, circle_path(), cfg)
    drv = GeoComTotalStation(path, baud, GeoComSetup(station=(0.0, 0.0, 0.0, 0.0)))
    try:
        drv.start(time.monotonic())
        t_end = time.monotonic() + seconds
        n = 0
        while time.monotonic() < t_end:
            n += len(drv.poll(time.monotonic()))
            time.sleep(0.02)
        n += len(drv.poll(time.monotonic()))
        st = drv.stats_dict()
        log_rows = list(drv.delivery_log)
    finally:
        drv.stop()
        emu.close()
    wire = wire_limited_rate_hz(st["mean_coord_request_bytes"], st["mean_coord_reply_bytes"], baud,
                                cfg.t_proc_meas_s)
    epoch_limit = min(wire, 1.0 / emu.t_edm_s)
    lat, err = [], []
    for ms, t_meas, t_rx in log_rows[1:]:
        t_true = emu.clock_time(emu.time_of_systime(ms))
        lat.append(t_rx - t_true)
        err.append(t_meas - t_true)

    def pct(xs, q):
        if not xs:
            return math.nan
        s = sorted(xs)
        return s[min(len(s) - 1, int(q * (len(s) - 1) + 0.5))]

    out = {
        "baud": baud, "seconds": st["tracking_s"], "polls": st["coord_replies"], "positions": n,
        "poll_rate_hz": st["poll_rate_hz"], "position_rate_hz": st["position_rate_hz"],
        "wire_limited_hz": wire, "poll_fraction": st["poll_rate_hz"] / wire,
        "epoch_limited_hz": epoch_limit, "position_fraction": st["position_rate_hz"] / epoch_limit,
        "request_bytes": st["mean_coord_request_bytes"], "reply_bytes": st["mean_coord_reply_bytes"],
        "latency_p50_s": pct(lat, 0.5), "latency_p99_s": pct(lat, 0.99),
        "time_map_error_p50_s": pct(err, 0.5), "time_map_error_p99_s": pct(err, 0.99),
        "timeouts": st["timeouts"], "duplicates": st["duplicates"],
    }
    if verbose:
        print(f"GeoCOM bench {profile} @ {baud} baud, {out['seconds']:.1f} s: "
              f"polls {out['poll_rate_hz']:.2f}/s of wire-limited {wire:.2f}/s "
              f"(fraction {out['poll_fraction']:.3f}; request {out['request_bytes']:.1f} B + reply "
              f"{out['reply_bytes']:.1f} B + t_proc {cfg.t_proc_meas_s * 1000:.0f} ms); positions "
              f"{out['position_rate_hz']:.2f}/s of {epoch_limit:.2f}/s "
              f"(fraction {out['position_fraction']:.3f}); latency epoch->available p50 "
              f"{out['latency_p50_s'] * 1000:.1f} ms p99 {out['latency_p99_s'] * 1000:.1f} ms; "
              f"time-map error p50 {out['time_map_error_p50_s'] * 1000:.1f} ms "
              f"p99 {out['time_map_error_p99_s'] * 1000:.1f} ms")
    return out


if __name__ == "__main__":  # python -m drivers.geocom_emulator [baud] [seconds]
    b = int(sys.argv[1]) if len(sys.argv) > 1 else 19200
    s = float(sys.argv[2]) if len(sys.argv) > 2 else 5.0
    bench_geocom_rate(b, s)
