"""Reading a session back: `load_session` (manifest, CSV columns, events, summary) and the
summary recomputed from samples.csv alone; a partial last line left by a kill is skipped."""

from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis import summary_from_columns
from .schema import (EVENTS, MANIFEST, MEASUREMENTS, RENAMED_COLUMNS, SAMPLES, SCHEMA_VERSION,
                     SUMMARY, TEXT_COLUMNS, SessionError)


def summary_total(summary: dict | None, which: str):
    """The "all laps, total" cell of table `which` ("rms_mm", "true_rms_mm", ...), or None."""
    try:
        return summary[which]["all"]["total"]
    except (KeyError, TypeError):
        return None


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
    """events.jsonl as a list of dicts; a partial last line is dropped, a bad line is named."""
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


def read_json(path: Path) -> Any:
    """A JSON file; SessionError naming the file and line if it is missing or not JSON."""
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
    manifest = read_json(path / MANIFEST)
    if not isinstance(manifest, dict) or "status" not in manifest:
        raise SessionError(f"{path / MANIFEST} is not a session manifest (no status)")
    return manifest


def current_names(columns: dict[str, np.ndarray], file: str, schema_version) -> dict:
    """`columns` of `file` written in `schema_version` (missing: 1) under today's names."""
    version = schema_version if isinstance(schema_version, int) else 1
    renames: dict[str, str] = {}
    for old in range(version, SCHEMA_VERSION):
        renames.update(RENAMED_COLUMNS.get(old, {}).get(file, {}))
    if not renames:
        return columns
    return {renames.get(name, name): values for name, values in columns.items()}


def load_session(path: str | os.PathLike) -> Session:
    """Read a session folder: manifest, samples, measurements, events, summary (None if absent).
    Columns of an older schema come back under today's names (schema.RENAMED_COLUMNS)."""
    path = Path(path)
    manifest = read_manifest(path)
    summary = read_json(path / SUMMARY) if (path / SUMMARY).exists() else None
    version = manifest.get("schema_version")
    return Session(path=path, manifest=manifest,
                   samples=current_names(read_csv_columns(path / SAMPLES), SAMPLES, version),
                   measurements=current_names(read_csv_columns(path / MEASUREMENTS),
                                              MEASUREMENTS, version),
                   events=read_events(path / EVENTS), summary=summary)


def manifest_excluded_laps(manifest: dict):
    """Laps left out of the summary: manifest excluded_laps, else config.run.excluded_laps,
    else (1,)."""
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
    summary = summary_from_columns(read_csv_columns(path / SAMPLES), excluded_laps,
                                   manifest.get("late_limit_s"))
    summary["recomputed_from"] = SAMPLES
    return summary

