"""The emulated GeoCOM instrument's server: requests read from a byte link, answered by the RPC
handlers on the instrument model, with wire time, a request queue and fault injection.

`GeoComEmulator` answers like a TCRP1201 / TS30 would (docs/geocom.md, "The emulator"): the
station setup RPCs set the model's state, ATR/LOCK and EDM RPCs drive its lock model, the
measurement RPCs follow the instrument's return-code rules. Wire time (10 bits per byte at the
configured baud) is simulated even on a pty; 8 requests wait in a FIFO, more are lost; a line
`c` aborts a running FineAdjust / Search. `serve_on_pty` / `serve_on_fds` / `serve_on_socket`
put it on a byte link (drivers.emulator_link).

Longer than 600 lines: one handler per RPC the driver sends, each short, kept in one table.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from ..emulator_link import FdLink, PtyLink
from ..geocom.protocol import (
    GRC_ABORT,
    GRC_ATA_NO_TARGETS,
    GRC_AUT_NO_TARGET,
    GRC_AUT_NOT_ENABLED,
    GRC_COM_PROC_UNAVAIL,
    GRC_IVPARAM,
    GRC_NA,
    GRC_TMC_ACCURACY_GUARANTEE,
    GRC_TMC_ANGLE_OK,
    GRC_TMC_BUSY,
    GRC_TMC_DIST_ERROR,
    RPC,
    TERM,
    GeoByte,
    Request,
    decode_double,
    decode_long,
    format_reply,
    parse_request,
)
from ..prism_paths import PrismPath
from ..serial_lines import LineSplitter
from .model import PRISM_CONSTANTS_M, TWO_PI, EmulatorConfig, GeoComProfile, InstrumentModel


class _Abort(Exception):
    pass


@dataclass
class _Pending:
    raw: bytes
    t_s: float  # emulator time the terminator arrived


class GeoComEmulator(InstrumentModel):
    """The instrument side of GeoCOM on a byte link.

    profile, prism_at, config, clock: as InstrumentModel; baud: simulated wire speed.
    Attach a link (`attach(FdLink/PtyLink)`), then `start()`; `close()` when done.
    counters: requests, replies, dropped, queue_overflow, malformed, beeps, aborts, and
    fine_adjusts (FineAdjust RPCs that reached their abortable wait).
    """

    def __init__(self, profile: str | GeoComProfile = "tcrp1201", baud: int = 19200,
                 prism_at: PrismPath | None = None, config: EmulatorConfig | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(profile, prism_at, config, clock)
        self.baud = int(baud)
        self.precision = 15  # COM double precision
        self.link = None
        self._rx = LineSplitter()
        self._queue: deque[_Pending] = deque()
        self._cv = threading.Condition()
        self._abort = threading.Event()
        self._closing = False
        self._worker: threading.Thread | None = None
        self.history: deque[tuple[float, str, str]] = deque(maxlen=20000)  # (t, "RX"|"TX"|..., line)
        self.counters = {"requests": 0, "replies": 0, "dropped": 0, "queue_overflow": 0,
                         "malformed": 0, "beeps": 0, "aborts": 0, "fine_adjusts": 0}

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

    def start(self) -> GeoComEmulator:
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

    def replug(self) -> str:
        """Cable plugged in again after `unplug()`: a new pty, the instrument's state kept;
        returns the new slave path."""
        self.link.close()
        link = PtyLink()
        self.attach(link)
        link.start()
        return link.slave_path

    def send_garbage(self, data: bytes = b"\x00\xff@@ noise ##\r\n") -> None:
        self._write(data, note="garbage")

    def _write(self, data: bytes, note: str = "TX") -> None:
        self.history.append((self.now(), note, data.decode("ascii", errors="replace").rstrip("\r\n")))
        if self.link is not None:
            self.link.write(data)

    def _on_data(self, data: bytes) -> None:
        t = self.now()
        for line, _ in self._rx.feed(data, t):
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
                self._queue.append(_Pending(line + TERM, t))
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
            return_code, values = self._dispatch(req)
        except (ValueError, IndexError):
            return_code, values = GRC_IVPARAM, ()
        except _Abort:
            return_code, values = GRC_ABORT, ()
        t_done = self.now()
        t_base = t_ready if t_done - t_ready < 0.002 else t_done  # the RPC itself waited
        self._reply(format_reply(0, req.trid, return_code, values, self.precision), t_base)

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
            return_code, values = self._dispatch(req)
        except (ValueError, IndexError):
            return_code, values = GRC_IVPARAM, ()
        except _Abort:
            return_code, values = GRC_ABORT, ()
        return format_reply(0, req.trid, return_code, values, self.precision)

    # ---- the RPCs --------------------------------------------------------------------------------

    def _dispatch(self, req: Request) -> tuple[int, tuple]:
        params = req.params
        rpc = req.rpc
        if 9000 <= rpc < 10000 and not self.config.licence:
            return GRC_NA, ()
        handler = self._HANDLERS.get(rpc)
        if handler is None:
            return GRC_COM_PROC_UNAVAIL, ()
        nparams, fn = handler
        if len(params) != nparams and not (nparams == 0 and params == ("",)):
            return GRC_IVPARAM, ()
        return fn(self, params)

    def _h_null(self, params):
        return 0, ()

    def _h_set_precision(self, params):
        n = decode_long(params[0])
        if not 0 <= n <= 15:
            return GRC_IVPARAM, ()
        self.precision = n
        return 0, ()

    def _h_get_precision(self, params):
        return 0, (self.precision,)

    def _h_com_version(self, params):
        return 0, self.profile.geocom_version

    def _h_switch_on(self, params):
        return 5, ()  # already on

    def _h_instrument_no(self, params):
        return 0, (self.profile.serial_no,)

    def _h_instrument_name(self, params):
        return 0, (self.profile.instrument_name,)

    def _h_fw_version(self, params):
        return 0, self.profile.firmware

    def _h_device_config(self, params):
        return 0, (self.profile.device_class, self.profile.device_type)

    def _h_date_time(self, params):
        t = time.localtime()
        return 0, (t.tm_year, GeoByte(t.tm_mon), GeoByte(t.tm_mday), GeoByte(t.tm_hour),
                   GeoByte(t.tm_min), GeoByte(t.tm_sec))

    def _h_lock_status(self, params):
        self._advance()
        return 0, (self.status,)

    def _h_set_atr(self, params):
        on = decode_long(params[0]) != 0
        if on and self.lock_user:  # switching ATR on ends LOCK mode
            self.lock_user = False
            self._lose_lock()
        self.atr_user = on
        return 0, ()

    def _h_get_atr(self, params):
        return 0, (int(self.atr_user),)

    def _h_set_lock(self, params):
        on = decode_long(params[0]) != 0
        self._advance()
        self.lock_user = on
        if on:
            self.atr_user = True
        else:
            self._lose_lock()
            self.edm_running = False  # [emulator convention] tracking aborted stops the EDM too
        return 0, ()

    def _h_get_lock(self, params):
        return 0, (int(self.lock_user),)

    def _h_fine_adjust(self, params):
        # [emulator convention] the prism must be inside the window when the RPC starts; the
        # instrument then follows it and aims at its position when the RPC ends
        w_hz, w_v = decode_double(params[0]), decode_double(params[1])
        self._advance()
        t = self.now()
        hz, v, d = self._polar_true(t)
        found = self._in_window(hz, v, d, t, self.tel_hz, self.tel_v, w_hz / 2.0, w_v / 2.0)
        self._abort.clear()
        self.counters["fine_adjusts"] += 1  # counted once an abort can reach it
        self._sleep_until(t + self.config.t_fa_s, abortable=True)
        self._advance()
        t = self.now()
        hz, v, d = self._polar_true(t)
        if found and self._in_window(hz, v, d, t, hz, v, 0.0, 0.0):
            self.tel_hz, self.tel_v = hz, v
            self.fine_adjusted = True
            return 0, ()
        return GRC_AUT_NO_TARGET, ()

    def _h_search(self, params):
        a_hz, a_v = decode_double(params[0]), decode_double(params[1])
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

    def _h_lock_in(self, params):
        self._advance()
        if not self.lock_user:
            return GRC_AUT_NOT_ENABLED, ()
        if not self.fine_adjusted:
            return GRC_ATA_NO_TARGETS, ()
        if self.status != 1:
            self.status = 1
            self._tel_rate = (0.0, 0.0)
        return 0, ()

    def _h_set_incline(self, params):
        self.incline_switch = decode_long(params[0])
        return 0, ()

    def _h_get_incline(self, params):
        return 0, (self.incline_switch,)

    def _h_do_measure(self, params):
        cmd = decode_long(params[0])
        decode_long(params[1])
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

    def _h_set_edm_mode(self, params):
        mode = decode_long(params[0])
        if self.edm_running:
            return GRC_TMC_BUSY, ()
        if not 0 <= mode <= 14:
            return GRC_IVPARAM, ()
        self.edm_mode = mode
        return 0, ()

    def _h_get_edm_mode(self, params):
        return 0, (self.edm_mode,)

    def _h_set_station(self, params):
        vals = tuple(decode_double(x) for x in params)
        self._advance()
        if self.last is not None or self.edm_running:
            return GRC_TMC_BUSY, ()
        self.station = vals
        return 0, ()

    def _h_get_station(self, params):
        return 0, tuple(float(x) for x in self.station)

    def _h_set_orientation(self, params):
        hz = decode_double(params[0])
        self._advance()
        if self.last is not None:
            return GRC_TMC_BUSY, ()
        hz_raw, _ = self._current_raw_angles(self.now(), noise=False)
        self.hz_offset = (hz_raw - hz) % TWO_PI
        return 0, ()

    def _h_set_height(self, params):
        self.reflector_height = decode_double(params[0])
        return 0, ()

    def _h_get_height(self, params):
        return 0, (float(self.reflector_height),)

    def _h_set_prism_corr(self, params):
        self.prism_corr = decode_double(params[0])
        return 0, ()

    def _h_get_prism_corr(self, params):
        return 0, (float(self.prism_corr),)

    def _h_set_prism_type(self, params):
        t = decode_long(params[0])
        if t not in PRISM_CONSTANTS_M:
            return GRC_IVPARAM, ()
        self.prism_type, self.prism_corr = t, PRISM_CONSTANTS_M[t]
        return 0, ()

    def _h_get_prism_type(self, params):
        return 0, (self.prism_type,)

    def _h_beep(self, params):
        self.counters["beeps"] += 1
        return 0, ()

    def _h_get_angle5(self, params):
        mode = decode_long(params[0])
        self._incline_cost(mode)
        self._advance()
        hz, v = self._current_angles(self.now())
        return 0, (hz, v)

    def _h_get_coordinate(self, params):
        return_code, t = self._measure_common(params)
        hz, v = self._current_angles(t)
        cont_time = self.systime_ms(t)
        last = self.last
        if last is None:
            return return_code, (0.0, 0.0, 0.0, 0, 0.0, 0.0, 0.0, 0)
        e, n, h = last.enh
        ec, nc, hc = self._enh(hz, v, last.d_m)
        return return_code, (e, n, h, last.systime_ms, ec, nc, hc, cont_time)

    def _h_get_simple_mea(self, params):
        return_code, t = self._measure_common(params)
        hz, v = self._current_angles(t)
        d = self.last.d_m if self.last is not None else 0.0
        return return_code, (hz, v, d)

    def _h_get_full_meas(self, params):
        return_code, t = self._measure_common(params)
        hz, v = self._current_angles(t)
        last = self.last
        no_dist = last is None or return_code in (GRC_TMC_ANGLE_OK, GRC_TMC_DIST_ERROR)
        d = 0.0 if no_dist else last.d_m
        dist_time = float(last.systime_ms) if last is not None else 0.0
        cross, length = self._gauss(1e-6), self._gauss(1e-6)
        return return_code, (hz, v, float(self.sigma_ang), cross, length, 1e-5, d, dist_time)

    def _measure_common(self, params) -> tuple[int, float]:
        """Wait logic and return-code rules shared by GetCoordinate / GetSimpleMea / GetFullMeas;
        returns (return code, emulator time of the measurement)."""
        wait_s = max(0, decode_long(params[0])) / 1000.0
        mode = decode_long(params[1])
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


# --------------------------------------------------------------------------------------------------
# Serving


def serve_on_pty(profile: str | GeoComProfile = "tcrp1201", baud: int = 19200,
                 prism_at: PrismPath | None = None, config: EmulatorConfig | None = None,
                 clock: Callable[[], float] = time.monotonic) -> tuple[GeoComEmulator, str]:
    """Start an emulator on a new pty pair; returns (emulator, slave path for the driver)."""
    emu = GeoComEmulator(profile, baud, prism_at, config, clock)
    link = PtyLink()
    emu.attach(link)
    emu.start()
    return emu, link.slave_path


def serve_on_fds(read_fd: int, write_fd: int, profile: str | GeoComProfile = "tcrp1201",
                 baud: int = 19200, prism_at=None, config: EmulatorConfig | None = None,
                 keep: object = None) -> GeoComEmulator:
    """Serve on a pair of file descriptors (or one socket's fileno twice, with `keep=sock`)."""
    emu = GeoComEmulator(profile, baud, prism_at, config)
    emu.attach(FdLink(read_fd, write_fd, keep=keep))
    emu.start()
    return emu


def serve_on_socket(sock, **kwargs) -> GeoComEmulator:
    """Serve on a connected socket (e.g. one end of socket.socketpair(), or an accepted client)."""
    return serve_on_fds(sock.fileno(), sock.fileno(), keep=sock, **kwargs)
