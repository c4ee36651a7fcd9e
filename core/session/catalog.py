"""The sessions folder and what is in it: where it is (`resolve_sessions_dir`), one row per
session for listings, and a session exported as a zip."""

from __future__ import annotations

import os
import shutil
import stat
import uuid
import zipfile
from pathlib import Path
from typing import Any

from ..files import atomic_write
from .liveness import writer_alive
from .reader import read_json, read_manifest, samples_cut_short, summary_total
from .schema import EVENTS, FINAL_STATUSES, KIND_CALIBRATION, MANIFEST, SAMPLES, SUMMARY, SessionError, session_kind
from .unclosed import with_stop_record

ENV_SESSIONS_DIR = "DOZER_TUI_SESSIONS"


def resolve_sessions_dir(cli_value: str | os.PathLike | None = None,
                         writable: bool = True) -> Path:
    """The sessions folder: CLI value, else $DOZER_TUI_SESSIONS, else ./sessions. Created if needed;
    SessionError naming the path if it cannot be created or written. `writable=False` (to read
    it only: a listing, a read-only archive): neither created nor tried for writing."""
    if cli_value:
        raw, origin = str(cli_value), "--sessions-dir"
    elif os.environ.get(ENV_SESSIONS_DIR):
        raw, origin = os.environ[ENV_SESSIONS_DIR], f"${ENV_SESSIONS_DIR}"
    else:
        raw, origin = "sessions", "default"
    path = Path(raw).expanduser()
    if not writable:
        if path.exists() and not path.is_dir():
            raise SessionError(f"sessions folder {path} ({origin}) is not a folder")
        return path.resolve()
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


def find_session(name: str | os.PathLike, sessions_dir: str | os.PathLike | None = None) -> Path:
    """A session folder given as a path, or by its name in the sessions folder (`sessions_dir` as
    --sessions-dir gives it; read only, so a read-only archive will do). SessionError if neither."""
    path = Path(name)
    if path.is_dir():
        return path
    directory = resolve_sessions_dir(sessions_dir, writable=False)
    if (directory / name).is_dir():
        return directory / name
    raise SessionError(f"no session folder {name} (neither a folder here nor in {directory})")


def session_folders(sessions_dir: Path) -> list[Path]:
    """The folders in `sessions_dir` that hold a manifest, sorted by name (oldest first)."""
    try:
        return sorted(folder for folder in sessions_dir.iterdir()
                      if folder.is_dir() and (folder / MANIFEST).is_file())
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise SessionError(f"cannot list sessions folder {sessions_dir}: "
                           f"{exc.strerror or exc}") from None


def _dig(d: Any, *keys, default=None):
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d


def session_info(path: str | os.PathLike) -> dict:
    """One row of the sessions list, from the manifest (and summary.json for the RMS)."""
    path = Path(path)
    m = with_stop_record(read_manifest(path))  # a close the folder refused: its words
    traj = m.get("trajectory")
    if isinstance(traj, dict):
        traj = traj.get("name") or traj.get("id") or traj.get("source")
    traj = traj or _dig(m, "config", "run", "trajectory")
    total = m.get("total_rms_mm")
    true_total = m.get("true_total_rms_mm")
    if total is None and (path / SUMMARY).exists():
        try:
            summary = read_json(path / SUMMARY)
            total = summary_total(summary, "rms_mm")
            true_total = summary_total(summary, "true_rms_mm")
        except SessionError:
            pass
    status = m.get("status", "")
    if status == "running" and writer_alive(m) is False:
        status = "crashed?"  # its process is gone; `sessions recover` closes it
    elif status in FINAL_STATUSES and samples_cut_short(path, m):
        total = true_total = None  # the recorded RMS came from rows no longer there
        status = f"{status} (samples.csv cut short)"
    precontrol = m.get("precontrol", _dig(m, "config", "controller", "precontrol"))
    filt = m.get("filter") if isinstance(m.get("filter"), bool) else _dig(m, "config", "filter",
                                                                          "enabled")
    laps = m.get("laps_completed")
    if session_kind(m) == KIND_CALIBRATION:  # drives, not laps: no trajectory, no lap controller
        traj, laps, precontrol, filt = "(calibration)", m.get("drives_completed"), None, None
    return {
        "path": path,
        "name": path.name,
        "label": m.get("label", ""),
        "created_utc": m.get("created_utc", ""),
        "status": status,
        "exit_reason": m.get("exit_reason"),
        "trajectory": traj,
        "laps": laps,
        "precontrol": precontrol,
        "filter": filt,
        "sim_profile": m.get("sim_profile", _dig(m, "config", "run", "sim_profile")),
        "total_rms_mm": total,
        "true_total_rms_mm": true_total,
        "calibration": m.get("calibration"),
        # "running" but its process gone (a kill -9, a power cut): crashed, not yet closed
        "writer_alive": writer_alive(m) if m.get("status") == "running" else None,
    }


def _damaged_row(path: Path, why: str) -> dict:
    row = dict.fromkeys(("label", "created_utc", "trajectory", "laps", "precontrol", "filter",
                         "sim_profile", "total_rms_mm", "true_total_rms_mm"))
    row.update(path=path, name=path.name, status="damaged", exit_reason=why, created_utc="")
    return row


def list_sessions(sessions_dir: str | os.PathLike) -> list[dict]:
    """Every session folder in `sessions_dir`, newest first. A folder that holds session files
    but no readable manifest is listed with status "damaged" and why in `exit_reason`."""
    sessions_dir = Path(sessions_dir)
    rows = []
    try:
        candidates = sorted(f for f in sessions_dir.iterdir() if f.is_dir() and any(
            (f / name).exists() for name in (MANIFEST, SAMPLES, EVENTS)))
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise SessionError(f"cannot list sessions folder {sessions_dir}: "
                           f"{exc.strerror or exc}") from None
    for path in candidates:
        try:
            rows.append(session_info(path))
        except SessionError as exc:
            rows.append(_damaged_row(path, str(exc)))
    rows.sort(key=lambda r: (str(r["created_utc"] or ""), r["name"]), reverse=True)
    return rows


def export_session(path: str | os.PathLike, out_path: str | os.PathLike,
                   skipped: list[str] | None = None) -> Path:
    """A zip of the session folder (entries under the folder's own name, whatever the current
    folder); returns the zip's path. Only regular files inside the folder are stored: a symbolic
    link (to a file or a folder, in or out of the session) is never followed, and its name with
    its target is appended to `skipped` (a list the caller prints)."""
    path = Path(os.path.abspath(path))  # "..": the folder's own name, not ".." (links kept)
    read_manifest(path)
    out = Path(out_path)
    if out.is_dir() or str(out_path).endswith(("/", os.sep)):
        out = out / f"{path.name}.zip"  # into the folder given, named after the session
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SessionError(f"cannot create {out.parent}: {exc.strerror or exc}") from None
    elif out.suffix.lower() != ".zip":
        out = out.with_name(out.name + ".zip")
    out_abs = os.path.abspath(out)
    links: list[str] = []

    def write_zip(fh) -> None:
        links.clear()
        with zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for folder, dirs, files in os.walk(path):  # never into a linked folder
                dirs.sort()
                here = Path(folder)
                for name in sorted(dirs + files):
                    f = here / name
                    if f.is_symlink():
                        links.append(f"{f.relative_to(path)} -> {os.readlink(f)}")
                    elif (name in files and not name.startswith(".")
                          and os.path.abspath(f) != out_abs):
                        # dot files are temporaries (the zip's own among them when written in
                        # the folder); fifos and devices are not session files
                        _store(zf, f, (Path(path.name) / f.relative_to(path)).as_posix())

    try:
        written = atomic_write(out, write_zip)
    except OSError as exc:
        raise SessionError(f"cannot write {out}: {exc.strerror or exc}") from None
    if skipped is not None:
        skipped.extend(links)
    return written


def _store(zf: zipfile.ZipFile, f: Path, arcname: str) -> None:
    """Put regular file `f` into `zf` as `arcname`, opened without following a link (one put in
    its place after the folder was listed is refused, not read)."""
    try:
        fd = os.open(f, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    except OSError:
        return  # gone or replaced by a link since the listing
    with os.fdopen(fd, "rb") as src:
        st = os.fstat(src.fileno())
        if not stat.S_ISREG(st.st_mode):
            return
        info = zipfile.ZipInfo.from_file(f, arcname)
        info.compress_type = zipfile.ZIP_DEFLATED
        with zf.open(info, "w") as dst:
            shutil.copyfileobj(src, dst, 1 << 20)
