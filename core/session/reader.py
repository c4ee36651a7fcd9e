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
from ..files import reading
from .schema import (
    EVENTS,
    KIND_CALIBRATION,
    MANIFEST,
    MEASUREMENTS,
    RENAMED_COLUMNS,
    SAMPLES,
    SCHEMA_VERSION,
    SUMMARY,
    TEXT_COLUMNS,
    SessionError,
    session_kind,
)
from .unclosed import with_stop_record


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
    rows_skipped: dict[str, int] = field(default_factory=dict)  # file -> malformed rows skipped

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


def read_csv_table(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], list[int]]:
    """A session CSV as columns, and the line numbers of the rows skipped because their number
    of fields is not the header's (a partial last line is dropped without being counted)."""
    path = Path(path)
    if not path.exists():
        return {}, []
    with reading(path, "session file", SessionError):
        text = _complete_text(path)
    try:
        rows = list(csv.reader(io.StringIO(text)))
    except csv.Error as exc:
        raise SessionError(f"{path}: not CSV ({exc})") from None
    if not rows:
        return {}, []
    header = rows[0]
    body, lines, skipped = [], [], []
    for i, row in enumerate(rows[1:], start=2):
        if len(row) == len(header):
            body.append(row)
            lines.append(i)
        else:
            skipped.append(i)
    cols = list(zip(*body)) if body else [()] * len(header)
    columns = {name: _column_array(name, list(values)) for name, values in zip(header, cols)}
    bad = set()
    for name, values in zip(header, cols):
        if name not in TEXT_COLUMNS and columns[name].dtype.kind not in "fi":
            bad |= {k for k, v in enumerate(values) if not _is_number(v)}
    if bad and len(bad) < len(body):  # a few rows with text where numbers go: skip those rows
        keep = [k for k in range(len(body)) if k not in bad]
        skipped = sorted(skipped + [lines[k] for k in bad])
        body = [body[k] for k in keep]
        cols = list(zip(*body))
        columns = {name: _column_array(name, list(values)) for name, values in zip(header, cols)}
    return columns, skipped


def _is_number(text: str) -> bool:
    if not text.strip():
        return True  # an empty cell is NaN
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_csv_columns(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A session CSV as columns; a partial last line and rows with the wrong number of fields
    are skipped (read_csv_table says which)."""
    return read_csv_table(path)[0]


def count_rows(path: Path) -> int:
    """Complete lines of a CSV after its header (cheap: no parsing)."""
    try:
        with open(path, "rb") as fh:
            lines = sum(chunk.count(b"\n") for chunk in iter(lambda: fh.read(1 << 20), b""))
    except OSError:
        return 0
    return max(0, lines - 1)


def samples_cut_short(path: str | os.PathLike, manifest: dict) -> bool:
    """True if samples.csv holds fewer rows than the closed manifest says were written (the file
    was cut after the summary was computed: that summary is stale)."""
    written = manifest.get("samples_written")
    return isinstance(written, int) and count_rows(Path(path) / SAMPLES) < written


def read_events(path: str | os.PathLike, skipped: list[int] | None = None) -> list[dict]:
    """events.jsonl as a list of dicts; a partial last line is dropped. A line that is not a
    JSON object is named in a SessionError, or, given a `skipped` list, its number goes there."""
    path = Path(path)
    if not path.exists():
        return []
    with reading(path, "session file", SessionError):
        text = _complete_text(path)
    events = []
    for i, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            event = json.loads(line)
            if not isinstance(event, dict):
                raise json.JSONDecodeError("not an object", line, 0)
        except json.JSONDecodeError as exc:
            if skipped is None:
                raise SessionError(f"{path}, line {i}: not a JSON object ({exc.msg})") from None
            skipped.append(i)
            continue
        events.append(event)
    return events


def read_json(path: Path) -> Any:
    """A JSON file; SessionError naming the file and line if it is missing or not JSON."""
    with reading(path, "session file", SessionError):
        data = path.read_bytes()
    try:
        return json.loads(data.decode("utf-8"))
    except json.JSONDecodeError as exc:
        raise SessionError(f"{path}, line {exc.lineno}: not valid JSON ({exc.msg})") from None
    except UnicodeDecodeError as exc:
        raise SessionError(f"{path}: not UTF-8 text at byte {exc.start}") from None


def read_summary(path: Path) -> dict:
    """summary.json of a session; SessionError naming the file if it is not a summary."""
    summary = read_json(path)
    if isinstance(summary, dict) and summary.get("kind") == KIND_CALIBRATION:
        return summary  # the drives of a calibration session, not lap tables
    if not isinstance(summary, dict) or not isinstance(summary.get("rms_mm"), dict):
        raise SessionError(f"{path} is not a session summary (no rms_mm table); "
                           f"recompute it from samples.csv (sessions show --recompute)")
    return summary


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
    manifest = with_stop_record(read_manifest(path))  # a close the folder refused: its words
    summary = read_summary(path / SUMMARY) if (path / SUMMARY).exists() else None
    version = manifest.get("schema_version")
    samples, bad_samples = read_csv_table(path / SAMPLES)
    measurements, bad_measurements = read_csv_table(path / MEASUREMENTS)
    skipped = {name: len(bad) for name, bad in ((SAMPLES, bad_samples),
                                                 (MEASUREMENTS, bad_measurements)) if bad}
    return Session(path=path, manifest=manifest,
                   samples=current_names(samples, SAMPLES, version),
                   measurements=current_names(measurements, MEASUREMENTS, version),
                   events=read_events(path / EVENTS), summary=summary, rows_skipped=skipped)


def manifest_excluded_laps(manifest: dict):
    """Laps left out of the summary: manifest excluded_laps, else config.run.excluded_laps,
    else (1,)."""
    if manifest.get("excluded_laps") is not None:
        return manifest["excluded_laps"]
    run = ((manifest.get("config") or {}).get("run") or {})
    if run.get("excluded_laps") is not None:
        return run["excluded_laps"]
    return (1,)


def guided_point_name(manifest: dict) -> str:
    """"prism" or "CG": the point a session guided and measured its deviation of."""
    traj = manifest.get("trajectory") or {}
    chosen = ((manifest.get("config") or {}).get("controller") or {}).get("guided_point")
    point = (chosen or (manifest.get("controller") or {}).get("guided_point")
             or (traj.get("guided_point") if isinstance(traj, dict) else None) or "prism")
    return "CG" if str(point).lower() == "cg" else "prism"


def mixed_points_note(points) -> str | None:
    """One line when compared sessions measure different points (their RMS do not compare)."""
    points = sorted(set(points))
    if len(points) < 2:
        return None
    return (f"Note: these sessions measure different points ({' and '.join(points)}): their "
            f"measured RMS are of different points and do not compare directly.")


def manifest_run_in_m(manifest: dict) -> float | None:
    """An open path's run-in [m] (left out instead of its only lap): config.run.run_in_m, else the
    default; None on a closed path (or one whose manifest does not say it is open)."""
    traj = manifest.get("trajectory")
    if not isinstance(traj, dict) or traj.get("closed", True):
        return None
    run = ((manifest.get("config") or {}).get("run") or {})
    value = run.get("run_in_m")
    if value is None:
        from ..config import RunConfig  # a session written before the key existed
        value = RunConfig.run_in_m
    return float(value)


def session_summary(columns: dict, manifest: dict, excluded_laps=None) -> dict:
    """The summary of a session's sample rows with one explicit lap choice: `excluded_laps`, else
    the manifest's (manifest_excluded_laps); an open path leaves out its run-in instead of lap 1.
    The Summary screen, the report and `sessions show` all compute their tables here."""
    if excluded_laps is None:
        excluded_laps = manifest_excluded_laps(manifest)
    return summary_from_columns(columns, excluded_laps, manifest.get("late_limit_s"),
                                run_in_m=manifest_run_in_m(manifest))


def describe_left_out(summary: dict) -> str:
    """What a summary leaves out, in words: "lap 1", "the first 0.30 m (run-in)", "nothing"."""
    parts = []
    if summary.get("run_in_m") is not None:
        parts.append(f"the first {summary['run_in_m']:.2f} m of the open path (run-in)")
    laps = summary.get("excluded_laps") or []
    if laps:
        parts.append(("lap " if len(laps) == 1 else "laps ") + ", ".join(map(str, laps)))
    return " and ".join(parts) or "nothing"


def recompute_summary(path: str | os.PathLike, excluded_laps=None,
                      manifest: dict | None = None) -> dict:
    """The summary from samples.csv alone. Excluded laps: the argument, else the manifest
    (excluded_laps or config.run.excluded_laps), else (1,). `manifest`: the session's, if the
    caller holds a newer one than the disk (the writer, after a write error)."""
    path = Path(path)
    if manifest is None:
        manifest = read_manifest(path)
    if session_kind(manifest) == KIND_CALIBRATION:
        raise SessionError(f"{path} is a calibration session: its drives have no lap summary "
                           f"(`dozer-tui sessions show` lists them)")
    columns, skipped = read_csv_table(path / SAMPLES)
    summary = session_summary(current_names(columns, SAMPLES, manifest.get("schema_version")),
                              manifest, excluded_laps)
    summary["recomputed_from"] = SAMPLES
    if skipped:
        summary["rows_skipped"] = len(skipped)
    return summary

