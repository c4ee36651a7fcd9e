"""A sweep: its folder (held by one sweep at a time, never one the sweep did not make, resumed
only with the settings it was started with), and the runs of a plan not yet in its
results.csv, on a pool, row by row.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from core.files import atomic_write_text
from core.interfaces import ConfigError
from core.session import recover_crashed

from .plan import SweepPlan, cell_text, file_digest
from .progress import ProgressBar
from .results import ResultsFile, lost_to_io, read_results, result_columns
from .run import RunJob, run_job

if TYPE_CHECKING:
    from core.calibration import Calibration


FINGERPRINT = "sweep.json"
LOCK = ".sweep.lock"


@dataclass
class SweepOutcome:
    total: int
    skipped: int
    ran: int
    failed: int  # runs that did not complete (stopped early) or raised
    errors: list[str]
    interrupted: bool
    rows: list[dict]  # every row of results.csv, as strings
    damaged: int = 0  # rows of results.csv found damaged (dropped, their runs redone)
    lost: int = 0  # runs found lost to I/O errors (dropped, redone)


def sweep_fingerprint(plan: SweepPlan, calibration_ref: str = "") -> dict:
    """Everything that defines the runs of a sweep (SweepPlan.fingerprint) and the calibration
    file with its content digest, as stored in sweep.json (JSON values)."""
    fingerprint = plan.fingerprint()
    if calibration_ref:
        fingerprint["calibration"] = calibration_ref
        fingerprint["calibration_sha256"] = file_digest(calibration_ref)
    return json.loads(json.dumps(fingerprint))


@contextlib.contextmanager
def sweep_folder(out_dir: Path, fingerprint: dict) -> Iterator[Path]:
    """Hold `out_dir` for one sweep: refused (ConfigError, nothing created) if it is a file, a
    folder of the user's own (not empty and without sweep.json), held by another sweep (a lock
    on DIR/.sweep.lock for the sweep's life, let go by the OS if the process dies), or a sweep
    with other settings (naming the keys that differ). Writes sweep.json when it is new."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir}: not a folder")
    _check_ours(out_dir)
    created = not out_dir.exists()
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        lock_fh = (out_dir / LOCK).open("a+")
    except OSError as exc:
        raise ConfigError(f"--out {out_dir}: cannot be written ({exc.strerror or exc})") from None
    try:
        try:
            fcntl.flock(lock_fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock_fh.seek(0)
            holder = lock_fh.read().strip()
            raise ConfigError(f"--out {out_dir}: another sweep is running into it"
                              + (f" (pid {holder})" if holder else "")
                              + ": wait for it to end, or use another --out") from None
        try:
            _check_ours(out_dir)  # a sweep that held it until now may have left it otherwise
            _check_fingerprint(out_dir, fingerprint)
        except ConfigError:
            if created:
                _remove_new(out_dir)
            raise
        lock_fh.seek(0)
        lock_fh.truncate()
        lock_fh.write(f"{os.getpid()}\n")
        lock_fh.flush()
        yield out_dir
    finally:
        lock_fh.close()  # the lock goes with it


def _check_ours(out_dir: Path) -> None:
    if not out_dir.is_dir() or (out_dir / FINGERPRINT).exists():
        return
    others = sorted(p.name for p in out_dir.iterdir() if p.name != LOCK)
    if others:
        raise ConfigError(f"--out {out_dir}: holds files no sweep made ({', '.join(others[:3])}"
                          f"{', ...' if len(others) > 3 else ''}): give an empty or new folder")


def _check_fingerprint(out_dir: Path, fingerprint: dict) -> None:
    path = out_dir / FINGERPRINT
    if not path.exists():
        atomic_write_text(path, json.dumps(fingerprint, indent=2) + "\n")
        return
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(old, dict):
            raise ValueError("not a JSON object")
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"{path}: damaged, not a sweep's settings ({exc}): remove the folder or "
                          f"use another --out") from None
    changed = sorted(k for k in old.keys() | fingerprint.keys() if old.get(k) != fingerprint.get(k))
    if changed:
        raise ConfigError(f"--out {out_dir} holds a sweep with other settings (changed: "
                          f"{', '.join(changed)}): give the same options to resume it, or another "
                          f"--out")


def _remove_new(out_dir: Path) -> None:
    with contextlib.suppress(OSError):
        (out_dir / LOCK).unlink()
        out_dir.rmdir()


def run_sweep(plan: SweepPlan, out_dir: Path, pool, *, summary_only: bool = False,
              progress: ProgressBar | None = None, label: str = "sweep",
              calibration: Calibration | None = None, calibration_ref: str = "",
              held: bool = False) -> SweepOutcome:
    """Run the runs of `plan` not yet in `out_dir/results.csv` on `pool`; returns the outcome.
    `calibration`: every run goes through it; `calibration_ref` (its file) joins the settings a
    resumed sweep must match. `held`: the caller holds the folder (sweep_folder) already.
    ConfigError (before any run) for bad keys or values, or a folder the sweep may not use.
    KeyboardInterrupt ends it cleanly: finished rows are kept, `interrupted` is set."""
    plan.combo_configs  # noqa: B018 - every key and value checked before the folder is touched
    if held:
        return _run(plan, Path(out_dir), pool, summary_only, progress, label, calibration)
    with sweep_folder(Path(out_dir), sweep_fingerprint(plan, calibration_ref)) as folder:
        return _run(plan, folder, pool, summary_only, progress, label, calibration)


def _run(plan: SweepPlan, out_dir: Path, pool, summary_only: bool, progress: ProgressBar | None,
         label: str, calibration: Calibration | None) -> SweepOutcome:
    sessions = out_dir / "sessions"
    sessions.mkdir(exist_ok=True)
    recover_crashed(sessions)
    results = ResultsFile(out_dir / "results.csv", result_columns(plan), len(plan.params),
                          {spec.key() for spec in plan.specs()})
    todo = [s for s in plan.specs() if s.key() not in results.done]
    skipped = plan.count() - len(todo)
    jobs = (RunJob(plan.config(s), str(sessions), summary_only,
                   f"{label}_{s.profile}_s{s.seed}_" + "_".join(cell_text(v) for _, v in s.values),
                   calibration)
            for s in todo)
    bar = progress or ProgressBar(len(todo), label)
    bar.total = len(todo)
    failed, errors, interrupted = 0, [], False
    try:
        for i, outcome in pool.map_completed(run_job, jobs):
            spec = todo[i]
            if isinstance(outcome, Exception) or lost_to_io(outcome["status"], outcome["reason"]):
                # not a result: the run is redone when the sweep resumes
                what = (f"{type(outcome).__name__}: {outcome}" if isinstance(outcome, Exception)
                        else outcome["reason"])
                failed += 1
                errors.append(f"{', '.join(spec.key())}: {what} (redone on resume)")
                bar.update(failed=True)
                continue
            row = {**dict(spec.values), "seed": spec.seed, "profile": spec.profile, **outcome}
            results.append(row)
            failed += outcome["status"] != "completed"
            bar.update(failed=outcome["status"] != "completed")
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.finish()
        results.close()
    return SweepOutcome(plan.count(), skipped, bar.done, failed, errors, interrupted,
                        read_results(out_dir / "results.csv"), results.damaged, results.lost)
