"""Trimble SPS930 through a controller's passive line stream: record parser, time labels, HAVASD
geometry, and the listening driver `Sps930Stream`.

The controller (SCS900/Siteworks "raw data output", Trimble Access "data output", GDM labels) sends
one record per measurement, every line `label=value` CR LF:

    0                 record start (also `0=<status>`)
    37=<Northing>     38=<Easting>     39=<Elevation>              format "xyz", metres
    7=<HA>            8=<VA>           9=<SD>                      format "havasd"
    [51=<time>]       optional, only if a time label is configured

Not verified against a controller [unverified]: SD's label (9 by the Geodimeter convention;
configurable), and the time output. Our choice for time, [unverified]: label `time_label` (default None = no
time; 51 suggested) carrying `hh.mmssss` (time of day, e.g. 13.254512 = 13:25:45.12) or seconds of
day (`time_format="seconds"`). HA is a horizontal direction clockwise from the instrument's zero,
VA a zenith angle, both in `angle_unit` ("deg" or "gon"); SD the slope distance in metres.

The stream has no transaction ids and no handshake: the driver only listens.
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from core.interfaces import ConfigError, Identity, InstrumentError, LockState, Measurement

from .reconnect import Backoff, ReconnectCancelled, retry_with_backoff
from .serial_lines import LineReader, LineSplitter, PortLost, RawLog, ReaderThread, open_serial, port_failure

log = logging.getLogger(__name__)

DEFAULT_BAUD = 38400
MAX_LINE_BYTES = 120
ANGLE_UNITS = {"deg": math.pi / 180.0, "gon": math.pi / 200.0}
FORMATS = ("xyz", "havasd")
TIME_FORMATS = ("hms", "seconds")
DAY_S = 86400.0


@dataclass(frozen=True)
class Sps930Settings:
    """How the controller is set up, where the instrument stands, and the timing model.

    record_format: "xyz" (labels 37/38/39) or "havasd" (7/8/9). angle_unit: "deg" or "gon" (the
    controller's display unit). station_*: instrument point [m]; instrument_height_m, reflector_
    height_m [m]; orientation_rad: grid azimuth (clockwise from north) of HA = 0 — all for HAVASD.
    time_label: GDM label with the instrument time, None if the controller sends none; time_format:
    "hms" (hh.mmssss) or "seconds" (of day). latency_s: constant delay from measurement epoch to
    arrival at the PC (without a time label t_meas = arrival - latency_s; with one it anchors the
    minimum-delay envelope). lost_after_s: lock_state() is LOST after this long without a record.
    """

    record_format: str = "xyz"
    angle_unit: str = "deg"
    station_e_m: float = 0.0
    station_n_m: float = 0.0
    station_h_m: float = 0.0
    instrument_height_m: float = 0.0
    reflector_height_m: float = 0.0
    orientation_rad: float = 0.0
    time_label: int | None = None
    time_format: str = "hms"
    latency_s: float = 0.05
    lost_after_s: float = 0.5
    label_ha: int = 7
    label_va: int = 8
    label_sd: int = 9
    label_n: int = 37
    label_e: int = 38
    label_h: int = 39

    def __post_init__(self) -> None:
        if self.record_format not in FORMATS:
            raise ConfigError(f"SPS930 record format must be one of {FORMATS}, got "
                              f"{self.record_format!r}")
        if self.angle_unit not in ANGLE_UNITS:
            raise ConfigError(f"SPS930 angle unit must be one of {tuple(ANGLE_UNITS)}, got "
                              f"{self.angle_unit!r}")
        if self.time_format not in TIME_FORMATS:
            raise ConfigError(f"SPS930 time format must be one of {TIME_FORMATS}, got "
                              f"{self.time_format!r}")
        if self.lost_after_s <= 0:
            raise ConfigError(f"SPS930 lost_after_s must be positive, got {self.lost_after_s}")

    def required_labels(self) -> tuple[int, ...]:
        if self.record_format == "xyz":
            return (self.label_n, self.label_e, self.label_h)
        return (self.label_ha, self.label_va, self.label_sd)


@dataclass(frozen=True)
class Record:
    """One complete record: label -> value as received, and when its last line arrived."""

    t_arrival_s: float
    values: dict
    status: str = ""


# -- pure parsing ----------------------------------------------------------------------------------


def parse_line(line: str) -> tuple[int, str] | None:
    """`37=1234.567` -> (37, "1234.567"); `0` -> (0, ""); None for anything else.
    Spaces around `=` are allowed (manuals print `37 = Northing`)."""
    text = line.strip()
    if not text:
        return None
    label, sep, value = text.partition("=")
    label = label.strip()
    if not label.isdigit() or len(label) > 3:
        return None
    value = value.strip()
    if not sep and label != "0":
        return None
    return int(label), value


def parse_time_of_day_s(value: str, time_format: str) -> float:
    """Instrument time as seconds of day. hms: `hh.mmssss` (13.254512 = 13:25:45.12)."""
    if time_format == "seconds":
        return float(value)
    whole, _, frac = value.strip().partition(".")
    frac = (frac + "0000")
    hh, mm = int(whole), int(frac[0:2])
    ss = float(frac[2:4] + "." + (frac[4:] or "0"))
    if not (0 <= hh < 24 and 0 <= mm < 60 and 0 <= ss < 60):
        raise ValueError(f"time {value!r} out of range")
    return hh * 3600.0 + mm * 60.0 + ss


def format_time_of_day(t_s: float, time_format: str) -> str:
    """Inverse of parse_time_of_day_s (for the emulator)."""
    t_s = t_s % DAY_S
    if time_format == "seconds":
        return f"{t_s:.3f}"
    hh = int(t_s // 3600)
    mm = int((t_s - hh * 3600) // 60)
    ss = t_s - hh * 3600 - mm * 60
    cs = int(round(ss * 100))
    if cs >= 6000:  # rounding up to 60.00 s
        cs = 5999
    return f"{hh}.{mm:02d}{cs // 100:02d}{cs % 100:02d}"


def polar_to_enh(ha: float, va: float, sd_m: float, s: Sps930Settings) -> tuple[float, float, float]:
    """HA, VA (zenith) in `s.angle_unit`, SD [m] -> E, N, H [m] (the usual polar formulas, as
    a total station computes its own coordinates)."""
    k = ANGLE_UNITS[s.angle_unit]
    az = ha * k + s.orientation_rad  # clockwise from grid north
    z = va * k
    e = s.station_e_m + sd_m * math.sin(z) * math.sin(az)
    n = s.station_n_m + sd_m * math.sin(z) * math.cos(az)
    h = s.station_h_m + s.instrument_height_m + sd_m * math.cos(z) - s.reflector_height_m
    return e, n, h


def enh_to_polar(e: float, n: float, h: float, s: Sps930Settings) -> tuple[float, float, float]:
    """Inverse of polar_to_enh: HA in [0, full circle), VA, SD (for the emulator)."""
    k = ANGLE_UNITS[s.angle_unit]
    de, dn = e - s.station_e_m, n - s.station_n_m
    dh = h + s.reflector_height_m - s.station_h_m - s.instrument_height_m
    hd = math.hypot(de, dn)
    ha = (math.atan2(de, dn) - s.orientation_rad) % (2 * math.pi)
    va = math.atan2(hd, dh)
    return ha / k, va / k, math.sqrt(hd * hd + dh * dh)


def record_position(rec: Record, s: Sps930Settings) -> tuple[float, float, float]:
    v = rec.values
    if s.record_format == "xyz":
        return v[s.label_e], v[s.label_n], v[s.label_h]
    return polar_to_enh(v[s.label_ha], v[s.label_va], v[s.label_sd], s)


class RecordParser:
    """Bytes -> complete Records. Tolerates garbage, partial and over-long lines, lost lines.

    A record begins at a `0` line. It is complete as soon as the format's three labels (and the
    time label, if configured) have arrived, so no record waits for the next one; a record still
    missing only the time label is emitted at the next `0`. A value that does not parse or a label
    seen twice spoils the record (dropped; counted in `dropped`). Lines outside a record are ignored.
    """

    def __init__(self, settings: Sps930Settings) -> None:
        self.s = settings
        self._splitter = LineSplitter(MAX_LINE_BYTES)
        self._values: dict | None = None
        self._status = ""
        self._spoiled = False
        self._garbage = 0
        self.dropped = 0
        self._need = set(settings.required_labels())
        self._want = self._need | ({settings.time_label} if settings.time_label is not None else set())

    def feed(self, data: bytes, t_arrival_s: float, s_per_byte: float = 0.0) -> list[Record]:
        """Records completed by `data`, which arrived (its last byte) at `t_arrival_s`; lines of
        one burst are stamped apart by their wire time (`s_per_byte`, see LineSplitter)."""
        lines = self._splitter.feed(data, t_arrival_s, s_per_byte)
        out = [self.feed_line(line, t) for line, t in lines]
        return [rec for rec in out if rec is not None]

    @property
    def garbage_lines(self) -> int:
        return self._garbage + self._splitter.dropped

    def line_dropped(self) -> None:
        """Count an over-long line dropped before it reached `feed_line`."""
        self._garbage += 1

    def feed_line(self, line: bytes | str, t_s: float) -> Record | None:
        """One line (without CR LF) that arrived at `t_s`; the record it completes, if any."""
        text = line.decode("ascii", errors="replace") if isinstance(line, bytes) else line
        parsed = parse_line(text)
        if parsed is None:
            if text.strip():
                self._garbage += 1
            return None
        label, value = parsed
        if label == 0:
            pending = self._finish(t_s, partial_ok=True)
            self._values, self._status, self._spoiled = {}, value, False
            return pending
        if self._values is None:
            return None  # before the first record start, or after a complete record
        if label in self._values:
            self._spoiled = True
            return None
        if label == self.s.time_label:
            self._values[label] = value  # parsed later (format-specific)
        else:
            try:
                x = float(value)
            except ValueError:
                self._spoiled = True
                return None
            if not math.isfinite(x):
                self._spoiled = True
                return None
            self._values[label] = x
        if self._want <= self._values.keys():
            return self._finish(t_s, partial_ok=False)
        return None

    def _finish(self, t_s: float, partial_ok: bool) -> Record | None:
        values, self._values = self._values, None
        if values is None:
            return None
        if self._spoiled or not self._need <= values.keys():
            self.dropped += 1
            return None
        return Record(t_s, values, self._status)


class InstrumentClock:
    """Maps instrument time of day onto the control clock through the minimum-delay envelope:
    offset = min over the last `window` records of (arrival - instrument time), which is the
    fastest record's delay; t_meas = instrument time + offset - latency_s. Handles midnight.
    Clock drift over the window (10 s at 10 Hz) is ignored."""

    def __init__(self, latency_s: float, window: int = 100) -> None:
        self.latency_s = latency_s
        self._offsets: collections.deque = collections.deque(maxlen=window)
        self._day = 0.0
        self._last: float | None = None

    def unwrap(self, tod_s: float) -> float:
        if self._last is not None and tod_s < self._last - DAY_S / 2:
            self._day += DAY_S
        self._last = tod_s
        return self._day + tod_s

    def map(self, t_inst_s: float, t_arrival_s: float) -> float:
        self._offsets.append(t_arrival_s - t_inst_s)
        return t_inst_s + min(self._offsets) - self.latency_s


# -- the driver ------------------------------------------------------------------------------------


class Sps930Stream(LineReader):
    """The SPS930 line stream as a `core.interfaces.PositionSource`.

    url: any pyserial URL. settings: Sps930Settings. baud: the controller's output baud (default
    38400; 8N1 is fixed on the controller). clock: the control clock in seconds (arrival stamps and
    lock timing). raw_log_path: every received line (drivers.serial_lines format). transport: an
    already open pyserial-like object (tests). The port is opened in start(), not in the
    constructor; the port's ReaderThread hands each line to `handle_line`.

    When the port fails (a pulled adapter), `poll` raises PortLost, as the GeoCOM driver does (a
    run stops on it), and the stream opens the port again by itself with `backoff` (GeoCOM's:
    8 tries, 0.5 s doubling to 8 s apart) until `stop`: a caller that goes on polling gets
    records again. `state` says what the reconnection is doing; after the last try PortLost
    says it gave up.
    """

    kind = "sps930"

    def __init__(self, url: str, settings: Sps930Settings = Sps930Settings(), *,
                 baud: int = DEFAULT_BAUD, clock: Callable[[], float] = time.monotonic,
                 raw_log_path: str | Path | None = None, transport=None,
                 read_poll_s: float = 0.02, backoff: Backoff = Backoff()) -> None:
        self.url = url
        self.settings = settings
        self.baud = baud
        self._clock = clock
        self._raw_log_path = raw_log_path
        self._given_transport = transport
        self._read_poll_s = read_poll_s
        self._port = None
        self._lines: ReaderThread | None = None
        self._parser = RecordParser(settings)
        self._time_map = InstrumentClock(settings.latency_s)
        self._queue: collections.deque[Measurement] = collections.deque()
        self._lock = threading.Lock()
        self._error: str | None = None
        self._t_start: float | None = None
        self._t_last: float | None = None
        self._raw: RawLog | None = None
        self.records = 0
        self.backoff = backoff
        self.reconnects = 0
        self.state = ""  # the reconnection's state line ("" while the port works)
        self._stopped = threading.Event()

    def identity(self) -> dict:
        s = self.settings
        return Identity(kind=self.kind, name="Trimble SPS930 (controller line stream)",
                        port=self.url,
                        extra={"baud": self.baud, "record_format": s.record_format,
                               "angle_unit": s.angle_unit, "time_label": s.time_label,
                               "latency_s": s.latency_s}).as_dict()

    def start(self, now_s: float) -> None:
        """Open the port and start listening. The stream needs no commands."""
        if self._lines is not None:
            return
        self._stopped.clear()
        if self._raw_log_path is not None:
            self._raw = RawLog(self._raw_log_path, self._clock)
        self._t_start = self._clock()
        self._listen()

    def _listen(self) -> None:
        """Open the port (InstrumentError naming it if that fails) and start its reader."""
        if self._given_transport is not None:
            self._port = self._given_transport
        else:
            self._port = open_serial(self.url, self.baud, self._read_poll_s, "SPS930",
                                     write_timeout_s=None)
            try:
                self._port.reset_input_buffer()
            except Exception:
                pass
        self._lines = ReaderThread(self._port, self, self._clock, raw_log=self._raw, what="SPS930",
                                   url=self.url, max_line_bytes=MAX_LINE_BYTES,
                                   s_per_byte=10.0 / self.baud,
                                   close_port=self._port is not self._given_transport).start()

    def poll(self, now_s: float) -> list[Measurement]:
        """New measurements, oldest first. Raises InstrumentError once the port has failed and
        everything received before has been handed out."""
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
            error = self._error
        if not out and error is not None:
            raise PortLost(error)
        return out

    def lock_state(self) -> str:
        if self._t_start is None:
            return LockState.UNKNOWN
        now = self._clock()
        with self._lock:
            t_last, error = self._t_last, self._error
        if error is not None:
            return LockState.LOST
        if t_last is None:
            return LockState.UNKNOWN if now - self._t_start <= self.settings.lost_after_s else LockState.LOST
        return LockState.LOCKED if now - t_last <= self.settings.lost_after_s else LockState.LOST

    def next_arrival_hint(self, now_s: float) -> float | None:
        return None

    def stop(self) -> None:
        self._stopped.set()  # ends a reconnection under way
        lines, self._lines, self._port = self._lines, None, None
        if lines is not None:
            lines.close()
        if self._raw is not None:
            self._raw.close()
            self._raw = None

    @property
    def last_arrival_s(self) -> float | None:
        """Control-clock arrival of the latest record, None before the first."""
        with self._lock:
            return self._t_last

    @property
    def garbage_lines(self) -> int:
        return self._parser.garbage_lines

    @property
    def dropped_records(self) -> int:
        return self._parser.dropped

    def handle_line(self, line: bytes, t_rx_s: float) -> str | None:
        """Reader thread: feed the record parser; a completed record becomes a measurement."""
        rec = self._parser.feed_line(line, t_rx_s)
        if rec is not None:
            m = self._measurement(rec)
            if m is not None:
                with self._lock:
                    self._queue.append(m)
                    self._t_last = rec.t_arrival_s
                    self.records += 1
        return None

    def line_dropped(self) -> None:
        self._parser.line_dropped()

    def connection_lost(self, exc: Exception) -> None:
        """Reader thread: the port failed. PortLost for `poll` from now on, and the port tried
        again with the backoff in a thread of its own (a transport given by the caller is not
        reopened)."""
        error = port_failure("SPS930", self.url, "read", exc)
        with self._lock:
            self._error = error
        log.error("%s", error)
        if self._given_transport is None and self.backoff.attempts > 0 \
                and not self._stopped.is_set():
            threading.Thread(target=self._reconnect, args=(error,), name="sps930-reconnect",
                             daemon=True).start()

    def _reconnect(self, problem: str) -> None:
        lines = self._lines
        if lines is not None:
            lines.close()  # the failed port (its reader has returned)

        def report(text: str) -> None:
            log.warning("%s", text)
            with self._lock:
                self.state = self._error = text
            if self._raw is not None:
                self._raw.write("EV", text)

        try:
            retry_with_backoff(self._reopen, ports=[self.url], backoff=self.backoff,
                               wait=self._stopped.wait, report=report, problem=problem)
        except ReconnectCancelled:
            return
        except InstrumentError as exc:  # gave up: PortLost says so from now on
            report(str(exc))
            return
        log.warning("SPS930: reconnected on %s", self.url)
        with self._lock:
            self.state = f"reconnected on {self.url}"
            self._error = None
            self.reconnects += 1

    def _reopen(self) -> None:
        if self._stopped.is_set():
            raise ReconnectCancelled()
        self._listen()
        if self._stopped.is_set():  # stopped while the port was being opened
            lines, self._lines = self._lines, None
            if lines is not None:
                lines.close()
            raise ReconnectCancelled()

    def _measurement(self, rec: Record) -> Measurement | None:
        s = self.settings
        e, n, h = record_position(rec, s)
        t_meas = rec.t_arrival_s - s.latency_s
        inst_ms = None
        if s.time_label is not None and s.time_label in rec.values:
            try:
                t_inst = self._time_map.unwrap(parse_time_of_day_s(rec.values[s.time_label],
                                                                  s.time_format))
            except ValueError:
                log.warning("SPS930: unreadable time %r; using arrival time",
                            rec.values[s.time_label])
            else:
                t_meas = self._time_map.map(t_inst, rec.t_arrival_s)
                inst_ms = t_inst * 1000.0
        return Measurement(t_meas_s=t_meas, t_arrival_s=rec.t_arrival_s, e_m=e, n_m=n, h_m=h,
                           instrument_time_ms=inst_ms, rc=0, source=self.kind)
