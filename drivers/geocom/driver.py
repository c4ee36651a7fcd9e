"""The GeoCOM tracking driver for Leica TPS1200 / TS30 total stations: station setup, prism
acquisition and recovery, the coordinate polling loop, and the shutdown sequence.

`GeoComTotalStation` is a `core.interfaces.PositionSource`. One sequencing thread sends the
requests (one outstanding at a time); the port's `ReaderThread` (drivers.serial_lines) hands it
the replies and writes the raw log. What it sends and why: docs/geocom.md. One idea at some
length: the tracking sequence and its failure handling, which read best in one place.

Longer than 600 lines: that one sequence, with every failure it recovers from.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

from core.interfaces import Identity, InstrumentError, LockState, Measurement

from ..serial_lines import LineReader, PortLost, RawLog, ReaderThread, open_serial
from .clock_map import InstrumentClockMap
from .protocol import (
    EDM_CONT_FAST,
    EDM_SINGLE_STANDARD,
    GRC_AUT_NOT_ENABLED,
    GRC_COM_TIMEDOUT,
    GRC_NA,
    GRC_TMC_BUSY,
    MOT_LOCKED_IN,
    MOT_LOCKED_OUT,
    MOT_PREDICTION,
    PRISM_360,
    RPC,
    TERM,
    TMC_AUTO_INC,
    TMC_CLEAR,
    TMC_DEF_DIST,
    Reply,
    Result,
    build_request,
    classify,
    decode_double,
    decode_long,
    decode_string,
    parse_reply,
    return_code_name,
)

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------------------
# Driver configuration


@dataclass(frozen=True)
class GeoComSetup:
    """Station setup and tracking parameters sent to the instrument (None = leave the instrument's).

    station: (E0, N0, H0, instrument height) in metres; orientation_rad: the Hz the telescope
    currently points at (backsight), radians clockwise from grid north.
    """

    station: tuple[float, float, float, float] | None = None
    orientation_rad: float | None = None
    prism_type: int | None = PRISM_360
    prism_corr_m: float | None = None  # used instead of prism_type when given
    reflector_height_m: float | None = None
    edm_mode: int = EDM_CONT_FAST
    double_precision: int = 6
    search_at_start: bool = False
    search_window_rad: float = 0.2
    search_window_max_rad: float = 1.6
    search_growth: float = 2.0
    fine_adjust_window_rad: float = 0.05
    wait_time_ms: int = 100
    lost_lock_after_s: float = 0.5
    lock_status_every_s: float = 1.0
    lock_wait_s: float = 2.0
    failures_before_search: int = 3
    acquire_timeout_s: float = 30.0
    silent_error_s: float = 3.0
    timeout_scale: float = 1.0
    timeouts_s: dict = field(default_factory=dict)  # {rpc: seconds} overrides, before scaling
    reply_delay_s: float = 0.0  # known angle-epoch -> reply-start delay, subtracted in the mapping


def default_timeout_s(rpc: int, params: Sequence = ()) -> float:
    """Per-RPC reply timeout before `timeout_scale` (docs/geocom.md, "Timeouts")."""
    if rpc in (RPC.TMC_GetCoordinate, RPC.TMC_GetSimpleMea, RPC.TMC_GetFullMeas):
        wait_ms = params[0] if params else 0
        return float(wait_ms) / 1000.0 + 1.0
    if rpc == RPC.AUT_FineAdjust:
        return 7.0
    if rpc in (RPC.AUT_Search, RPC.AUT_PS_SearchWindow):
        return 30.0
    if rpc == RPC.AUT_LockIn:
        return 3.0
    return 1.0


# --------------------------------------------------------------------------------------------------
# The driver


class _Stopped(Exception):
    pass


class _PortGone(Exception):
    pass


@dataclass
class DriverStats:
    requests: int = 0
    replies: int = 0
    timeouts: int = 0
    late_replies: int = 0
    garbage_lines: int = 0
    coord_replies: int = 0
    coord_valid: int = 0
    duplicates: int = 0
    measurements: int = 0
    lock_losses: int = 0
    recoveries: int = 0
    coord_tx_bytes: int = 0
    coord_rx_bytes: int = 0
    t_track_start_s: float | None = None
    t_last_s: float | None = None

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        span = (self.t_last_s - self.t_track_start_s) if self.t_track_start_s is not None \
            and self.t_last_s is not None else 0.0
        d["tracking_s"] = span
        d["position_rate_hz"] = self.measurements / span if span > 0 else 0.0
        d["poll_rate_hz"] = self.coord_replies / span if span > 0 else 0.0
        d["mean_coord_request_bytes"] = (self.coord_tx_bytes / self.coord_replies
                                         if self.coord_replies else 0.0)
        d["mean_coord_reply_bytes"] = (self.coord_rx_bytes / self.coord_replies
                                       if self.coord_replies else 0.0)
        return d


class GeoComTotalStation(LineReader):
    """A Leica TPS1200/TS30 tracking a prism over GeoCOM; a `core.interfaces.PositionSource`.

    port: any pyserial URL (`/dev/ttyUSB0`, a pty path, `socket://host:port`, `spy://...`).
    clock: the caller's control clock (seconds); measurement times are mapped onto it.
    raw_log_path: if given, every TX/RX line is appended in the format of drivers.serial_lines.
    transport: an already open pyserial-like object (tests); `port` is then only a label.

    Failure policy: lock loss (MOT status 0, or no new CoordTime for `lost_lock_after_s`) and a
    silent instrument show as `lock_state() == LOST` at once; `poll()` raises InstrumentError when
    the port vanished, or when nothing answered for `silent_error_s`.
    """

    kind = "geocom"

    def __init__(self, port: str, baud: int = 19200, setup: GeoComSetup | None = None,
                 raw_log_path: str | None = None, clock: Callable[[], float] = time.monotonic,
                 transport=None, read_timeout_s: float = 0.02) -> None:
        self.port = port
        self.baud = int(baud)
        self.setup = setup or GeoComSetup()
        self.raw_log_path = raw_log_path
        self._clock = clock
        self._transport = transport
        self._read_timeout_s = read_timeout_s
        self._ser = transport  # tests may call exchange() on a given transport without the thread
        self._lines: ReaderThread | None = None
        self._raw_log: RawLog | None = None
        self._trid = 0
        # the one outstanding request and its reply, handed over by the reader thread
        self._reply_cv = threading.Condition()
        self._waiting_trid: int | None = None
        self._reply: tuple[Reply, float, int] | None = None  # (reply, t_rx, bytes on the wire)
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._opened = threading.Event()
        self._start_req = threading.Event()
        self._acquired = threading.Event()
        self._stop_req = threading.Event()
        self._done = threading.Event()
        self._out: deque[Measurement] = deque()
        self._events: deque[tuple[float, str, str]] = deque()
        self._error: InstrumentError | None = None
        self._lock_state = LockState.UNKNOWN
        self._identity: Identity | None = None
        self._clock_map = InstrumentClockMap(reply_delay_s=self.setup.reply_delay_s)
        self._last_coord_time: int | None = None
        self._last_reply_mono = time.monotonic()
        self._setup_done = False
        self.stats = DriverStats()
        self.delivery_log: deque[tuple[int, float, float]] = deque(maxlen=20000)
        self.last_return_code: int | None = None

    # ---- PositionSource ------------------------------------------------------------------------

    def open(self) -> None:
        """Open the port and identify the instrument (blocks until done). Idempotent."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"geocom-io {self.port}",
                                            daemon=True)
            self._thread.start()
        while not (self._opened.is_set() or self._done.is_set()):
            self._opened.wait(0.05)
        self._raise_if_failed(before_data=True)

    def identity(self) -> dict:
        self.open()
        return self._identity.as_dict()

    def start(self, now_s: float | None = None) -> None:
        """Set up the station, acquire the prism and start the polling loop.

        Blocks until the prism is locked; raises InstrumentError (and releases the port) if that
        does not happen within `setup.acquire_timeout_s`.
        """
        self.open()
        self._start_req.set()
        deadline = time.monotonic() + self.setup.acquire_timeout_s
        while not self._acquired.is_set() and not self._done.is_set():
            if time.monotonic() > deadline:
                last = (f" (last reply {return_code_name(self.last_return_code)})"
                        if self.last_return_code is not None else "")
                self.stop()
                raise InstrumentError(
                    f"total station on {self.port}: no lock on the prism within "
                    f"{self.setup.acquire_timeout_s:g} s{last}; point the telescope at the prism, "
                    "check it is in ATR range and line of sight, or enable the search")
            self._acquired.wait(0.05)
        self._raise_if_failed(before_data=True)

    def poll(self, now_s: float | None = None) -> list[Measurement]:
        """New positions; raises the driver's error (PortLost for a failed port) once it failed,
        before the lock state (LOST by then) could be read as a lost prism."""
        self._raise_if_failed()
        with self._lock:
            out = list(self._out)
            self._out.clear()
        return out

    def lock_state(self) -> str:
        return self._lock_state

    def next_arrival_hint(self, now_s: float) -> float | None:
        return None

    def stop(self) -> None:
        """Lock off, EDM single, clear; close the port. Safe to call twice or after the port died."""
        self._stop_req.set()
        with self._reply_cv:
            self._reply_cv.notify_all()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=10.0)
        self._close_port()

    # ---- extras ----------------------------------------------------------------------------------

    def pop_events(self) -> list[tuple[float, str, str]]:
        """(t_s, kind, message) events since the last call: lock_lost, lock_recovered, info."""
        with self._lock:
            ev = list(self._events)
            self._events.clear()
        return ev

    def stats_dict(self) -> dict:
        return self.stats.as_dict()

    @property
    def error(self) -> InstrumentError | None:
        return self._error

    # ---- internals: thread-safe state --------------------------------------------------------------

    def _raise_if_failed(self, before_data: bool = False) -> None:
        if self._error is not None:
            raise self._error
        if before_data and self._done.is_set() and not self._stop_req.is_set():
            raise InstrumentError(f"total station on {self.port}: driver thread ended unexpectedly")

    def _event(self, kind: str, message: str) -> None:
        log.info("%s: %s", self.port, message)
        with self._lock:
            self._events.append((self._clock(), kind, message))
        self._log_event(message)

    def _set_lock_state(self, state: str) -> None:
        self._lock_state = state

    # ---- internals: port and lines ----------------------------------------------------------------

    def _open_port(self) -> None:
        if self.raw_log_path:
            self._raw_log = RawLog(self.raw_log_path, self._clock)
        if self._transport is not None:
            self._ser = self._transport
        else:
            self._ser = open_serial(
                self.port, self.baud, self._read_timeout_s, "total-station", write_timeout_s=2.0,
                hint="; check the device name (--port), that the cable/adapter is plugged in and "
                     "no other program uses it")
        try:
            self._ser.reset_input_buffer()
        except Exception:  # noqa: BLE001 - some URL handlers do not support it
            pass
        self._start_lines()

    def _start_lines(self) -> ReaderThread:
        if self._lines is None:
            if self._ser is None:
                raise _PortGone(f"total-station port {self.port} is closed")
            self._lines = ReaderThread(self._ser, self, self._clock, raw_log=self._raw_log,
                                       what="total-station", url=self.port).start()
        return self._lines

    def _close_port(self) -> None:
        with self._lock:
            lines, self._lines = self._lines, None
            ser, self._ser = self._ser, None
            raw, self._raw_log = self._raw_log, None
        if lines is not None:
            lines.close()
        elif ser is not None:
            try:
                ser.close()
            except Exception:  # noqa: BLE001 - closing a vanished port may fail; nothing to do
                pass
        if raw is not None:
            raw.close()

    def _log_event(self, text: str) -> None:
        if self._raw_log is not None:
            self._raw_log.write("EV", text)

    def _write(self, data: bytes) -> None:
        try:
            self._start_lines().write(data)
        except PortLost as exc:  # its text says which port and what happened
            raise _PortGone(str(exc)) from exc

    def handle_line(self, line: bytes, t_rx_s: float) -> str | None:
        """Reader thread: hand the reply to the outstanding request, or say why it is discarded."""
        note = None
        start = line.rfind(b"%R1P")
        if start > 0:
            self.stats.garbage_lines += 1
            note = f"garbage before the reply discarded: {line[:start]!r}"
            line = line[start:]
        reply = parse_reply(line)
        if reply is None:
            if line:
                self.stats.garbage_lines += 1
                return "discarded: unparsable"
            return None
        with self._reply_cv:
            if reply.trid != self._waiting_trid:
                self.stats.late_replies += 1
                return f"discarded: TrId {reply.trid} != {self._waiting_trid}"
            self._waiting_trid = None
            self._reply = (reply, t_rx_s, len(line) + len(TERM))
            self._reply_cv.notify_all()
        return note

    def connection_lost(self, exc: Exception) -> None:
        with self._reply_cv:
            self._reply_cv.notify_all()

    _in_shutdown = False

    def _next_trid(self) -> int:
        self._trid = self._trid + 1 if self._trid < 32767 else 1
        return self._trid

    def exchange(self, rpc: int, params: Sequence = (), timeout_s: float | None = None) -> Reply:
        """One request and its reply (a synthetic GRC_COM_TIMEDOUT reply when none came in time).
        Only the sequencing thread may call this once the driver runs."""
        trid = self._next_trid()
        frame = build_request(rpc, trid, params)
        if timeout_s is None:
            timeout_s = self.setup.timeouts_s.get(int(rpc), default_timeout_s(rpc, params))
            timeout_s *= self.setup.timeout_scale
        with self._reply_cv:
            self._waiting_trid, self._reply = trid, None
        self._write(frame)
        self.stats.requests += 1
        deadline = time.monotonic() + timeout_s
        with self._reply_cv:
            while self._reply is None:
                lines = self._lines
                if lines is None or lines.error is not None:
                    self._waiting_trid = None
                    raise _PortGone(lines.failure() if lines is not None
                                    else f"total-station port {self.port} is closed")
                if self._stop_req.is_set() and not self._in_shutdown:
                    # a reply already on the wire is still taken: one more read timeout
                    deadline = min(deadline, time.monotonic() + 2 * self._read_timeout_s)
                    if time.monotonic() >= deadline:
                        self._waiting_trid = None
                        raise _Stopped()
                left = deadline - time.monotonic()
                if left <= 0:
                    self._waiting_trid = None
                    break
                self._reply_cv.wait(min(left, 0.05))
            got, self._reply = self._reply, None
        if got is None:
            self.stats.timeouts += 1
            self._log_event(f"timeout after {timeout_s:.3f} s waiting for TrId {trid}")
            t = self._clock()
            return Reply(com_return_code=GRC_COM_TIMEDOUT, trid=trid, return_code=0,
                         synthetic=True, t_rx_s=t, t_rx_corr_s=t)
        reply, t_rx, n_bytes = got
        if self._lines is not None:
            self._lines.settle()
        self.stats.replies += 1
        self._last_reply_mono = time.monotonic()
        self.last_return_code = reply.code
        t_corr = t_rx - 10.0 * n_bytes / self.baud  # the reply's first byte, 8N1
        if rpc == RPC.TMC_GetCoordinate:
            self.stats.coord_tx_bytes += len(frame)
            self.stats.coord_rx_bytes += n_bytes
        return Reply(reply.com_return_code, reply.trid, reply.return_code, reply.values, reply.line,
                     t_rx, t_corr)

    # ---- internals: the sequencing thread --------------------------------------------------------------

    def _run(self) -> None:
        try:
            self._open_port()
            self._identify()
            self._opened.set()
            while not self._start_req.wait(0.05):
                if self._stop_req.is_set():
                    raise _Stopped()
            self._configure()
            self._track()
        except _Stopped:
            pass
        except _PortGone as exc:
            self._fail(PortLost(f"{exc}; check the cable / USB adapter and the instrument "
                                "power"))
        except InstrumentError as exc:
            self._fail(exc)
        except Exception as exc:  # noqa: BLE001 - never die silently in the I/O thread
            log.exception("GeoCOM I/O thread failed")
            self._fail(InstrumentError(f"total station on {self.port}: driver error: {exc!r}"))
        finally:
            if self._error is None and self._setup_done:
                self._shutdown()
            self._close_port()
            self._set_lock_state(LockState.LOST if self._error else self._lock_state)
            self._done.set()

    def _fail(self, exc: InstrumentError) -> None:
        self._error = exc
        self._set_lock_state(LockState.LOST)
        self._log_event(f"fatal: {exc}")

    def _call(self, rpc: int, params: Sequence = (), what: str | None = None,
              ok_codes: Iterable[int] = (0,)) -> Reply:
        """Exchange and raise InstrumentError unless the code is in ok_codes (setup steps)."""
        r = self.exchange(rpc, params)
        if r.code not in tuple(ok_codes):
            name = what or RPC(rpc).name
            hint = ""
            if r.code == GRC_COM_TIMEDOUT:
                hint = (f"; no reply: check cable, power, baud rate ({self.baud}) and that GeoCOM mode "
                        "is on (CONFIGURE > Interfaces > GeoCOM Mode)")
            elif r.code == GRC_NA:
                hint = "; the GeoCOM robotics licence is missing on the instrument"
            raise InstrumentError(f"total station on {self.port}: {name} failed: {r.describe()}{hint}")
        return r

    def _identify(self) -> None:
        self._write(b"\n")
        r = self.exchange(RPC.COM_NullProc)
        if r.code == GRC_COM_TIMEDOUT:  # the first line may have been eaten by wake-up noise
            r = self.exchange(RPC.COM_NullProc)
        if r.code != 0:
            self._call(RPC.COM_NullProc, what="COM_NullProc (link check)")
        gv = self._call(RPC.COM_GetSWVersion).values
        name = decode_string(self._call(RPC.CSV_GetInstrumentName).values[0])
        serial_no = decode_long(self._call(RPC.CSV_GetInstrumentNo).values[0])
        fw = self._call(RPC.CSV_GetSWVersion).values
        self._call(RPC.COM_SetDoublePrecision, (int(self.setup.double_precision),))
        self._identity = Identity(
            kind=self.kind, name=name, serial=str(serial_no),
            firmware=".".join(str(decode_long(v)) for v in fw), port=self.port,
            extra={"geocom_version": ".".join(str(decode_long(v)) for v in gv), "baud": self.baud})

    def _configure(self) -> None:
        s = self.setup
        self._setup_done = True
        self._call(RPC.TMC_DoMeasure, (TMC_CLEAR, TMC_AUTO_INC), "TMC_DoMeasure(CLEAR)")
        if s.station is not None:
            self._call(RPC.TMC_SetStation, tuple(float(v) for v in s.station))
        if s.orientation_rad is not None:
            self._call(RPC.TMC_SetOrientation, (float(s.orientation_rad),))
        if s.prism_corr_m is not None:
            self._call(RPC.TMC_SetPrismCorr, (float(s.prism_corr_m),))
        elif s.prism_type is not None:
            self._call(RPC.BAP_SetPrismType, (int(s.prism_type),))
        if s.reflector_height_m is not None:
            self._call(RPC.TMC_SetHeight, (float(s.reflector_height_m),))
        self._call(RPC.TMC_SetEdmMode, (int(s.edm_mode),))
        self._call(RPC.AUS_SetUserAtrState, (1,))
        self._call(RPC.AUS_SetUserLockState, (1,))

    def _check_stop(self) -> None:
        if self._stop_req.is_set():
            raise _Stopped()

    def _check_silent(self) -> None:
        silent = time.monotonic() - self._last_reply_mono
        if silent > self.setup.silent_error_s:
            raise InstrumentError(
                f"total station on {self.port} stopped answering ({silent:.1f} s without a reply); "
                "check the cable, the instrument power/battery and that GeoCOM mode is still on")

    def _lock_in(self, first: bool, window_rad: float | None) -> bool:
        """One acquisition attempt: [Search] -> FineAdjust -> LockIn -> DoMeasure -> status 1."""
        s = self.setup
        if window_rad is not None:
            r = self.exchange(RPC.AUT_Search, (float(window_rad), float(window_rad), 0))
            self._check_fatal_code(r)
            if r.code != 0:
                return False
            self._check_stop()
        w = float(s.fine_adjust_window_rad)
        r = self.exchange(RPC.AUT_FineAdjust, (w, w, 0))
        self._check_fatal_code(r)
        if r.code != 0:
            return False
        self._check_stop()
        r = self.exchange(RPC.AUT_LockIn)
        if r.code == GRC_AUT_NOT_ENABLED:
            self._call(RPC.AUS_SetUserLockState, (1,))
            r = self.exchange(RPC.AUT_LockIn)
        self._check_fatal_code(r)
        if r.code != 0:
            return False
        r = self.exchange(RPC.TMC_DoMeasure, (TMC_DEF_DIST, TMC_AUTO_INC))
        if r.code not in (0, GRC_TMC_BUSY):
            return False
        deadline = time.monotonic() + s.lock_wait_s
        while True:
            status = self._read_lock_status()
            if status == MOT_LOCKED_IN:
                return True
            if time.monotonic() > deadline:
                return False
            self._check_stop()

    def _check_fatal_code(self, r: Reply) -> None:
        if r.code == GRC_NA:
            raise InstrumentError(f"total station on {self.port}: ATR/LOCK not available "
                                  f"({r.describe()}): the GeoCOM robotics licence is missing")
        if r.code == GRC_COM_TIMEDOUT:
            self._check_silent()

    def _read_lock_status(self) -> int | None:
        r = self.exchange(RPC.MOT_ReadLockStatus)
        self._last_status_mono = time.monotonic()
        if r.code == GRC_COM_TIMEDOUT:
            self._check_silent()
        if r.code != 0 or not r.values:
            return None
        try:
            return decode_long(r.values[0])
        except ValueError:
            return None

    _last_status_mono = 0.0

    def _acquire(self, first: bool) -> None:
        """Loop until locked (FineAdjust; after N failures Search with a growing window)."""
        s = self.setup
        failures = 0
        window = s.search_window_rad
        t_lost = time.monotonic()
        while True:
            self._check_stop()
            status = None if first else self._read_lock_status()
            if status == MOT_LOCKED_IN:
                # still (or again) locked: restart the distance measurement and carry on
                self.exchange(RPC.TMC_DoMeasure, (TMC_DEF_DIST, TMC_AUTO_INC))
                ok = True
            else:
                use_search = (first and s.search_at_start and failures == 0) or \
                    failures >= s.failures_before_search
                ok = self._lock_in(first, window if use_search else None)
                if not ok and use_search:
                    window = min(window * s.search_growth, s.search_window_max_rad)
            if ok:
                self._last_new_coord_mono = time.monotonic()
                if first:
                    self._event("info", "prism locked")
                else:
                    self.stats.recoveries += 1
                    self._event("lock_recovered",
                                f"lock recovered after {time.monotonic() - t_lost:.1f} s")
                self._set_lock_state(LockState.LOCKED)
                return
            failures += 1
            self._check_silent()

    _last_new_coord_mono = 0.0

    def _track(self) -> None:
        s = self.setup
        self._acquire(first=True)
        self._acquired.set()
        self.stats.t_track_start_s = self._clock()
        self._last_status_mono = time.monotonic()
        self._last_new_coord_mono = time.monotonic()
        while True:
            self._check_stop()
            r = self.exchange(RPC.TMC_GetCoordinate, (int(s.wait_time_ms), TMC_AUTO_INC))
            now = time.monotonic()
            self.stats.t_last_s = self._clock()
            lost_reason = None
            if r.synthetic:
                self._check_silent()
            else:
                self.stats.coord_replies += 1
                self._handle_coordinate(r)
                res = classify(r.com_return_code, r.return_code)
                if res in (Result.ANGLES_ONLY, Result.NO_TARGET) or \
                        now - self._last_status_mono >= s.lock_status_every_s:
                    status = self._read_lock_status()
                    if status == MOT_LOCKED_OUT:
                        lost_reason = "lock status 0 (LOCKED_OUT)"
                    elif status == MOT_PREDICTION:
                        self._set_lock_state(LockState.PREDICTION)
                    elif status == MOT_LOCKED_IN and res == Result.VALID:
                        self._set_lock_state(LockState.LOCKED)
            quiet = time.monotonic() - self._last_new_coord_mono
            if lost_reason is None and quiet > s.lost_lock_after_s:
                lost_reason = f"no new distance for {quiet:.2f} s"
            if lost_reason is not None:
                self.stats.lock_losses += 1
                self._set_lock_state(LockState.LOST)
                self._event("lock_lost", f"lock lost: {lost_reason}")
                self.exchange(RPC.BMM_BeepAlarm)
                self._acquire(first=False)

    def _handle_coordinate(self, r: Reply) -> None:
        try:
            e, n, h = (decode_double(v) for v in r.values[0:3])
            coord_time = decode_long(r.values[3])
            cont_time = decode_long(r.values[7])
        except (ValueError, IndexError):
            self.stats.garbage_lines += 1
            self._log_event(f"discarded: bad TMC_GetCoordinate values in {r.line}")
            return
        res = classify(r.com_return_code, r.return_code)
        if cont_time != 0 and res in (Result.VALID, Result.ANGLES_ONLY):
            self._clock_map.add(cont_time, r.t_rx_corr_s)
        if res != Result.VALID:
            return
        self.stats.coord_valid += 1
        if coord_time == self._last_coord_time:
            self.stats.duplicates += 1
            return
        self._last_coord_time = coord_time
        self._last_new_coord_mono = time.monotonic()
        if self._lock_state != LockState.LOCKED:
            self._set_lock_state(LockState.LOCKED)
        t_meas = self._clock_map.map(coord_time)
        m = Measurement(t_meas_s=t_meas, t_arrival_s=r.t_rx_corr_s, e_m=e, n_m=n, h_m=h,
                        instrument_time_ms=float(self._clock_map.unwrap(coord_time)), rc=r.return_code,
                        source=f"geocom:{self.port}")
        self.stats.measurements += 1
        self.delivery_log.append((coord_time, t_meas, r.t_rx_s))
        with self._lock:
            self._out.append(m)

    def _shutdown(self) -> None:
        """Shutdown: lock off -> EDM single standard -> clear. Errors are only logged."""
        self._in_shutdown = True
        scale = min(self.setup.timeout_scale, 1.0)
        try:
            for rpc, params in ((RPC.AUS_SetUserLockState, (0,)),
                                (RPC.TMC_SetEdmMode, (EDM_SINGLE_STANDARD,)),
                                (RPC.TMC_DoMeasure, (TMC_CLEAR, TMC_AUTO_INC))):
                r = self.exchange(rpc, params, timeout_s=1.0 * scale)
                if r.code != 0:
                    log.warning("%s: shutdown %s: %s", self.port, RPC(rpc).name, r.describe())
        except _PortGone:
            pass
        self._set_lock_state(LockState.LOST if self._lock_state != LockState.UNKNOWN
                             else LockState.UNKNOWN)
