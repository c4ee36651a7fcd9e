"""Writing a session: `SessionWriter` (the control thread enqueues, one writer thread does the
I/O) and the append-only CSV file it writes rows to.

Rows are flushed to the OS as written (a killed process keeps them) and fsynced at least once a
second and at lap ends (a power cut keeps them). The control thread never waits on the disk.

Longer than 600 lines: the writer thread, its queue and every way its files can fail read best in one place.
"""

from __future__ import annotations

import csv
import errno
import io
import itertools
import os
import queue
import re
import shutil
import sys
import threading
import time
import uuid
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, TYPE_CHECKING

from ..files import atomic_write_text, dumps_json, utc_iso, utc_stamp
from ..interfaces import DozerError
from .liveness import process_identity
from .log import session_tap
from .provenance import git_revision, software_version
from .reader import count_rows, recompute_summary, summary_total
from .schema import (
    EVENTS,
    FINAL_STATUSES,
    MANIFEST,
    MEASUREMENT_COLUMNS,
    MEASUREMENTS,
    RESERVED_FILES,
    SAMPLE_COLUMNS,
    SAMPLES,
    SCHEMA_VERSION,
    SUMMARY,
    SessionError,
    describe_columns,
    format_value,
)
from .unclosed import keep_stop_record

if TYPE_CHECKING:
    from ..interfaces import Measurement

FSYNC_PERIOD_S = 1.0
# Disk space a session holds back from its start (as a hidden file) and gives up when its last
# files do not fit: a full disk still gets the final manifest, with the real reason, and the
# summary. Both are a few kB; the atomic replacement needs room for the new copy beside the old.
SPACE_RESERVE = ".space-reserve"
SPACE_RESERVE_BYTES = 64 * 1024
_NO_SPACE = (errno.ENOSPC, errno.EDQUOT)
WRITER_PERIOD_S = 0.05  # the writer thread looks for new rows this often,
WAKE_ROWS = 256  # and at once when this many rows wait (a fast run meets a write error early)


def _safe_label(label: str) -> str:
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", label.strip()).strip("._")
    return s[:60] or "session"


_PLAIN_CELLS = frozenset({float, int, str})  # types whose str() is the CSV cell (NaN aside)
_EMPTY_CELLS = itertools.repeat("")  # the default of every column's row.get (never exhausted)


class Disk:
    """How a session writer reaches the file system: files opened for appending, files replaced
    atomically, and the space reserve. The one place a test swaps for a disk that fails (full,
    read-only)."""

    def open_append(self, path: Path) -> IO[str]:
        return open(path, "a", encoding="utf-8", newline="")

    def replace(self, path: Path, text: str) -> None:
        atomic_write_text(path, text)

    def reserve(self, path: Path, size: int) -> None:
        """Take `size` bytes of disk space as file `path` (zeros, really written, not sparse)."""
        with open(path, "wb") as fh:
            fh.write(bytes(size))

    def remove(self, path: Path) -> None:
        path.unlink(missing_ok=True)


LOCAL_DISK = Disk()

# what to do about a write error, by errno (the first error of a session decides)
_WRITE_ADVICE = {
    errno.ENOSPC: "Free disk space or choose another --sessions-dir",
    errno.EDQUOT: "Free disk space (the disk quota is used up) or choose another --sessions-dir",
    errno.EFBIG: "The file grew past the size this system allows: choose another --sessions-dir",
    errno.EROFS: "The disk is read-only: choose another --sessions-dir",
    errno.EACCES: "The session folder is not writable: check its permissions or choose another "
                  "--sessions-dir",
    errno.EPERM: "The session folder is not writable: check its permissions or choose another "
                 "--sessions-dir",
    errno.ENOENT: "The session folder was removed or its disk unmounted: nothing more of this "
                  "session reaches the disk; its summary is kept in memory",
    errno.EIO: "The disk reported an I/O error: check it, or choose another --sessions-dir",
}


def write_advice(errno_: int | None) -> str:
    """What the operator can do about a session write error with this errno."""
    return _WRITE_ADVICE.get(errno_, "Check the disk, or choose another --sessions-dir")


class _Appender:
    """An append-only text file: text is buffered, then handed to the OS by `flush`; `lines`
    counts the lines handed over. After its first write error the file takes nothing more: what
    the failed write left with the OS is unknown, and text appended after it could splice half
    a line into a wrong but parseable row. (What the OS kept is contiguous, so a reader drops at
    most a partial last line.)"""

    def __init__(self, path: Path, disk: Disk) -> None:
        self.path = path
        self.fh = disk.open_append(path)
        self._buf = io.StringIO()
        self._pending = 0  # lines in _buf
        self.lines = 0
        self.failed = False

    @property
    def closed(self) -> bool:
        return self.fh.closed

    def write(self, text: str) -> None:
        """Buffer one line (`text` ends in a newline)."""
        self._buf.write(text)
        self._pending += 1

    def flush(self) -> None:
        text, pending = self._buf.getvalue(), self._pending
        if text:
            self._buf.seek(0)
            self._buf.truncate()
            self._pending = 0
        if self.failed:
            return
        try:
            if text:
                self.fh.write(text)
            self.fh.flush()
        except BaseException:
            self.failed = True
            raise
        self.lines += pending

    def sync(self) -> None:
        self.flush()
        if not self.failed:
            try:
                os.fsync(self.fh.fileno())
            except BaseException:
                self.failed = True
                raise

    def close(self) -> None:
        if self.fh.closed:
            return
        try:
            self.sync()
        finally:
            try:
                self.fh.close()
            except OSError:
                if not self.failed:
                    raise


class _CsvAppender(_Appender):
    """An append-only CSV file; each row is flushed to the OS as it is written. `rows` counts
    the rows handed to the OS (a row whose write failed is not counted)."""

    def __init__(self, path: Path, columns: list[str], disk: Disk = LOCAL_DISK) -> None:
        super().__init__(path, disk)
        self.columns = list(columns)
        self._known = set(self.columns)
        self._separators = len(self.columns) - 1
        self._csv = csv.writer(self._buf, lineterminator="\n")
        self.unknown_keys: set[str] = set()
        if self.fh.tell() == 0:
            self._csv.writerow(self.columns)  # the header: not a row
            self.flush()

    @property
    def rows(self) -> int:
        return self.lines

    def append(self, row: dict) -> set[str]:
        """Buffer one row (written to the OS by the next `flush`); returns the keys of `row`
        that are not columns, first sightings only."""
        # When every cell is a float, int or str, its str() is its `format_value` (a float's str
        # is its repr), NaN aside: one join instead of a call per cell. A missing key is "".
        values = list(map(row.get, self.columns, _EMPTY_CELLS))
        plain = set(map(type, values)) <= _PLAIN_CELLS
        line = ",".join(map(str if plain else format_value, values))
        if plain and "nan" in line:  # a NaN (or a text holding "nan"): cell by cell
            line = ",".join(map(format_value, values))
        # csv.writer quotes a cell holding a comma, a quote or a line break (substring scans:
        # a tenth of the time of a regex character class on a 400-byte line)
        if (line.count(",") == self._separators and '"' not in line and "\n" not in line
                and "\r" not in line):
            self._buf.write(line)
            self._buf.write("\n")
        else:  # csv.writer only for a line that needs quoting
            self._csv.writerow(list(map(format_value, values)))
        self._pending += 1
        if len(row) > len(self._known) or not row.keys() <= self._known:
            new = set(row) - self._known - self.unknown_keys
            self.unknown_keys |= new
            return new
        return set()


class _NoFile:
    """Stands in for the per-cycle files of a summary-only session: takes nothing, writes nothing."""

    rows = lines = 0
    closed = True
    failed = False

    def append(self, row: dict) -> set[str]:
        return set()

    def write(self, text: str) -> None:
        pass

    def flush(self) -> None:
        pass

    def sync(self) -> None:
        pass

    def close(self) -> None:
        pass


class SessionWriter:
    """Writes one session folder. `sample`, `measurement`, `event`, `lap_end`, `write_file` and
    `update_manifest` only enqueue (safe from the control thread); one writer thread does the I/O.

    The constructor creates the folder and writes the files' headers and the "running" manifest
    synchronously, so it must be called before the control loop starts. `error` is the first I/O
    error of the writer thread (None while all is well): the runner should check it and stop.

    `per_cycle_files=False` (big sweeps): no samples.csv, measurements.csv or events.jsonl, only
    the manifest and the summary the runner hands to `close` (rows and events are dropped).
    `disk`: how the files are reached (tests pass one that fails, to rehearse a full disk).
    While it is open, the project's warnings and errors are `log` events (core/session/log.py),
    with `t_s` from `clock` (the run's control clock; null without one).
    """

    def __init__(self, sessions_dir: str | os.PathLike, label: str, manifest: dict | None = None,
                 sample_columns: list[str] = SAMPLE_COLUMNS,
                 measurement_columns: list[str] = MEASUREMENT_COLUMNS,
                 per_cycle_files: bool = True, disk: Disk = LOCAL_DISK,
                 clock: Callable[[], float] | None = None) -> None:
        self.per_cycle_files = per_cycle_files
        self._disk = disk
        sessions_dir = Path(sessions_dir)
        created = datetime.now(UTC)
        self.session_id = str(uuid.uuid4())
        self.path = self._make_folder(sessions_dir, created, label)
        proc = process_identity()
        base = {
            "schema_version": SCHEMA_VERSION,
            "session_id": self.session_id,
            "label": label,
            "created_utc": utc_iso(created),
            "software_version": software_version(),
            "git_revision": git_revision(),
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
        if not per_cycle_files:
            self._manifest["files"] = {SUMMARY: self._manifest["files"][SUMMARY]}
            self._manifest["columns"] = {}
        self._samples = self._measurements = self._events = _NoFile()
        try:
            if per_cycle_files:
                self._samples = _CsvAppender(self.path / SAMPLES, sample_columns, disk)
                self._measurements = _CsvAppender(self.path / MEASUREMENTS, measurement_columns,
                                                  disk)
                self._events = _Appender(self.path / EVENTS, disk)
                disk.reserve(self.path / SPACE_RESERVE, SPACE_RESERVE_BYTES)
            disk.replace(self.path / MANIFEST, dumps_json(self._manifest, indent=2) + "\n")
        except OSError as exc:
            # the folder was made just now and holds nothing of value: a half-made one without
            # a manifest would only be listed as damaged
            for file in (self._samples, self._measurements, self._events):
                try:
                    file.close()
                except OSError:
                    pass
            shutil.rmtree(self.path, ignore_errors=True)
            raise SessionError(f"cannot write session folder {self.path}: "
                               f"{exc.strerror or exc}") from None
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._wake = threading.Event()  # set by close() so the writer does not wait out its period
        self._backlog = 0  # rows enqueued since the writer was last woken for them
        self._close_lock = threading.Lock()
        self._closed = False
        self.summary: dict | None = None  # the final summary, set by close()
        self._error: str | None = None
        self._error_errno: int | None = None
        self._error_count = 0
        self._last_sync = time.monotonic()
        self._dirty = False
        self._thread = threading.Thread(target=self._run, name=f"session-writer {self.path.name}",
                                        daemon=True)
        self._thread.start()
        self._log = session_tap(self.event, clock) if per_cycle_files else None

    @staticmethod
    def _make_folder(sessions_dir: Path, created: datetime, label: str) -> Path:
        stem = f"{utc_stamp(created)}_{_safe_label(label)}"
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
    def error_advice(self) -> str:
        """What the operator can do about `error` (by its errno)."""
        return write_advice(self._error_errno)

    @property
    def closed(self) -> bool:
        return self._closed

    def sample(self, row: dict) -> None:
        """Append a row to samples.csv (keys = column names; missing keys are empty cells)."""
        if not self.per_cycle_files:
            return
        self._queue.put(("sample", dict(row)))
        self._backlog += 1
        if self._backlog >= WAKE_ROWS:
            self._backlog = 0
            self._wake.set()

    def measurement(self, row: dict | Measurement) -> None:
        """Append a row to measurements.csv: a dict, or a Measurement (its fields by column)."""
        if not self.per_cycle_files:
            return
        if not isinstance(row, dict):
            row = {c: getattr(row, c, None) for c in self._measurements.columns}
        self._queue.put(("measurement", dict(row)))

    def event(self, kind: str, t_s: float | None, **fields) -> None:
        """Append {"t_s", "t_utc", "type": kind, **fields} to events.jsonl."""
        if not self.per_cycle_files:
            return
        self._queue.put(("event", {"t_s": t_s, "t_utc": utc_iso(), "type": kind, **fields}))

    def lap_end(self, lap: int, t_s: float) -> None:
        """Record the end of lap `lap`, set laps_completed in the manifest, fsync every file."""
        self._queue.put(("event", {"t_s": t_s, "t_utc": utc_iso(), "type": "lap_end",
                                   "lap": int(lap)}))
        self._queue.put(("lap_end", int(lap)))

    def write_file(self, name: str, text: str) -> None:
        """Write a companion file (trajectory.csv, calibration.json, config.toml) atomically."""
        if Path(name).name != name or name in RESERVED_FILES or name.startswith("."):
            raise ValueError(f"session file name {name!r} must be a plain file name other than "
                             f"{', '.join(RESERVED_FILES)}")
        self._queue.put(("file", name, text))

    def update_manifest(self, **fields) -> None:
        """Merge `fields` into the manifest and replace it atomically."""
        self._queue.put(("manifest", fields))

    def close(self, status: str, reason: str, summary: dict | None = None) -> tuple[str, str]:
        """Drain the queue, fsync and close the files, write summary.json (recomputed from
        samples.csv if `summary` is None) and the final manifest. Returns the status and reason
        recorded: "completed" only if every row reached the disk, else "aborted" with the first
        write error (one first met while draining the queue among them). A second call does
        nothing and returns what the first recorded."""
        if status not in FINAL_STATUSES:
            raise ValueError(f"session status must be one of {', '.join(FINAL_STATUSES)}, "
                             f"got {status!r}")
        with self._close_lock:
            if self._closed:
                return self._manifest.get("status", status), self._manifest.get("exit_reason",
                                                                               reason)
            self._closed = True
            if self._log is not None:  # records from now on are not this session's
                self._log.close()
            self._queue.put(("close",))
            self._wake.set()
            self._thread.join()  # its outcome (every row written or not) decides the status
            if status == "completed" and self._error is not None:
                status = "aborted"
                reason = (f"{reason}, but the session files could not all be written "
                          f"({self._error}). {self.error_advice}")
            # the run's summary (from memory) is what a caller prints, even when the disk
            # refused it; after a write error the rows on disk are fewer, and summary.json must
            # be the one of the rows beside it (as a reader recomputes it)
            on_disk = summary
            written = self._samples.rows
            if summary is None or (self._error is not None and self.per_cycle_files):
                written = count_rows(self.path / SAMPLES)
                try:
                    on_disk = recompute_summary(self.path, manifest=self._manifest)
                except (DozerError, OSError, ValueError) as exc:
                    on_disk = None
                    self._note_error(f"summary not computed: {exc}", exc)
            self.summary = summary if summary is not None else on_disk
            final = {
                "status": status,
                "exit_reason": reason,
                "ended_utc": utc_iso(),
                "samples_written": written,
                "measurements_written": self._measurements.rows,
                "events_written": self._events.lines,
                "writer_error": self._error,
                "writer_error_count": self._error_count,
                "total_rms_mm": summary_total(on_disk, "rms_mm"),
                "true_total_rms_mm": summary_total(on_disk, "true_rms_mm"),
            }
            if on_disk is not summary:  # what the run measured, beside what the files hold
                final["run_samples"] = (summary or {}).get("samples")
                final["run_total_rms_mm"] = summary_total(summary, "rms_mm")
            self._manifest.update(final)
            try:
                self._finish_files(on_disk)
            except SessionError as exc:  # kept elsewhere: neither "running" nor "crashed" later
                kept = keep_stop_record(self._manifest, self.path, str(exc))
                if kept is None:
                    raise
                raise SessionError(f"{exc}; how the run ended is kept in {kept} until the "
                                   f"folder is writable again and `dozer-tui sessions recover` "
                                   f"closes it") from None
            return status, reason

    def _finish_files(self, summary: dict | None) -> None:
        """summary.json and the final manifest; on a full disk the space reserve is given up
        and they are tried once more. SessionError if they still cannot be written."""
        reserve = self.path / SPACE_RESERVE
        for last_try in (False, True):
            try:
                if summary is not None:
                    self._disk.replace(self.path / SUMMARY, dumps_json(summary, indent=2) + "\n")
                self._disk.replace(self.path / MANIFEST,
                                   dumps_json(self._manifest, indent=2) + "\n")
                break
            except OSError as exc:
                if last_try or exc.errno not in _NO_SPACE or not reserve.exists():
                    why = ("the folder no longer exists" if not self.path.exists()
                           else exc.strerror or exc)
                    raise SessionError(f"cannot finish session {self.path}: {why}") from None
                self._remove_reserve()
        self._remove_reserve()

    def _remove_reserve(self) -> None:
        try:
            self._disk.remove(self.path / SPACE_RESERVE)
        except OSError:
            pass  # a folder that vanished or turned read-only keeps what it has

    # ------------------------------------------------------------------------- writer thread side

    def _describe(self, exc: BaseException) -> str:
        """One line for a writer-thread error: which file, what the system said."""
        if not isinstance(exc, OSError):
            return f"{self.path}: {type(exc).__name__}: {exc}"
        if exc.errno == errno.ENOENT and not self.path.exists():
            return f"the session folder {self.path} no longer exists"
        if not exc.filename:
            return f"{self.path}: {exc.strerror or exc}"
        name = Path(exc.filename).name
        if name.startswith("."):  # the temporary copy of an atomic replacement
            name = name[1:].split(".tmp-")[0]
        return f"{self.path}: {name}: {exc.strerror or exc}"

    def _note_error(self, message: str, exc: BaseException | None = None) -> None:
        self._error_count += 1
        if self._error is None:
            self._error = message
            self._error_errno = getattr(exc, "errno", None)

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
                        self._note_error(self._describe(exc), exc)
                    handled += 1
                if handled or closing:
                    try:
                        self._samples.flush()
                        self._measurements.flush()
                        self._events.flush()
                    except Exception as exc:  # noqa: BLE001
                        self._note_error(self._describe(exc), exc)
                if closing:
                    break
                if self._dirty and time.monotonic() - self._last_sync >= FSYNC_PERIOD_S:
                    self._sync()
                # sleep after a batch too: draining again at once would write and flush
                # nearly every row on its own while the control thread is fast (batch runs)
                self._wake.wait(WRITER_PERIOD_S)
                self._wake.clear()
        finally:
            for closer in (self._samples.close, self._measurements.close, self._events.close):
                try:
                    closer()
                except Exception as exc:  # noqa: BLE001
                    self._note_error(f"closing files: {self._describe(exc)}", exc)

    def _handle(self, item: tuple) -> None:
        kind = item[0]
        if kind == "sample":
            new = self._samples.append(item[1])
            self._dirty = True
            if new:
                self._write_event({"t_s": item[1].get("t_s"), "t_utc": utc_iso(),
                                   "type": "writer_warning",
                                   "message": f"{SAMPLES}: keys {sorted(new)} are not columns; "
                                              f"not recorded"})
        elif kind == "measurement":
            new = self._measurements.append(item[1])
            self._dirty = True
            if new:
                self._write_event({"t_s": None, "t_utc": utc_iso(), "type": "writer_warning",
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
            self._disk.replace(self.path / item[1], item[2])
        elif kind == "manifest":
            self._manifest.update(item[1])
            self._write_manifest()

    def _write_event(self, record: dict) -> None:
        self._events.write(dumps_json(record) + "\n")
        self._events.flush()
        self._dirty = True

    def _write_manifest(self) -> None:
        self._manifest["last_flushed_utc"] = utc_iso()
        self._disk.replace(self.path / MANIFEST, dumps_json(self._manifest, indent=2) + "\n")

    def _sync(self) -> None:
        self._samples.sync()
        self._measurements.sync()
        self._events.sync()
        self._last_sync = time.monotonic()
        self._dirty = False

