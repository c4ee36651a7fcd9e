"""Line I/O for every serial driver: opening a port, one reader thread, one raw-log format.

A driver is a `LineReader`: its `handle_line(line, t_rx_s)` is called by the `ReaderThread` for
each received line, in the reader thread, with the time the line arrived. It writes through the
same `ReaderThread`, so both directions land in one raw log (the shape of pyserial's
`serial.threaded` ReaderThread + LineReader, with arrival times and a log added).

The raw log (`total_station_raw.log`, `rc_box_raw.log`, ...) is a tab-separated text file, one
row per line on the wire, appended and flushed row by row:

    # t_s<TAB>dir<TAB>line<TAB>note            (the header, written when the file is new)
    12.345678<TAB>TX<TAB>%R1Q,2082,17:100,1
    12.361204<TAB>RX<TAB>%R1P,0,9:0<TAB>discarded: TrId 9 != 17

t_s: the driver's clock in seconds (the run's control clock, host monotonic), for RX the time
the line's last byte arrived, for TX the time it was handed to the port. dir: TX (PC -> device),
RX (device -> PC) or EV (a driver event: timeout, dropped bytes, failure). line: the line
without its CR LF, ASCII, other bytes and TAB/CR/LF as backslash escapes. note: optional, why
the driver discarded or skipped the line. `read_raw_log` is the one parser of these files.

Ports: any pyserial URL (a device, a pty, socket://host:port, spy://PORT?file=log.txt,
hwgrep://VID:PID); 8 data bits, no parity, 1 stop bit, no flow control; the modem lines
(DTR/RTS) are never touched (on a pty they raise ENOTTY).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from core.interfaces import InstrumentError

RAW_LOG_HEADER = "# t_s\tdir\tline\tnote"
DIRECTIONS = ("TX", "RX", "EV")


class PortLost(InstrumentError):
    """The serial port failed on read or write: unplugged, powered off, or the emulator went away."""


def device_gone(url: str) -> bool:
    """True if `url` is a device path (not a pyserial URL such as socket://h:p) that does not
    exist: a pulled USB adapter, a closed pty."""
    return bool(url) and "://" not in url and not os.path.exists(url)


def port_failure(what: str, url: str, op: str, exc: object) -> str:
    """What happened to a port that failed on `op` (read, write): "gone" only when its device
    path no longer exists (a pulled USB adapter), else the failure as the OS reported it."""
    if device_gone(url):
        return f"{what} port {url} gone (failed on {op}: {exc})"
    return f"{what} port {url} failed on {op}: {exc}"


_opened: set[str] = set()  # every port this process opened once (see was_opened)


def was_opened(url: str) -> bool:
    """True if this process opened `url` before: a port missing now is then "gone"."""
    return url in _opened


def open_serial(url: str, baud: int, read_timeout_s: float, what: str,
                write_timeout_s: float | None = 1.0, hint: str = ""):
    """An open pyserial port, or InstrumentError naming `what` and the port (and `hint`)."""
    import serial  # here, so that the codecs and the log parser need no pyserial

    try:
        port = serial.serial_for_url(url, baudrate=baud, bytesize=8, parity="N", stopbits=1,
                                     timeout=read_timeout_s, write_timeout=write_timeout_s,
                                     xonxoff=False, rtscts=False, dsrdtr=False)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise InstrumentError(f"cannot open {what} port {url}: {exc}{hint}") from None
    _opened.add(url)
    return port


# -- the raw log ------------------------------------------------------------------------------------


def _escape(data: bytes | str) -> str:
    text = data.decode("ascii", errors="backslashreplace") if isinstance(data, bytes) else data
    return text.replace("\t", "\\t").replace("\r", "\\r").replace("\n", "\\n")


class RawLog:
    """Appends rows of the raw-log format to `path` (thread-safe; rows after close() are dropped)."""

    def __init__(self, path: str | Path, clock: Callable[[], float]) -> None:
        self.path = Path(path)
        self._clock = clock
        try:
            new = not self.path.exists() or self.path.stat().st_size == 0
            self._fh = self.path.open("a", encoding="ascii", errors="backslashreplace", buffering=1)
        except OSError as exc:
            raise InstrumentError(f"cannot write raw log {self.path}: {exc}") from exc
        if new:
            self._fh.write(RAW_LOG_HEADER + "\n")
        self._lock = threading.Lock()

    def write(self, direction: str, line: bytes | str, note: str = "",
              t_s: float | None = None) -> None:
        """One row; `t_s` defaults to the clock now. CR LF at the end of `line` is dropped."""
        if isinstance(line, bytes):
            line = line.rstrip(b"\r\n")
        else:
            line = line.rstrip("\r\n")
        t = self._clock() if t_s is None else t_s
        row = f"{t:.6f}\t{direction}\t{_escape(line)}" + (f"\t{_escape(note)}\n" if note else "\n")
        with self._lock:
            if not self._fh.closed:
                try:
                    self._fh.write(row)
                except (OSError, ValueError):
                    pass

    def close(self) -> None:
        with self._lock:
            self._fh.close()


@dataclass(frozen=True)
class RawLogRow:
    t_s: float
    direction: str
    line: str
    note: str = ""


def read_raw_log(path: str | Path) -> list[RawLogRow]:
    """Every row of a raw log, in file order (the header and malformed rows skipped)."""
    rows = []
    for text in Path(path).read_text(encoding="ascii", errors="replace").splitlines():
        if text.startswith("#"):
            continue
        cells = text.split("\t", 3)
        if len(cells) < 3 or cells[1] not in DIRECTIONS:
            continue
        try:
            t_s = float(cells[0])
        except ValueError:
            continue
        rows.append(RawLogRow(t_s, cells[1], cells[2], cells[3] if len(cells) > 3 else ""))
    return rows


# -- lines ------------------------------------------------------------------------------------------


class LineSplitter:
    """Bytes -> complete lines (LF ends a line; the LF and a CR before it are removed), each with
    the time its last byte arrived.

    A chunk's bytes arrive one after the other: a line that ends `k` bytes before the end of a
    chunk that arrived at `t` arrived at `t - k * s_per_byte` (10 / baud for 8N1), so lines of
    one burst keep distinct times. A line longer than `max_line_bytes` (or as many bytes without
    a line end) is dropped; `dropped` counts them.
    """

    def __init__(self, max_line_bytes: int = 4096) -> None:
        self.max_line_bytes = max_line_bytes
        self._buf = bytearray()
        self._skipping = False  # inside an over-long line: drop up to its LF
        self.dropped = 0

    def feed(self, data: bytes, t_arrival_s: float,
             s_per_byte: float = 0.0) -> list[tuple[bytes, float]]:
        self._buf += data
        out = []
        while True:
            nl = self._buf.find(b"\n")
            if nl < 0:
                if len(self._buf) > self.max_line_bytes:
                    if not self._skipping:
                        self.dropped += 1
                    self._skipping = True
                    self._buf.clear()
                break
            line = bytes(self._buf[:nl])
            del self._buf[:nl + 1]
            if self._skipping:
                self._skipping = False
                continue
            if len(line) > self.max_line_bytes:
                self.dropped += 1
                continue
            if line.endswith(b"\r"):
                line = line[:-1]
            out.append((line, t_arrival_s - len(self._buf) * s_per_byte))
        return out

    def clear(self) -> None:
        self._buf.clear()
        self._skipping = False


class LineReader:
    """What a driver implements to receive lines (called in the reader thread)."""

    def handle_line(self, line: bytes, t_rx_s: float) -> str | None:
        """One received line (without CR LF), arrived at `t_rx_s` on the driver's clock.
        Returns a note for the raw log (why the line was discarded), or None."""
        return None

    def line_dropped(self) -> None:
        """An over-long line (or run of bytes without a line end) was dropped."""

    def connection_lost(self, exc: Exception) -> None:
        """The port failed on read; the reader thread ends after this call."""


class ReaderThread:
    """One port, one thread reading it into lines for `reader`, and the raw log of both directions.

    port: an open pyserial-like object (read with a timeout, in_waiting, write); clock: the
    driver's clock for the stamps; raw_log: a RawLog or None; what: names the port in errors
    ("RC box port /dev/ttyUSB0 failed on write ..."). s_per_byte: see LineSplitter.
    `write()` raises PortLost when the port fails (or failed on read before).
    """

    def __init__(self, port, reader: LineReader, clock: Callable[[], float], *,
                 raw_log: RawLog | None = None, what: str = "serial", url: str = "",
                 max_line_bytes: int = 4096, s_per_byte: float = 0.0,
                 flush_writes: bool = False, close_port: bool = True) -> None:
        self.port = port
        self.reader = reader
        self._clock = clock
        self.raw_log = raw_log
        self.what = what
        self.url = url
        self.s_per_byte = s_per_byte
        self.flush_writes = flush_writes
        self._close_port = close_port
        self._splitter = LineSplitter(max_line_bytes)
        self._stop = threading.Event()
        self._write_lock = threading.Lock()
        self.error: Exception | None = None
        self._thread = threading.Thread(target=self._run, name=f"{what}-reader {url}", daemon=True)

    def start(self) -> ReaderThread:
        self._thread.start()
        return self

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def write(self, data: bytes) -> None:
        """Write `data` (one or more lines) and log each line as TX."""
        with self._write_lock:
            if self.error is not None:
                raise PortLost(self.failure())
            if self.raw_log is not None:
                t = self._clock()
                for line in data.split(b"\n")[:-1] if data.endswith(b"\n") else data.split(b"\n"):
                    self.raw_log.write("TX", line, t_s=t)
            try:
                self.port.write(data)
                if self.flush_writes:
                    self.port.flush()
            except Exception as exc:  # noqa: BLE001 - SerialException, OSError, closed port
                raise PortLost(port_failure(self.what, self.url, "write", exc)) from None

    def failure(self) -> str:
        """What happened to the port, once it failed on read (see `port_failure`)."""
        return port_failure(self.what, self.url, "read", self.error)

    def settle(self) -> None:
        """Return once the line being handled (if any) is in the raw log: a driver calls this
        after `handle_line` handed it a reply, so that its caller sees the reply's RX row."""
        with self._write_lock:
            pass

    def log_event(self, text: str) -> None:
        if self.raw_log is not None:
            self.raw_log.write("EV", text)

    def close(self) -> None:
        """Stop the reader (within one read timeout), then close the port if it is ours."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        if self._close_port:
            try:
                self.port.close()
            except Exception:  # noqa: BLE001 - closing a vanished port may fail; nothing to do
                pass

    def _run(self) -> None:
        port, splitter = self.port, self._splitter
        while not self._stop.is_set():
            try:
                data = port.read(port.in_waiting or 1)
            except Exception as exc:  # noqa: BLE001 - SerialException, OSError: the port is gone
                if self._stop.is_set():
                    return  # closed under us on purpose
                self.error = exc
                self.log_event(self.failure())
                self.reader.connection_lost(exc)
                return
            if not data:
                continue
            t_chunk = self._clock()
            dropped = splitter.dropped
            for line, t_rx in splitter.feed(data, t_chunk, self.s_per_byte):
                # under the write lock: a TX that this line's handling lets go (the next request)
                # is logged after this RX row
                with self._write_lock:
                    try:
                        note = self.reader.handle_line(line, t_rx)
                    except Exception as exc:  # noqa: BLE001 - a parser bug must not end the reader
                        note = f"driver error on this line: {exc!r}"
                    if self.raw_log is not None:
                        self.raw_log.write("RX", line, note or "", t_s=t_rx)
            for _ in range(splitter.dropped - dropped):
                self.log_event(f"dropped more than {splitter.max_line_bytes} bytes without a line end")
                self.reader.line_dropped()
