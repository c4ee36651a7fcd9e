"""Closing a session whose process died: cut the partial last lines, recompute the summary,
log a "recovered" event and mark the manifest crashed (only when the writer is gone); rows that
cannot be read are skipped and counted, and a folder that cannot be recovered is reported, not
raised, so that it never blocks another run."""

from __future__ import annotations

import os
from datetime import UTC, datetime
from pathlib import Path

from ..files import atomic_write_text, dumps_json, utc_iso
from .catalog import session_folders
from .liveness import writer_alive
from .reader import read_events, read_manifest, recompute_summary, summary_total
from .schema import EVENTS, FINAL_STATUSES, MANIFEST, MEASUREMENTS, SAMPLES, SUMMARY, SessionError
from .unclosed import forget_stop_record, stop_record
from .writer import SPACE_RESERVE


def truncate_partial_line(path: Path) -> int:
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


def recover_session(path: str | os.PathLike) -> dict:
    """Close one dead "running" session as crashed (no liveness check: see recover_crashed).

    Cuts partial last lines, recomputes summary.json from samples.csv, appends a "recovered"
    event, and replaces the manifest. Returns the new manifest.
    """
    path = Path(path)
    manifest = read_manifest(path)
    now = utc_iso()
    cut = {}
    for name in (SAMPLES, MEASUREMENTS, EVENTS):
        n = truncate_partial_line(path / name)
        if n:
            cut[name] = n
    summary = recompute_summary(path)
    bad_events: list[int] = []
    events = read_events(path / EVENTS, skipped=bad_events)
    laps_done = max([_int(e.get("lap")) for e in events if e.get("type") == "lap_end"]
                    + [_int(manifest.get("laps_completed"))])
    skipped = {name: n for name, n in ((SAMPLES, summary.get("rows_skipped", 0)),
                                       (EVENTS, len(bad_events))) if n}
    try:
        last_write = max((path / n).stat().st_mtime for n in (SAMPLES, MEASUREMENTS, EVENTS)
                         if (path / n).exists())
        last_write_utc = utc_iso(datetime.fromtimestamp(last_write, UTC))
    except ValueError:
        last_write_utc = None
    status = "crashed"
    reason = f"process ended without closing the session (recovered {now})"
    run_end = next((e for e in reversed(events) if e.get("type") == "run_end"), None)
    kept = stop_record(manifest)  # the writer's own close, which the folder refused
    if kept is not None and kept.get("status") in FINAL_STATUSES:
        status = kept["status"]
        reason = (f"{kept.get('exit_reason')} (the session could not be closed at the end: "
                  f"{kept.get('why_unclosed')}; recovered {now})")
    elif run_end is not None and run_end.get("status") in FINAL_STATUSES:
        # the run itself ended (tracks stopped) but its last manifest could not be written:
        # keep what it recorded as the reason
        status = run_end["status"]
        reason = (f"{run_end.get('reason')} (the session could not be closed at the end; "
                  f"recovered {now})")
    with open(path / EVENTS, "a", encoding="utf-8", newline="") as fh:
        fh.write(dumps_json({"t_s": None, "t_utc": now, "type": "recovered", "reason": reason,
                         "partial_bytes_dropped": cut, "rows_skipped": skipped}) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    atomic_write_text(path / SUMMARY, dumps_json(summary, indent=2) + "\n")
    manifest.update({
        "status": status,
        "exit_reason": reason,
        "ended_utc": last_write_utc,
        "recovered_utc": now,
        "laps_completed": laps_done,
        "samples_written": summary["samples"],
        "partial_bytes_dropped": cut,
        "rows_skipped": skipped,
        "total_rms_mm": summary_total(summary, "rms_mm"),
        "true_total_rms_mm": summary_total(summary, "true_rms_mm"),
    })
    atomic_write_text(path / MANIFEST, dumps_json(manifest, indent=2) + "\n")
    (path / SPACE_RESERVE).unlink(missing_ok=True)  # the dead writer's, no longer needed
    forget_stop_record(manifest)
    return manifest


def _int(value) -> int:
    try:
        return int(value or 0)
    except (TypeError, ValueError):
        return 0


def recover_crashed(sessions_dir: str | os.PathLike, other_hosts: bool = False,
                    damaged: list[tuple[Path, str]] | None = None) -> list[Path]:
    """Close as "crashed" every session still marked running whose writing process is gone.

    A session whose process is alive (this one included) is never touched. Sessions written on
    another host cannot be checked and are left alone unless `other_hosts` is true.
    Returns the folders that were closed. One that cannot be recovered is left as it is and
    never stops the others: (folder, why) goes to `damaged` if given.
    """
    recovered = []
    for path in session_folders(Path(sessions_dir)):
        try:
            manifest = read_manifest(path)
        except SessionError as exc:
            if damaged is not None:
                damaged.append((path, str(exc)))
            continue
        if manifest.get("status") != "running":
            continue
        alive = writer_alive(manifest)
        if alive or (alive is None and not other_hosts):
            continue
        try:
            recover_session(path)
        except Exception as exc:  # noqa: BLE001 - one damaged folder must not block a run
            if damaged is not None:
                damaged.append((path, f"cannot be recovered: {type(exc).__name__}: {exc}"))
            continue
        recovered.append(path)
    return recovered

