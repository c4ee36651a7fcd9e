"""Stop records kept outside a session folder that refused them (a disk remounted read-only, a
folder made read-only): how the run ended, in the program's state folder, until the folder
takes them. The listing, a reader and the recovery then say what really happened, neither
"running" nor "crashed".

    $DOZER_TUI_STATE, else $XDG_STATE_HOME/dozer-tui, else ~/.local/state/dozer-tui
      unclosed/<session_id>.json   {"path", "session_id", "status", "exit_reason", "ended_utc",
                                    "why_unclosed"}
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ..files import atomic_write_text, dumps_json, read_bounded

ENV_STATE_DIR = "DOZER_TUI_STATE"
_MAX_RECORD_BYTES = 1 << 20


def state_dir() -> Path:
    if os.environ.get(ENV_STATE_DIR):
        return Path(os.environ[ENV_STATE_DIR]).expanduser()
    base = os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state"
    return Path(base) / "dozer-tui"


def _record_path(session_id: object) -> Path | None:
    sid = str(session_id or "")
    if not sid or not all(c.isalnum() or c == "-" for c in sid):
        return None  # not one of our uuids: never a path of its own making
    return state_dir() / "unclosed" / f"{sid}.json"


def keep_stop_record(manifest: dict, path: Path, why: str) -> Path | None:
    """Keep the final `manifest`'s status and reason of session folder `path`, which refused
    them (`why`); returns where, or None if the state folder refuses them too."""
    file = _record_path(manifest.get("session_id"))
    if file is None:
        return None
    record = {"path": str(path), "session_id": manifest.get("session_id"),
              "status": manifest.get("status"), "exit_reason": manifest.get("exit_reason"),
              "ended_utc": manifest.get("ended_utc"), "why_unclosed": why}
    try:
        file.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(file, dumps_json(record, indent=2) + "\n")
    except OSError:
        return None
    return file


def stop_record(manifest: dict) -> dict | None:
    """The stop record kept for the session of `manifest`, None if there is none (or it cannot
    be read)."""
    file = _record_path(manifest.get("session_id"))
    if file is None or not file.is_file():
        return None
    try:
        record = json.loads(read_bounded(file, _MAX_RECORD_BYTES, "a stop record"))
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("session_id") != manifest.get("session_id"):
        return None
    return record


def forget_stop_record(manifest: dict) -> None:
    file = _record_path(manifest.get("session_id"))
    if file is not None:
        try:
            file.unlink(missing_ok=True)
        except OSError:
            pass


def with_stop_record(manifest: dict) -> dict:
    """`manifest`, or for a "running" one whose stop record is kept, a copy that says how the
    run ended (status, reason, "unclosed": why the folder could not take it)."""
    if manifest.get("status") != "running":
        return manifest
    record = stop_record(manifest)
    if record is None or not record.get("status"):
        return manifest
    return {**manifest, "status": record["status"], "exit_reason": record.get("exit_reason"),
            "ended_utc": record.get("ended_utc"), "unclosed": record.get("why_unclosed")}
