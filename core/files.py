"""What every file this program writes shares: atomic replacement (fsync of the file and its
folder), plain JSON from numpy values, and the UTC time stamps put in files and file names; and
what every file it reads shares: a byte limit that holds for devices and pipes too, and one
wording for a file that cannot be read."""

from __future__ import annotations

import io
import json
import math
import os
import stat
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, is_dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any

import numpy as np

from .interfaces import ConfigError


def _fsync_dir(path: Path) -> None:
    """Make a rename in `path` durable; a file system that cannot fsync a folder is let be."""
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


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], object]) -> Path:
    """Replace `path` with what `write(fh)` writes to a binary file, so that readers see the old
    or the new file, never half of one. The folder must exist. Returns the path."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{threading.get_ident()}")
    try:
        with open(tmp, "wb") as fh:
            write(fh)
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
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    return atomic_write(path, lambda fh: fh.write(data))


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """`text` as UTF-8, line ends as given."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def plain_json(value: Any) -> Any:
    """Plain JSON data: numpy scalars/arrays to Python, tuples to lists, NaN/inf to null (JSON
    has neither), paths and unknown objects to text, dataclasses to objects."""
    if isinstance(value, dict):
        return {str(k): plain_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return [plain_json(v) for v in value.tolist()]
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
    if is_dataclass(value) and not isinstance(value, type):
        return plain_json(asdict(value))
    return str(value)


def first_non_finite(value: Any, where: str = "") -> str | None:
    """`key.list[i].key = value` of the first number in JSON data (dicts, lists) that is not
    finite (NaN, Infinity, or 1e400 read as inf), None when every number is: Python's json
    reads them, JSON itself has none."""
    if isinstance(value, float):
        return None if math.isfinite(value) else f"{where or 'the value'} = {value!r}"
    items = (value.items() if isinstance(value, dict)
             else enumerate(value) if isinstance(value, list) else ())
    for key, item in items:
        found = first_non_finite(item, f"{where}[{key}]" if isinstance(key, int) else
                                 f"{where}.{key}" if where else str(key))
        if found is not None:
            return found
    return None


def dumps_json(value: Any, indent: int | None = None) -> str:
    """`value` as JSON text (through `plain_json`), non-ASCII characters kept as they are."""
    return json.dumps(plain_json(value), indent=indent, ensure_ascii=False, allow_nan=False)


def utc_iso(when: datetime | None = None, timespec: str = "microseconds") -> str:
    """ISO 8601 UTC time ending in Z, e.g. 2026-12-15T20:30:00.123456Z; now unless `when`.
    `timespec` as for datetime.isoformat ("seconds" drops the fraction)."""
    when = datetime.now(UTC) if when is None else when.astimezone(UTC)
    return when.isoformat(timespec=timespec).replace("+00:00", "Z")


def utc_stamp(when: datetime | None = None) -> str:
    """Compact UTC time for file and folder names, e.g. 20261215T203000Z; now unless `when`."""
    when = datetime.now(UTC) if when is None else when.astimezone(UTC)
    return when.strftime("%Y%m%dT%H%M%SZ")


class InputTooLarge(ConfigError):
    """A file read through `open_bounded` holds more than its reader accepts."""


class _Bounded(io.RawIOBase):
    """A file that yields at most `limit` bytes (and lines of at most `max_line` bytes): asked
    for more, it reads one byte past the limit and raises InputTooLarge. Its size on disk is
    never consulted: /dev/zero, a pipe or a link to either reports 0 and never ends."""

    def __init__(self, fh: IO[bytes], path: Path, limit: int, max_line: int | None,
                 what: str) -> None:
        self._fh, self._path, self._what = fh, path, what
        self._limit, self._max_line = limit, max_line
        self._count = 0
        self._line = 0  # bytes since the last line end

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        view = memoryview(buffer).cast("B")
        n = self._fh.readinto(view[:max(1, min(len(view), self._limit + 1 - self._count))])
        self._count += n
        if self._count > self._limit:
            raise InputTooLarge(f"{self._path}: more than {_size_text(self._limit)}, too much "
                                f"for {self._what}: is it one?")
        if self._max_line is not None and n:
            chunk = view[:n].tobytes()
            end = chunk.rfind(b"\n")
            self._line = self._line + n if end < 0 else n - end - 1
            if self._line > self._max_line:
                raise InputTooLarge(f"{self._path}: a line longer than "
                                    f"{_size_text(self._max_line)}: is it {self._what}?")
        return n

    def close(self) -> None:
        self._fh.close()
        super().close()


def _size_text(n: int) -> str:
    return f"{n / 2**20:g} MiB" if n >= 2**20 else f"{n / 2**10:g} KiB" if n >= 2**10 else f"{n} B"


def open_bounded(path: str | os.PathLike, limit_bytes: int, what: str, *, text: bool = False,
                 max_line_bytes: int | None = None, encoding: str = "utf-8") -> IO:
    """`path` opened for reading (binary, or text in `encoding` with `text`), reading at most
    `limit_bytes` + 1 bytes: InputTooLarge (a ConfigError naming the file and `what` it should
    be, e.g. "a config file") once it holds more, or a line longer than `max_line_bytes`. A pipe
    with no writer reads as empty instead of blocking. OSError as open() raises it."""
    path = Path(path)
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    try:
        if stat.S_ISDIR(os.fstat(fd).st_mode):
            raise IsADirectoryError(21, os.strerror(21), str(path))
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)  # O_NONBLOCK was for the open of a pipe only
        raw = open(fd, "rb", buffering=0, closefd=True)
    except BaseException:
        os.close(fd)
        raise
    fh = io.BufferedReader(_Bounded(raw, path, limit_bytes, max_line_bytes, what))
    return io.TextIOWrapper(fh, encoding=encoding) if text else fh


def read_bounded(path: str | os.PathLike, limit_bytes: int, what: str) -> bytes:
    """The bytes of `path`, read as `open_bounded` reads them (at most `limit_bytes` + 1)."""
    with open_bounded(path, limit_bytes, what) as fh:
        return fh.read()


@contextmanager
def reading(path: str | os.PathLike, kind: str, error: type[Exception] = ConfigError,
            missing: str = "") -> Iterator[None]:
    """Around the reading of `path`: an OSError raised in the block becomes `error` (a
    ConfigError, TrajectoryError, ...) in one line naming `kind` (e.g. "config file") and the
    path: "KIND PATH does not exist" (then `missing`, e.g. what would do instead), "KIND PATH
    is a folder, not a file", or "cannot read KIND PATH: reason"."""
    try:
        yield
    except FileNotFoundError:
        raise error(f"{kind} {path} does not exist{missing}") from None
    except IsADirectoryError:
        raise error(f"{kind} {path} is a folder, not a file") from None
    except OSError as exc:
        raise error(f"cannot read {kind} {path}: {exc.strerror or exc}") from None
