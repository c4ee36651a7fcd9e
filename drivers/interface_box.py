"""The remote-control interface box: frame codec (pure functions) and the PC-side driver
`InterfaceBox` (a `core.interfaces.TrackCommandSink`).

The protocol is specified in docs/rc-box-protocol.md: ASCII lines `$BODY*CS\\r\\n`, CS = XOR of the
BODY bytes as two hex digits; `$SET,seq,u_l,u_r` answered by `$ACK,seq,u_l,u_r,flags`.
Voltages in volts, speeds in m/s, times in seconds on the caller's clock.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from core.config import VoltageConfig, VoltageMap
from core.interfaces import DozerError, Identity, InstrumentError, TrackCommand

from .serial_lines import LineReader, PortLost, RawLog, ReaderThread, device_gone, open_serial

log = logging.getLogger(__name__)

DEFAULT_BAUD = 115200
MAX_LINE_BYTES = 80
SEQ_MODULUS = 65536

FLAG_CLAMP_L = 0x01
FLAG_CLAMP_R = 0x02
FLAG_WATCHDOG = 0x04
FLAG_STANDSTILL = 0x08

NAK_CHECKSUM = 1
NAK_SYNTAX = 2
NAK_UNKNOWN = 3
NAK_RANGE = 4
NAK_OVERFLOW = 5


# ----------------------------------------------------------------------------------------------
# Codec


class FrameError(ValueError):
    """A line that is not a valid frame. `code` is the NAK code the box answers it with; `seq` the
    sequence number if it could still be read (else None)."""

    def __init__(self, message: str, code: int, seq: int | None = None) -> None:
        super().__init__(message)
        self.code = code
        self.seq = seq


@dataclass(frozen=True)
class Frame:
    name: str
    fields: tuple[str, ...]


@dataclass(frozen=True)
class Ack:
    seq: int
    u_left_v: float
    u_right_v: float
    flags: int


@dataclass(frozen=True)
class Nak:
    seq: int | None
    code: int
    text: str


@dataclass(frozen=True)
class IdReply:
    seq: int
    name: str
    firmware: str
    serial: str
    u_min_v: float
    u_max_v: float
    watchdog_ms: int
    standstill_left_v: float
    standstill_right_v: float


@dataclass(frozen=True)
class WdgReply:
    seq: int
    watchdog_ms: int


@dataclass(frozen=True)
class NeuReply:
    seq: int
    standstill_left_v: float
    standstill_right_v: float


Reply = Ack | Nak | IdReply | WdgReply | NeuReply


def checksum(body: str | bytes) -> str:
    """XOR of the bytes of `body` (the text between `$` and `*`), as two upper-case hex digits."""
    data = body.encode("ascii") if isinstance(body, str) else body
    cs = 0
    for b in data:
        cs ^= b
    return f"{cs:02X}"


def build_frame(name: str, *fields: object) -> bytes:
    """`$NAME,f1,f2*CS\\r\\n` as bytes. Fields are str()-ed; they must not contain `$ * ,`."""
    parts = [name, *(str(f) for f in fields)]
    for p in parts[1:]:
        if any(c in p for c in "$*,\r\n"):
            raise ValueError(f"field {p!r} contains a reserved character")
    body = ",".join(parts)
    return f"${body}*{checksum(body)}\r\n".encode("ascii")


def parse_frame(line: bytes | str) -> Frame:
    """One received line (with or without CR LF) -> Frame. Raises FrameError with the NAK code."""
    if isinstance(line, bytes):
        text = line.decode("ascii", errors="replace")
    else:
        text = line
    text = text.rstrip("\r\n")
    start = text.find("$")
    if start < 0:
        raise FrameError("no '$' in line", NAK_SYNTAX)
    text = text[start:]
    if len(text) > MAX_LINE_BYTES:
        raise FrameError("line too long", NAK_OVERFLOW)
    star = text.rfind("*")
    body = text[1:star] if star > 0 else text[1:]
    fields = body.split(",")
    seq = _try_seq(fields)
    if star < 0 or len(text) != star + 3:
        raise FrameError("checksum missing", NAK_CHECKSUM, seq)
    if text[star + 1:].upper() != checksum(body.encode("ascii", errors="replace")):
        raise FrameError("checksum", NAK_CHECKSUM, seq)
    name = fields[0]
    if not (2 <= len(name) <= 4 and name.isalpha() and name.isupper()):
        raise FrameError(f"bad frame name {name!r}", NAK_SYNTAX, seq)
    return Frame(name, tuple(fields[1:]))


def _try_seq(fields: list[str]) -> int | None:
    if len(fields) > 1 and fields[1].isdigit():
        seq = int(fields[1])
        if seq < SEQ_MODULUS:
            return seq
    return None


def parse_seq(text: str) -> int:
    if not text.isdigit() or int(text) >= SEQ_MODULUS:
        raise FrameError(f"bad sequence number {text!r}", NAK_SYNTAX)
    return int(text)


def parse_volts(text: str, seq: int | None = None) -> float:
    try:
        u = float(text)
    except ValueError:
        raise FrameError(f"bad voltage {text!r}", NAK_SYNTAX, seq) from None
    if not math.isfinite(u):
        raise FrameError(f"voltage {text!r} not finite", NAK_RANGE, seq)
    return u


def format_volts(u_v: float) -> str:
    """Volts with exactly 3 decimals (1 mV, the box's DAC step)."""
    return f"{u_v:.3f}"


def _expect(frame: Frame, n: int) -> int:
    seq = _try_seq([frame.name, *frame.fields])
    if len(frame.fields) != n:
        raise FrameError(f"{frame.name} needs {n} fields, got {len(frame.fields)}", NAK_SYNTAX, seq)
    return parse_seq(frame.fields[0])


def parse_reply(frame: Frame) -> Reply:
    """A box -> PC frame as a typed reply. Raises FrameError for anything else."""
    f = frame.fields
    try:
        if frame.name == "ACK":
            seq = _expect(frame, 4)
            return Ack(seq, parse_volts(f[1]), parse_volts(f[2]), int(f[3], 16))
        if frame.name == "NAK":
            if len(f) < 3:
                raise FrameError("NAK needs 3 fields", NAK_SYNTAX)
            seq = parse_seq(f[0]) if f[0] else None
            return Nak(seq, int(f[1]), ",".join(f[2:]))
        if frame.name == "IDR":
            seq = _expect(frame, 9)
            return IdReply(seq, f[1], f[2], f[3], parse_volts(f[4]), parse_volts(f[5]), int(f[6]),
                           parse_volts(f[7]), parse_volts(f[8]))
        if frame.name == "WDR":
            seq = _expect(frame, 2)
            return WdgReply(seq, int(f[1]))
        if frame.name == "NER":
            seq = _expect(frame, 3)
            return NeuReply(seq, parse_volts(f[1]), parse_volts(f[2]))
    except ValueError as exc:
        if isinstance(exc, FrameError):
            raise
        raise FrameError(f"bad field in {frame.name}: {exc}", NAK_SYNTAX) from None
    raise FrameError(f"unknown reply {frame.name}", NAK_UNKNOWN)


def id_frame(seq: int) -> bytes:
    return build_frame("ID", seq)


def set_frame(seq: int, u_left_v: float, u_right_v: float) -> bytes:
    return build_frame("SET", seq, format_volts(u_left_v), format_volts(u_right_v))


def stop_frame(seq: int) -> bytes:
    return build_frame("STOP", seq)


def wdg_frame(seq: int, watchdog_ms: int) -> bytes:
    return build_frame("WDG", seq, int(watchdog_ms))


def neu_frame(seq: int, u_left_v: float, u_right_v: float) -> bytes:
    return build_frame("NEU", seq, format_volts(u_left_v), format_volts(u_right_v))


def quantise_volts(u_v: float) -> float:
    """Round to the 1 mV step the box applies (the same rounding as `format_volts`)."""
    return float(format_volts(u_v))


def speed_for_volts(vmap: VoltageMap, u_v: float, standstill_v: float) -> float:
    """Track speed [m/s] a voltage stands for; exactly 0 at the standstill voltage (which is the
    map's 0 m/s voltage rounded to 1 mV, so the inverse map alone would give a few 1e-5 m/s)."""
    if abs(u_v - standstill_v) < 0.0005:
        return 0.0
    return vmap.speed(u_v)


def standstill_volts(voltage_cfg: VoltageConfig) -> tuple[float, float]:
    """Standstill voltage per track: the map's 0 m/s voltage, rounded to 1 mV."""
    return quantise_volts(voltage_cfg.left.volts(0.0)), quantise_volts(voltage_cfg.right.volts(0.0))


# ----------------------------------------------------------------------------------------------
# Driver


PortLostError = PortLost  # the serial port failed on read or write (drivers.serial_lines)


class AckTimeout(InstrumentError):
    """The box did not acknowledge a frame in time."""


class InterfaceBox(LineReader):
    """The interface box as a `core.interfaces.TrackCommandSink`.

    url: any pyserial URL (`/dev/ttyUSB0`, a pty path, `socket://host:port`, `spy://...`).
    voltage: per-track speed -> voltage maps (core.config.VoltageConfig). ack_timeout_s: wait
    for each ACK (default 50 ms, host monotonic time). open_timeout_s: wait for the identify
    reply. watchdog_ms: sent to the box at open (None: keep the box's). clock: seconds, for the
    raw log's stamps. raw_log_path: TX/RX line log (drivers.serial_lines format).
    transport: an already open pyserial-like object instead of opening `url` (tests).

    No I/O happens in the constructor. `open()` (or the context manager) connects explicitly;
    otherwise the first send() or stop_tracks() does (the TrackCommandSink protocol has no open),
    and send() re-opens after the port was lost. After close() nothing re-opens it.
    DTR/RTS are never touched.
    """

    kind = "rc_box"  # as recorded in session manifests

    def __init__(self, url: str, voltage: VoltageConfig = VoltageConfig(), *,
                 baud: int = DEFAULT_BAUD, ack_timeout_s: float = 0.05, max_missed_acks: int = 1,
                 open_timeout_s: float = 0.5, watchdog_ms: int | None = 300,
                 clock: Callable[[], float] = time.monotonic,
                 raw_log_path: str | Path | None = None, transport=None,
                 read_poll_s: float = 0.005) -> None:
        self.url = url
        self.voltage_cfg = voltage
        self.baud = baud
        self.ack_timeout_s = ack_timeout_s
        self.max_missed_acks = max_missed_acks
        self.missed_acks = 0
        self._missed_in_row = 0
        self.open_timeout_s = open_timeout_s
        self.watchdog_ms = watchdog_ms
        self._clock = clock
        self._raw_log_path = raw_log_path
        self._given_transport = transport
        self._read_poll_s = read_poll_s
        self._port = None
        self._lines: ReaderThread | None = None
        self._raw: RawLog | None = None
        # the one outstanding frame and its reply, handed over by the reader thread
        self._reply_cv = threading.Condition()
        self._waiting: tuple[int, type] | None = None  # (seq, reply type)
        self._reply = None
        self._skipped: deque[str] = deque(maxlen=3)
        self._seq = 0
        self._lock = threading.RLock()
        self._closed = False
        self._id: IdReply | None = None
        self._standstill = standstill_volts(voltage)
        self.last_ack: Ack | None = None
        self.watchdog_trips = 0
        self.stopped = True  # last thing commanded was a stop (or nothing yet)
        # why the last stop_tracks() could not command the stop (None: it did, or never tried);
        # stop_tracks never raises, so a safe stop reads this to say what happened
        self.stop_failure: str | None = None
        self._reached = False  # the box answered once: from then on it may be driving

    # -- life cycle ------------------------------------------------------------------------------

    def open(self) -> InterfaceBox:
        """Open the port, identify the box, set its standstill voltages and watchdog time."""
        with self._lock:
            self._open_port()
            try:
                self._handshake()
            except InstrumentError:
                self._close_port()  # so that the next send() identifies the box again
                raise
            self._closed = False
        return self

    def _open_port(self) -> None:
        if self._raw_log_path is not None and self._raw is None:
            self._raw = RawLog(self._raw_log_path, self._clock)
        if self._given_transport is not None:
            self._port = self._given_transport
        else:
            self._port = open_serial(self.url, self.baud, self._read_poll_s, "interface box")
        try:
            self._port.reset_input_buffer()
        except Exception:  # not every URL handler supports it; stale bytes are skipped by SEQ anyway
            pass
        self._lines = ReaderThread(self._port, self, self._clock, raw_log=self._raw,
                                   what="interface box", url=self.url,
                                   max_line_bytes=4 * MAX_LINE_BYTES, flush_writes=True,
                                   close_port=self._port is not self._given_transport).start()

    def _handshake(self) -> None:
        last_exc: InstrumentError | None = None
        for _ in range(3):
            try:
                reply = self._transact(id_frame(self._next_seq()), IdReply, self.open_timeout_s, "ID")
                break
            except InstrumentError as exc:
                last_exc = exc
        else:
            raise last_exc  # type: ignore[misc]
        self._id = reply
        self._reached = True
        u_l, u_r = self._standstill
        self._transact(neu_frame(self._next_seq(), u_l, u_r), NeuReply, self.open_timeout_s, "NEU")
        if self.watchdog_ms is not None:
            self._transact(wdg_frame(self._next_seq(), self.watchdog_ms), WdgReply,
                           self.open_timeout_s, "WDG")
        self._event(f"opened: {reply.name} fw {reply.firmware} s/n {reply.serial}")

    def close(self) -> None:
        """Stop the tracks (best effort) unless the last command was a stop, then close the port."""
        if self._closed:
            return
        if self._port is not None and not self.stopped:
            self.stop_tracks(self._clock())
        self._closed = True
        with self._lock:
            self._close_port()
        if self._raw is not None:
            self._raw.close()
            self._raw = None

    def _close_port(self) -> None:
        lines, self._lines, self._port = self._lines, None, None
        if lines is not None:
            lines.close()

    def __enter__(self) -> InterfaceBox:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # -- TrackCommandSink ------------------------------------------------------------------------

    def identity(self) -> dict:
        ident = Identity(kind=self.kind, port=self.url, extra={"baud": self.baud})
        if self._id is not None:
            r = self._id
            ident.name, ident.serial, ident.firmware = r.name, r.serial, r.firmware
            ident.extra.update(u_min_v=r.u_min_v, u_max_v=r.u_max_v,
                               watchdog_ms=self.watchdog_ms or r.watchdog_ms,
                               standstill_left_v=self._standstill[0],
                               standstill_right_v=self._standstill[1])
        return ident.as_dict()

    def send(self, now_s: float, v_left_mps: float, v_right_mps: float) -> TrackCommand:
        """Command both tracks; returns the acked voltages and the speeds they stand for.
        Raises InstrumentError (naming the port) if the box does not acknowledge."""
        if not (math.isfinite(v_left_mps) and math.isfinite(v_right_mps)):
            self.stop_tracks(now_s)
            raise DozerError(f"refusing non-finite track speeds {v_left_mps}, {v_right_mps} m/s; "
                             "tracks stopped")
        cfg = self.voltage_cfg
        u_l = quantise_volts(cfg.left.volts(v_left_mps))
        u_r = quantise_volts(cfg.right.volts(v_right_mps))
        with self._lock:
            if self._closed:
                raise InstrumentError(f"interface box on {self.url} is closed")
            if self._port is None:
                self.open()
            try:
                ack = self._transact(set_frame(self._next_seq(), u_l, u_r), Ack, self.ack_timeout_s,
                                     "SET")
            except AckTimeout as exc:
                # One late ACK on a busy PC is not a box that stopped answering: carry on once
                # (its late reply is skipped by its sequence number); the second in a row stops.
                self.missed_acks += 1
                self._missed_in_row += 1
                if self._missed_in_row > self.max_missed_acks:
                    raise InstrumentError(f"{exc}; {self._missed_in_row} in a row. Check the box's "
                                          "power and cable") from None
                self._event(f"late acknowledgement tolerated: {exc}")
                return TrackCommand(t_s=now_s, v_left_mps=v_left_mps, v_right_mps=v_right_mps,
                                    u_left_v=u_l, u_right_v=u_r)
            self._missed_in_row = 0
            self.stopped = False
            self._note_ack(ack)
        return TrackCommand(t_s=now_s,
                            v_left_mps=speed_for_volts(cfg.left, ack.u_left_v, self._standstill[0]),
                            v_right_mps=speed_for_volts(cfg.right, ack.u_right_v, self._standstill[1]),
                            u_left_v=ack.u_left_v, u_right_v=ack.u_right_v)

    def stop_tracks(self, now_s: float) -> None:
        """STOP, retried once (re-opening the port if it failed). Never raises. A box this
        driver never reached was never commanded by it: a failed stop is then no alarm."""
        if self._closed:
            return
        got_lock = self._lock.acquire(timeout=max(0.5, 4 * self.ack_timeout_s))
        last_exc: Exception | None = None
        try:
            for attempt in (1, 2):
                try:
                    if self._port is None:
                        self._open_port()
                        self._handshake()
                    ack = self._transact(stop_frame(self._next_seq()), Ack,
                                         max(self.ack_timeout_s, 0.05), "STOP")
                    self._note_ack(ack)
                    self.stopped = True
                    self.stop_failure = None
                    return
                except Exception as exc:  # best effort: the caller is already on a stop path
                    last_exc = exc
                    if not self._reached:
                        log.info("interface box on %s not reached (%s); it was never commanded",
                                 self.url, exc)
                        return
                    log.warning("interface box on %s: stop attempt %d failed: %s", self.url, attempt, exc)
                    self._event(f"stop attempt {attempt} failed: {exc}")
                    if isinstance(exc, PortLostError):
                        self._close_port()
            watchdog = (f"within {self.watchdog_ms} ms" if self.watchdog_ms is not None
                        else "after its own watchdog time")
            cause = f"port {self.url} gone" if device_gone(self.url) else str(last_exc)
            self.stop_failure = (f"the tracks could not be commanded to stop ({cause}); the "
                                 f"box's watchdog stops them {watchdog} of silence")
            log.error("interface box on %s: %s", self.url, self.stop_failure)
        finally:
            if got_lock:
                self._lock.release()

    # -- exchange --------------------------------------------------------------------------------

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) % SEQ_MODULUS
        return self._seq

    def _note_ack(self, ack: Ack) -> None:
        self.last_ack = ack
        if ack.flags & FLAG_WATCHDOG:
            self.watchdog_trips += 1
            log.warning("interface box on %s: its watchdog stopped the tracks since the previous command",
                        self.url)
            self._event("box reports a watchdog trip since the previous command")

    def _transact(self, frame: bytes, expect: type, timeout_s: float, what: str):
        """Write one frame; return the reply of type `expect` with the frame's SEQ."""
        seq = int(frame[1:frame.index(b"*")].split(b",")[1])
        with self._reply_cv:
            self._waiting, self._reply = (seq, expect), None
            self._skipped.clear()
        self._write(frame)
        deadline = time.monotonic() + timeout_s
        with self._reply_cv:
            while self._reply is None:
                lines = self._lines
                if lines is None or lines.error is not None:
                    self._waiting = None
                    raise PortLostError(lines.failure() if lines is not None
                                        else f"interface box port {self.url} is closed")
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._reply_cv.wait(left)
            reply, self._reply, self._waiting = self._reply, None, None
            skipped = list(self._skipped)
        if reply is not None and self._lines is not None:
            self._lines.settle()
        if reply is None:
            detail = f" (ignored: {'; '.join(skipped)})" if skipped else ""
            raise AckTimeout(f"interface box on {self.url}: no acknowledgement of {what} seq {seq} "
                             f"within {timeout_s * 1000:.0f} ms{detail}")
        if isinstance(reply, Nak):
            raise InstrumentError(f"interface box on {self.url} refused {what} seq {seq}: "
                                  f"NAK {reply.code} {reply.text}")
        return reply

    def handle_line(self, line: bytes, t_rx_s: float) -> str | None:
        """Reader thread: hand the reply to the outstanding frame, or say why it is skipped."""
        if not line.strip():
            return None
        try:
            rx_frame = parse_frame(line)
            reply = parse_reply(rx_frame)
        except FrameError as exc:
            with self._reply_cv:
                self._skipped.append(f"garbled {line.decode('ascii', 'backslashreplace').strip()!r}: "
                                     f"{exc}")
            return f"skipped: garbled ({exc})"
        with self._reply_cv:
            waiting = self._waiting
            if waiting is not None:
                seq, expect = waiting
                if (isinstance(reply, Nak) and reply.seq in (seq, None)) or \
                        (reply.seq == seq and isinstance(reply, expect)):
                    self._reply, self._waiting = reply, None
                    self._reply_cv.notify_all()
                    return None
            self._skipped.append(f"{rx_frame.name} seq {reply.seq}")
        return (f"skipped: waiting for seq {waiting[0]}" if waiting is not None
                else "skipped: no frame outstanding")

    def connection_lost(self, exc: Exception) -> None:
        with self._reply_cv:
            self._reply_cv.notify_all()

    def _write(self, frame: bytes) -> None:
        if self._lines is None:
            raise PortLostError(f"interface box port {self.url} is not open")
        self._lines.write(frame)

    def _event(self, text: str) -> None:
        if self._raw is not None:
            self._raw.write("EV", text)


