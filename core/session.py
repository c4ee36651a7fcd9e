"""Sessions on disk: a folder per run, written by one writer thread, readable without this program.

    <sessions>/<UTC yyyymmddTHHMMSSZ>_<label>[_n]/
      manifest.json      replaced atomically; status running | completed | aborted | crashed
      samples.csv        one row per control tick (columns and units in the manifest)
      measurements.csv   raw total-station positions: epoch, arrival time, instrument time
      events.jsonl       one JSON object per line: {"t_s", "t_utc", "type", ...}
      summary.json       per-segment RMS (core.analysis.summary_from_columns layout)
      ...                copies written with write_file (trajectory.csv, calibration.json, ...)

CSV: "," delimiter, "." decimals, UTF-8 without BOM, "\\n" line ends, one header row, no comments;
floats at full precision (repr), empty cells for None/NaN, booleans as 1/0. Rows are flushed to the
OS as written (a killed process keeps them) and fsynced at least once a second and at lap ends (a
power cut keeps them). The control thread only enqueues; it never waits on the disk.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import queue
import re
import socket
import sys
import threading
import time
import uuid
import zipfile
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from .analysis import summary_from_columns
from .interfaces import DozerError

SCHEMA_VERSION = 1
ENV_SESSIONS_DIR = "DOZER_TUI_SESSIONS"
STATUSES = ("running", "completed", "aborted", "crashed")
FINAL_STATUSES = ("completed", "aborted", "crashed")

MANIFEST = "manifest.json"
SAMPLES = "samples.csv"
MEASUREMENTS = "measurements.csv"
EVENTS = "events.jsonl"
SUMMARY = "summary.json"
_RESERVED_FILES = (MANIFEST, SAMPLES, MEASUREMENTS, EVENTS, SUMMARY)

FSYNC_PERIOD_S = 1.0
WRITER_PERIOD_S = 0.05  # the writer thread looks for new rows this often

# name, unit, description. Units "1" = dimensionless, "-" = text / flag.
SAMPLE_COLUMN_INFO: list[tuple[str, str, str]] = [
    ("t_s", "s", "control-clock time of the tick (monotonic or simulated)"),
    ("lap", "1", "lap number, 1 = first lap; 0 = before the first lap"),
    ("segment", "-", "segment type at the station: straight, clothoid or circle"),
    ("station_m", "m", "arc length of the projection onto the reference trajectory"),
    ("meas_e_m", "m", "last measured prism Easting"),
    ("meas_n_m", "m", "last measured prism Northing"),
    ("lat_dev_mm", "mm", "lateral deviation of the measured prism, + = left of travel"),
    ("p", "1", "steering parameter p = 100 v_right / v_left"),
    ("v_left_mps", "m/s", "commanded left track speed"),
    ("v_right_mps", "m/s", "commanded right track speed"),
    ("u_left_v", "V", "left remote-control voltage"),
    ("u_right_v", "V", "right remote-control voltage"),
    ("filt_e_m", "m", "Kalman-filtered prism Easting"),
    ("filt_n_m", "m", "Kalman-filtered prism Northing"),
    ("filt_heading_rad", "rad", "filtered heading, counter-clockwise from +Easting"),
    ("filt_used", "-", "1 if the filtered state drove the controller, 0 if the raw position"),
    ("p_ff", "1", "pre-control (feed-forward) part of p"),
    ("p_fb", "1", "PID (feedback) part of p"),
    ("ctrl_lat_dev_mm", "mm", "lateral deviation of the guided point the controller acts on"),
    ("meas_age_s", "s", "age of the newest measurement at the tick"),
    ("clipped", "-", "1 if a track speed was clipped to the maximum"),
    ("true_e_m", "m", "simulator truth: prism Easting"),
    ("true_n_m", "m", "simulator truth: prism Northing"),
    ("true_lat_dev_mm", "mm", "simulator truth: lateral deviation of the prism"),
]
SAMPLE_COLUMNS = [name for name, _, _ in SAMPLE_COLUMN_INFO]

MEASUREMENT_COLUMN_INFO: list[tuple[str, str, str]] = [
    ("t_meas_s", "s", "control-clock epoch the position refers to"),
    ("t_arrival_s", "s", "control-clock time the position reached the PC"),
    ("e_m", "m", "prism Easting"),
    ("n_m", "m", "prism Northing"),
    ("h_m", "m", "prism height"),
    ("instrument_time_ms", "ms", "instrument's own time stamp, if it sends one"),
    ("rc", "1", "instrument return code (GeoCOM RC), 0 = ok"),
    ("source", "-", "which instrument produced the position"),
]
MEASUREMENT_COLUMNS = [name for name, _, _ in MEASUREMENT_COLUMN_INFO]

# Columns kept as text when loading; every other column is read as float ("lap" as int).
TEXT_COLUMNS = frozenset({"segment", "source", "t_utc", "type", "label"})

_KNOWN_UNITS = {name: unit for name, unit, _ in SAMPLE_COLUMN_INFO + MEASUREMENT_COLUMN_INFO}
_KNOWN_DESCRIPTIONS = {name: d for name, _, d in SAMPLE_COLUMN_INFO + MEASUREMENT_COLUMN_INFO}
_SUFFIX_UNITS = (("_mps", "m/s"), ("_radps", "rad/s"), ("_mm", "mm"), ("_ms", "ms"), ("_m", "m"),
                 ("_s", "s"), ("_rad", "rad"), ("_deg", "deg"), ("_v", "V"), ("_hz", "Hz"))


class SessionError(DozerError):
    """A session folder or file is missing, unreadable or not writable; the message names it."""


# ----------------------------------------------------------------------------------- small helpers

def utc_now_iso() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def column_unit(name: str) -> str:
    """Unit of a column: from the tables above, else from the name's unit suffix, else ""."""
    if name in _KNOWN_UNITS:
        return _KNOWN_UNITS[name]
    for suffix, unit in _SUFFIX_UNITS:
        if name.endswith(suffix):
            return unit
    return ""


def describe_columns(names: list[str]) -> list[dict]:
    return [{"name": n, "unit": column_unit(n),
             "dtype": "text" if n in TEXT_COLUMNS else ("int" if n == "lap" else "float"),
             "description": _KNOWN_DESCRIPTIONS.get(n, "")} for n in names]


def format_value(value: Any) -> str:
    """One CSV cell: full-precision float, "" for None/NaN, 1/0 for booleans."""
    kind = type(value)
    if kind is float:  # the common case, first
        return repr(value) if value == value else ""
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return "1" if value else "0"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        x = float(value)
        return "" if math.isnan(x) else repr(x)
    return str(value)


def _jsonable(value: Any) -> Any:
    """Plain JSON data: numpy scalars/arrays to Python, tuples to lists, NaN/inf to null."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return [_jsonable(v) for v in value.tolist()]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        x = float(value)
        return x if math.isfinite(x) else None
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "__dataclass_fields__"):
        from dataclasses import asdict
        return _jsonable(asdict(value))
    return str(value)


def _dumps(value: Any, indent: int | None = None) -> str:
    return json.dumps(_jsonable(value), indent=indent, ensure_ascii=False, allow_nan=False)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_text(path: Path, text: str) -> None:
    """Write `text` to `path` so readers see the old or the new file, never half of one."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{threading.get_ident()}")
    try:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    _fsync_dir(path.parent)


def _safe_label(label: str) -> str:
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", label.strip()).strip("._")
    return s[:60] or "session"


def software_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("dozer-tui")
    except PackageNotFoundError:
        return "0+unknown"


def _git_revision() -> str | None:
    """Commit of the source tree this module runs from, read from .git without running git."""
    git = Path(__file__).resolve().parent.parent / ".git"
    try:
        head = (git / "HEAD").read_text().strip()
        if not head.startswith("ref: "):
            return head or None
        ref = head[5:]
        ref_file = git / ref
        if ref_file.exists():
            return ref_file.read_text().strip() or None
        for line in (git / "packed-refs").read_text().splitlines():
            if line.endswith(" " + ref):
                return line.split()[0]
    except OSError:
        pass
    return None


def _boot_id() -> str | None:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return None


def _process_start_ticks(pid: int) -> int | None:
    """Start time of a process in clock ticks since boot (Linux), to tell a reused pid apart."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    try:
        return int(stat[stat.rindex(")") + 2:].split()[19])  # field 22, after "pid (comm)"
    except (ValueError, IndexError):
        return None


def _process_identity() -> dict:
    return {"pid": os.getpid(), "host": socket.gethostname(), "boot_id": _boot_id(),
            "start_ticks": _process_start_ticks(os.getpid())}


def _writer_alive(manifest: dict) -> bool | None:
    """Is the process that wrote this manifest still running? None: cannot tell (another host)."""
    proc = manifest.get("process") or {}
    pid = proc.get("pid", manifest.get("pid"))
    host = proc.get("host", manifest.get("host"))
    if host and host != socket.gethostname():
        return None
    if not isinstance(pid, int) or pid <= 0:
        return False
    boot = proc.get("boot_id")
    if boot and _boot_id() and boot != _boot_id():
        return False  # written before a reboot
    if pid == os.getpid():
        ticks = proc.get("start_ticks")
        return ticks is None or ticks == _process_start_ticks(pid)
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # exists, belongs to someone else
    except OSError:
        return False
    ticks = proc.get("start_ticks")
    now_ticks = _process_start_ticks(pid)
    if ticks is not None and now_ticks is not None and ticks != now_ticks:
        return False  # the pid was reused by another process
    if _is_zombie(pid):
        return False
    return True


def _is_zombie(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat[stat.rindex(")") + 2] in "ZX"
    except (OSError, ValueError, IndexError):
        return False


# ------------------------------------------------------------------------------------ sessions dir

def resolve_sessions_dir(cli_value: str | os.PathLike | None = None) -> Path:
    """The sessions folder: CLI value, else $DOZER_TUI_SESSIONS, else ./sessions. Created if needed;
    SessionError naming the path if it cannot be created or written."""
    if cli_value:
        raw, origin = str(cli_value), "--sessions-dir"
    elif os.environ.get(ENV_SESSIONS_DIR):
        raw, origin = os.environ[ENV_SESSIONS_DIR], f"${ENV_SESSIONS_DIR}"
    else:
        raw, origin = "sessions", "default"
    path = Path(raw).expanduser()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise SessionError(f"sessions folder {path} ({origin}) exists but is not a folder") \
            from None
    except OSError as exc:
        raise SessionError(f"cannot create sessions folder {path} ({origin}): "
                           f"{exc.strerror or exc}") from None
    if not path.is_dir():
        raise SessionError(f"sessions folder {path} ({origin}) is not a folder")
    probe = path / f".write-test-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise SessionError(f"sessions folder {path} ({origin}) is not writable: "
                           f"{exc.strerror or exc}") from None
    return path.resolve()


# ------------------------------------------------------------------------------------------ writer

_NEEDS_QUOTING = re.compile(r'["\r\n]')


class _CsvAppender:
    """An append-only CSV file; each row is flushed to the OS as it is written."""

    def __init__(self, path: Path, columns: list[str]) -> None:
        self.path = path
        self.columns = list(columns)
        self._known = set(self.columns)
        self._separators = len(self.columns) - 1
        self.fh = open(path, "a", encoding="utf-8", newline="")
        self._buf = io.StringIO()
        self._csv = csv.writer(self._buf, lineterminator="\n")
        self.rows = 0
        self.unknown_keys: set[str] = set()
        if self.fh.tell() == 0:
            self._write_line(self.columns)

    def _write_line(self, cells: list[str]) -> None:
        self._csv.writerow(cells)
        self.flush()

    def append(self, row: dict) -> set[str]:
        """Buffer one row (written to the OS by the next `flush`); returns the keys of `row`
        that are not columns, first sightings only."""
        # floats (nearly every cell) inline; csv.writer only for a line that needs quoting
        cells = [(repr(v) if v == v else "") if type(v) is float else format_value(v)
                 for v in map(row.get, self.columns)]
        line = ",".join(cells)
        if line.count(",") == self._separators and not _NEEDS_QUOTING.search(line):
            self._buf.write(line)
            self._buf.write("\n")
        else:
            self._csv.writerow(cells)
        self.rows += 1
        if len(row) > len(self._known) or not row.keys() <= self._known:
            new = set(row) - self._known - self.unknown_keys
            self.unknown_keys |= new
            return new
        return set()

    def flush(self) -> None:
        text = self._buf.getvalue()
        if text:
            self.fh.write(text)
            self._buf.seek(0)
            self._buf.truncate()
        self.fh.flush()

    def sync(self) -> None:
        self.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        if not self.fh.closed:
            try:
                self.sync()
            finally:
                self.fh.close()


class SessionWriter:
    """Writes one session folder. `sample`, `measurement`, `event`, `lap_end`, `write_file` and
    `update_manifest` only enqueue (safe from the control thread); one writer thread does the I/O.

    The constructor creates the folder and writes the files' headers and the "running" manifest
    synchronously, so it must be called before the control loop starts. `error` is the first I/O
    error of the writer thread (None while all is well): the runner should check it and stop.
    """

    def __init__(self, sessions_dir: str | os.PathLike, label: str, manifest: dict | None = None,
                 sample_columns: list[str] = SAMPLE_COLUMNS,
                 measurement_columns: list[str] = MEASUREMENT_COLUMNS) -> None:
        sessions_dir = Path(sessions_dir)
        created = datetime.now(timezone.utc)
        self.session_id = str(uuid.uuid4())
        self.path = self._make_folder(sessions_dir, created, label)
        proc = _process_identity()
        base = {
            "schema_version": SCHEMA_VERSION,
            "session_id": self.session_id,
            "label": label,
            "created_utc": created.strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
            "software_version": software_version(),
            "git_revision": _git_revision(),
            "python": sys.version.split()[0],
            "pid": proc["pid"],
            "host": proc["host"],
            "process": proc,
        }
        self._manifest: dict = {**base, **(manifest or {})}
        for key in ("schema_version", "session_id", "created_utc", "pid", "host", "process"):
            self._manifest[key] = base[key]  # identity of the run: the caller cannot override it
        self._manifest.update({
            "status": "running",
            "exit_reason": None,
            "ended_utc": None,
            "laps_completed": 0,
            "files": {SAMPLES: "loop samples, one row per control tick",
                      MEASUREMENTS: "raw total-station positions as received",
                      EVENTS: "event log, one JSON object per line",
                      SUMMARY: "per-segment RMS of the lateral deviation (written at the end)"},
            "columns": {SAMPLES: describe_columns(list(sample_columns)),
                        MEASUREMENTS: describe_columns(list(measurement_columns))},
        })
        try:
            self._samples = _CsvAppender(self.path / SAMPLES, sample_columns)
            self._measurements = _CsvAppender(self.path / MEASUREMENTS, measurement_columns)
            self._events = open(self.path / EVENTS, "a", encoding="utf-8", newline="")
            atomic_write_text(self.path / MANIFEST, _dumps(self._manifest, indent=2) + "\n")
        except OSError as exc:
            raise SessionError(f"cannot write session folder {self.path}: "
                               f"{exc.strerror or exc}") from None
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._wake = threading.Event()  # set by close() so the writer does not wait out its period
        self._close_lock = threading.Lock()
        self._closed = False
        self._error: str | None = None
        self._error_count = 0
        self._events_written = 0
        self._last_sync = time.monotonic()
        self._dirty = False
        self._thread = threading.Thread(target=self._run, name=f"session-writer {self.path.name}",
                                        daemon=True)
        self._thread.start()

    @staticmethod
    def _make_folder(sessions_dir: Path, created: datetime, label: str) -> Path:
        stem = f"{created.strftime('%Y%m%dT%H%M%SZ')}_{_safe_label(label)}"
        try:
            sessions_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SessionError(f"cannot create sessions folder {sessions_dir}: "
                               f"{exc.strerror or exc}") from None
        for n in range(1, 1000):
            path = sessions_dir / (stem if n == 1 else f"{stem}_{n}")
            try:
                path.mkdir()
                return path
            except FileExistsError:
                continue
            except OSError as exc:
                raise SessionError(f"cannot create session folder {path}: "
                                   f"{exc.strerror or exc}") from None
        raise SessionError(f"too many sessions named {stem} in {sessions_dir}")

    # -------------------------------------------------------------- control-thread side (enqueue)

    @property
    def error(self) -> str | None:
        return self._error

    @property
    def closed(self) -> bool:
        return self._closed

    def sample(self, row: dict) -> None:
        """Append a row to samples.csv (keys = column names; missing keys are empty cells)."""
        self._queue.put(("sample", dict(row)))

    def measurement(self, row) -> None:
        """Append a row to measurements.csv: a dict or a core.interfaces.Measurement."""
        if not isinstance(row, dict):
            row = {c: getattr(row, c, None) for c in self._measurements.columns}
        self._queue.put(("measurement", dict(row)))

    def event(self, kind: str, t_s: float | None, **fields) -> None:
        """Append {"t_s", "t_utc", "type": kind, **fields} to events.jsonl."""
        self._queue.put(("event", {"t_s": t_s, "t_utc": utc_now_iso(), "type": kind, **fields}))

    def lap_end(self, lap: int, t_s: float) -> None:
        """Record the end of lap `lap`, set laps_completed in the manifest, fsync every file."""
        self._queue.put(("event", {"t_s": t_s, "t_utc": utc_now_iso(), "type": "lap_end",
                                   "lap": int(lap)}))
        self._queue.put(("lap_end", int(lap)))

    def write_file(self, name: str, text: str) -> None:
        """Write a companion file (trajectory.csv, calibration.json, config.toml) atomically."""
        if Path(name).name != name or name in _RESERVED_FILES or name.startswith("."):
            raise ValueError(f"session file name {name!r} must be a plain file name other than "
                             f"{', '.join(_RESERVED_FILES)}")
        self._queue.put(("file", name, text))

    def update_manifest(self, **fields) -> None:
        """Merge `fields` into the manifest and replace it atomically."""
        self._queue.put(("manifest", fields))

    def close(self, status: str, reason: str, summary: dict | None = None) -> None:
        """Drain the queue, fsync and close the files, write summary.json (recomputed from
        samples.csv if `summary` is None) and the final manifest. A second call does nothing."""
        if status not in FINAL_STATUSES:
            raise ValueError(f"session status must be one of {', '.join(FINAL_STATUSES)}, "
                             f"got {status!r}")
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
            self._queue.put(("close",))
            self._wake.set()
            self._thread.join()
            if summary is None:
                try:
                    summary = recompute_summary(self.path,
                                                manifest_excluded_laps(self._manifest))
                except (DozerError, OSError, ValueError) as exc:
                    summary = None
                    self._note_error(f"summary not computed: {exc}")
            final = {
                "status": status,
                "exit_reason": reason,
                "ended_utc": utc_now_iso(),
                "samples_written": self._samples.rows,
                "measurements_written": self._measurements.rows,
                "events_written": self._events_written,
                "writer_error": self._error,
                "writer_error_count": self._error_count,
            }
            if summary is not None:
                final["total_rms_mm"] = _all_total(summary, "rms_mm")
                final["true_total_rms_mm"] = _all_total(summary, "true_rms_mm")
            self._manifest.update(final)
            try:
                if summary is not None:
                    atomic_write_text(self.path / SUMMARY, _dumps(summary, indent=2) + "\n")
                atomic_write_text(self.path / MANIFEST, _dumps(self._manifest, indent=2) + "\n")
            except OSError as exc:
                raise SessionError(f"cannot finish session {self.path}: "
                                   f"{exc.strerror or exc}") from None

    # ------------------------------------------------------------------------- writer thread side

    def _note_error(self, message: str) -> None:
        self._error_count += 1
        if self._error is None:
            self._error = message

    def _run(self) -> None:
        try:
            while True:
                # Drain in batches on a short sleep rather than blocking in get(): a blocked
                # getter is woken by every put(), and that hand-over of the GIL costs the
                # control thread about 0.3 ms per row. Rows reach the OS within WRITER_PERIOD_S
                # (one write and flush per batch), fsync follows at least once a second.
                closing = False
                handled = 0
                while True:
                    try:
                        item = self._queue.get_nowait()
                    except queue.Empty:
                        break
                    if item[0] == "close":
                        closing = True
                        break
                    try:
                        self._handle(item)
                    except Exception as exc:  # noqa: BLE001 - outlive a bad row or a full disk
                        self._note_error(f"{self.path}: {type(exc).__name__}: {exc}")
                    handled += 1
                if handled or closing:
                    try:
                        self._samples.flush()
                        self._measurements.flush()
                        self._events.flush()
                    except Exception as exc:  # noqa: BLE001
                        self._note_error(f"{self.path}: {type(exc).__name__}: {exc}")
                if closing:
                    break
                if self._dirty and time.monotonic() - self._last_sync >= FSYNC_PERIOD_S:
                    self._sync()
                if not handled:
                    self._wake.wait(WRITER_PERIOD_S)
                    self._wake.clear()
        finally:
            for closer in (self._samples.close, self._measurements.close, self._close_events):
                try:
                    closer()
                except Exception as exc:  # noqa: BLE001
                    self._note_error(f"{self.path}: closing files: {exc}")

    def _handle(self, item: tuple) -> None:
        kind = item[0]
        if kind == "sample":
            new = self._samples.append(item[1])
            self._dirty = True
            if new:
                self._write_event({"t_s": item[1].get("t_s"), "t_utc": utc_now_iso(),
                                   "type": "writer_warning",
                                   "message": f"{SAMPLES}: keys {sorted(new)} are not columns; "
                                              f"not recorded"})
        elif kind == "measurement":
            new = self._measurements.append(item[1])
            self._dirty = True
            if new:
                self._write_event({"t_s": None, "t_utc": utc_now_iso(), "type": "writer_warning",
                                   "message": f"{MEASUREMENTS}: keys {sorted(new)} are not "
                                              f"columns; not recorded"})
        elif kind == "event":
            self._write_event(item[1])
        elif kind == "lap_end":
            self._manifest["laps_completed"] = max(int(self._manifest.get("laps_completed") or 0),
                                                   item[1])
            self._sync()
            self._write_manifest()
        elif kind == "file":
            atomic_write_text(self.path / item[1], item[2])
        elif kind == "manifest":
            self._manifest.update(item[1])
            self._write_manifest()

    def _write_event(self, record: dict) -> None:
        self._events.write(_dumps(record) + "\n")
        self._events.flush()
        self._events_written += 1
        self._dirty = True

    def _write_manifest(self) -> None:
        self._manifest["last_flushed_utc"] = utc_now_iso()
        atomic_write_text(self.path / MANIFEST, _dumps(self._manifest, indent=2) + "\n")

    def _sync(self) -> None:
        self._samples.sync()
        self._measurements.sync()
        self._events.flush()
        os.fsync(self._events.fileno())
        self._last_sync = time.monotonic()
        self._dirty = False

    def _close_events(self) -> None:
        if not self._events.closed:
            try:
                self._events.flush()
                os.fsync(self._events.fileno())
            finally:
                self._events.close()


def _all_total(summary: dict | None, which: str):
    try:
        return summary[which]["all"]["total"]
    except (KeyError, TypeError):
        return None


# ------------------------------------------------------------------------------------------ reader

@dataclass
class Session:
    """A session read back from disk. Columns: float arrays, `lap` int (0 = none), text as str."""

    path: Path
    manifest: dict
    samples: dict[str, np.ndarray] = field(default_factory=dict)
    measurements: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[dict] = field(default_factory=list)
    summary: dict | None = None

    @property
    def status(self) -> str:
        return self.manifest.get("status", "")

    @property
    def n_samples(self) -> int:
        return len(self.samples.get("t_s", ())) if self.samples else 0


def _complete_text(path: Path) -> str:
    """File text up to its last newline: a partial last line (cut off by a kill) is dropped."""
    data = path.read_bytes()
    end = data.rfind(b"\n")
    data = data[:end + 1] if end >= 0 else b""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise SessionError(f"{path}: not UTF-8 text at byte {exc.start}") from None


def _column_array(name: str, values: list[str]) -> np.ndarray:
    if name in TEXT_COLUMNS:
        return np.array(values, dtype=str) if values else np.zeros(0, dtype=str)
    try:
        arr = np.array([v.strip() if v.strip() else "nan" for v in values], dtype=float)
    except ValueError:
        return np.array(values, dtype=str)  # not numeric: keep the text
    if name == "lap":
        return np.where(np.isfinite(arr), arr, 0).astype(int)
    return arr


def read_csv_columns(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A session CSV as columns; a partial last line is dropped, a malformed row names its line."""
    path = Path(path)
    if not path.exists():
        return {}
    try:
        text = _complete_text(path)
    except OSError as exc:
        raise SessionError(f"cannot read {path}: {exc.strerror or exc}") from None
    rows = list(csv.reader(io.StringIO(text)))
    if not rows:
        return {}
    header = rows[0]
    body = rows[1:]
    for i, row in enumerate(body, start=2):
        if len(row) != len(header):
            raise SessionError(f"{path}, line {i}: {len(row)} fields, the header has "
                               f"{len(header)}")
    cols = list(zip(*body)) if body else [()] * len(header)
    return {name: _column_array(name, list(values)) for name, values in zip(header, cols)}


def read_events(path: str | os.PathLike) -> list[dict]:
    path = Path(path)
    if not path.exists():
        return []
    try:
        text = _complete_text(path)
    except OSError as exc:
        raise SessionError(f"cannot read {path}: {exc.strerror or exc}") from None
    events = []
    for i, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise SessionError(f"{path}, line {i}: not JSON ({exc.msg})") from None
    return events


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SessionError(f"{path} does not exist") from None
    except json.JSONDecodeError as exc:
        raise SessionError(f"{path}, line {exc.lineno}: not valid JSON ({exc.msg})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SessionError(f"cannot read {path}: {exc}") from None


def read_manifest(path: str | os.PathLike) -> dict:
    """The manifest of session folder `path`; SessionError naming the folder if it is not one."""
    path = Path(path)
    if not path.is_dir():
        raise SessionError(f"{path} is not a folder (expected a session folder)")
    if not (path / MANIFEST).exists():
        raise SessionError(f"{path} is not a session folder (it has no {MANIFEST})")
    manifest = _read_json(path / MANIFEST)
    if not isinstance(manifest, dict) or "status" not in manifest:
        raise SessionError(f"{path / MANIFEST} is not a session manifest (no status)")
    return manifest


def load_session(path: str | os.PathLike) -> Session:
    """Read a session folder: manifest, samples, measurements, events, summary (None if absent)."""
    path = Path(path)
    manifest = read_manifest(path)
    summary = _read_json(path / SUMMARY) if (path / SUMMARY).exists() else None
    return Session(path=path, manifest=manifest, samples=read_csv_columns(path / SAMPLES),
                   measurements=read_csv_columns(path / MEASUREMENTS),
                   events=read_events(path / EVENTS), summary=summary)


def manifest_excluded_laps(manifest: dict):
    if manifest.get("excluded_laps") is not None:
        return manifest["excluded_laps"]
    run = ((manifest.get("config") or {}).get("run") or {})
    if run.get("excluded_laps") is not None:
        return run["excluded_laps"]
    return (1,)


def recompute_summary(path: str | os.PathLike, excluded_laps=None) -> dict:
    """The summary from samples.csv alone. Excluded laps: the argument, else the manifest
    (excluded_laps or config.run.excluded_laps), else (1,)."""
    path = Path(path)
    manifest = read_manifest(path)
    if excluded_laps is None:
        excluded_laps = manifest_excluded_laps(manifest)
    summary = summary_from_columns(read_csv_columns(path / SAMPLES), excluded_laps)
    summary["recomputed_from"] = SAMPLES
    return summary


# ---------------------------------------------------------------------------------------- recovery

def _truncate_partial_line(path: Path) -> int:
    """Cut a partial last line (no trailing newline); returns the number of bytes removed."""
    if not path.exists():
        return 0
    with open(path, "r+b") as fh:
        size = fh.seek(0, os.SEEK_END)
        if size == 0:
            return 0
        fh.seek(size - 1)
        if fh.read(1) == b"\n":
            return 0
        # Search backwards for the last newline in chunks.
        pos, keep = size, 0
        while pos > 0:
            start = max(0, pos - 65536)
            fh.seek(start)
            chunk = fh.read(pos - start)
            i = chunk.rfind(b"\n")
            if i >= 0:
                keep = start + i + 1
                break
            pos = start
        fh.truncate(keep)
        fh.flush()
        os.fsync(fh.fileno())
        return size - keep


def _session_folders(sessions_dir: Path) -> list[Path]:
    try:
        return sorted(p for p in sessions_dir.iterdir()
                      if p.is_dir() and (p / MANIFEST).is_file())
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise SessionError(f"cannot list sessions folder {sessions_dir}: "
                           f"{exc.strerror or exc}") from None


def recover_session(path: str | os.PathLike) -> dict:
    """Close one dead "running" session as crashed (no liveness check: see recover_crashed).

    Cuts partial last lines, recomputes summary.json from samples.csv, appends a "recovered"
    event, and replaces the manifest. Returns the new manifest.
    """
    path = Path(path)
    manifest = read_manifest(path)
    now = utc_now_iso()
    cut = {}
    for name in (SAMPLES, MEASUREMENTS, EVENTS):
        n = _truncate_partial_line(path / name)
        if n:
            cut[name] = n
    summary = recompute_summary(path)
    events = read_events(path / EVENTS)
    laps_done = max([int(e.get("lap", 0)) for e in events if e.get("type") == "lap_end"]
                    + [int(manifest.get("laps_completed") or 0)])
    try:
        last_write = max((path / n).stat().st_mtime for n in (SAMPLES, MEASUREMENTS, EVENTS)
                         if (path / n).exists())
        last_write_utc = datetime.fromtimestamp(last_write, timezone.utc).strftime(
            "%Y-%m-%dT%H:%M:%S.%fZ")
    except ValueError:
        last_write_utc = None
    reason = f"process ended without closing the session (recovered {now})"
    with open(path / EVENTS, "a", encoding="utf-8", newline="") as fh:
        fh.write(_dumps({"t_s": None, "t_utc": now, "type": "recovered", "reason": reason,
                         "partial_bytes_dropped": cut}) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    atomic_write_text(path / SUMMARY, _dumps(summary, indent=2) + "\n")
    manifest.update({
        "status": "crashed",
        "exit_reason": reason,
        "ended_utc": last_write_utc,
        "recovered_utc": now,
        "laps_completed": laps_done,
        "samples_written": summary["samples"],
        "partial_bytes_dropped": cut,
        "total_rms_mm": _all_total(summary, "rms_mm"),
        "true_total_rms_mm": _all_total(summary, "true_rms_mm"),
    })
    atomic_write_text(path / MANIFEST, _dumps(manifest, indent=2) + "\n")
    return manifest


def recover_crashed(sessions_dir: str | os.PathLike, other_hosts: bool = False) -> list[Path]:
    """Close as "crashed" every session still marked running whose writing process is gone.

    A session whose process is alive (this one included) is never touched. Sessions written on
    another host cannot be checked and are left alone unless `other_hosts` is true.
    Returns the folders that were closed.
    """
    recovered = []
    for path in _session_folders(Path(sessions_dir)):
        try:
            manifest = read_manifest(path)
        except SessionError:
            continue
        if manifest.get("status") != "running":
            continue
        alive = _writer_alive(manifest)
        if alive or (alive is None and not other_hosts):
            continue
        recover_session(path)
        recovered.append(path)
    return recovered


# ----------------------------------------------------------------------------------- listing/export

def _dig(d: Any, *keys, default=None):
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d


def session_info(path: str | os.PathLike) -> dict:
    """One row of the sessions list, from the manifest (and summary.json for the RMS)."""
    path = Path(path)
    m = read_manifest(path)
    traj = m.get("trajectory")
    if isinstance(traj, dict):
        traj = traj.get("name") or traj.get("id") or traj.get("source")
    traj = traj or _dig(m, "config", "run", "trajectory")
    total = m.get("total_rms_mm")
    true_total = m.get("true_total_rms_mm")
    if total is None and (path / SUMMARY).exists():
        try:
            summary = _read_json(path / SUMMARY)
            total = _all_total(summary, "rms_mm")
            true_total = _all_total(summary, "true_rms_mm")
        except SessionError:
            pass
    precontrol = m.get("precontrol", _dig(m, "config", "controller", "precontrol"))
    filt = m.get("filter") if isinstance(m.get("filter"), bool) else _dig(m, "config", "filter",
                                                                          "enabled")
    return {
        "path": path,
        "name": path.name,
        "label": m.get("label", ""),
        "created_utc": m.get("created_utc", ""),
        "status": m.get("status", ""),
        "exit_reason": m.get("exit_reason"),
        "trajectory": traj,
        "laps": m.get("laps_completed"),
        "precontrol": precontrol,
        "filter": filt,
        "sim_profile": m.get("sim_profile", _dig(m, "config", "run", "sim_profile")),
        "total_rms_mm": total,
        "true_total_rms_mm": true_total,
    }


def list_sessions(sessions_dir: str | os.PathLike) -> list[dict]:
    """Every session folder in `sessions_dir`, newest first; folders without a readable manifest
    are skipped."""
    rows = []
    for path in _session_folders(Path(sessions_dir)):
        try:
            rows.append(session_info(path))
        except SessionError:
            continue
    rows.sort(key=lambda r: (str(r["created_utc"] or ""), r["name"]), reverse=True)
    return rows


def export_session(path: str | os.PathLike, out_path: str | os.PathLike) -> Path:
    """A zip of the session folder (entries under the folder's name); returns the zip's path."""
    path = Path(path)
    read_manifest(path)
    out = Path(out_path)
    if out.suffix.lower() != ".zip":
        out = out.with_name(out.name + ".zip")
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for f in sorted(path.rglob("*")):
                if f.is_file() and f.resolve() not in (out.resolve(), tmp.resolve()) \
                        and not f.name.startswith("."):
                    zf.write(f, Path(path.name) / f.relative_to(path))
        os.replace(tmp, out)
    except OSError as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise SessionError(f"cannot write {out}: {exc.strerror or exc}") from None
    return out
