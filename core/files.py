"""What every file this program writes shares: atomic replacement (fsync of the file and its
folder), plain JSON from numpy values, and the UTC time stamps put in files and file names."""

from __future__ import annotations

import json
import math
import os
import threading
from collections.abc import Callable
from dataclasses import asdict, is_dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import IO, Any

import numpy as np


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


def dumps_json(value: Any, indent: int | None = None) -> str:
    """`value` as JSON text (through `plain_json`), non-ASCII characters kept as they are."""
    return json.dumps(plain_json(value), indent=indent, ensure_ascii=False, allow_nan=False)


def utc_iso(when: datetime | None = None, timespec: str = "microseconds") -> str:
    """ISO 8601 UTC time ending in Z, e.g. 2026-12-15T20:30:00.123456Z; now unless `when`.
    `timespec` as for datetime.isoformat ("seconds" drops the fraction)."""
    when = datetime.now(timezone.utc) if when is None else when.astimezone(timezone.utc)
    return when.isoformat(timespec=timespec).replace("+00:00", "Z")


def utc_stamp(when: datetime | None = None) -> str:
    """Compact UTC time for file and folder names, e.g. 20261215T203000Z; now unless `when`."""
    when = datetime.now(timezone.utc) if when is None else when.astimezone(timezone.utc)
    return when.strftime("%Y%m%dT%H%M%SZ")
