"""One run of a sweep or a tuning, in a worker: the job it is given, the session it drives (an
ordinary one, composed by `assembly.run_simulated`, so it gives the figures `--batch` gives with
the same seed and settings) and the figures of its results row.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from core.analysis import CELL_KEYS
from core.config import Config
from core.session import SessionWriter
from core.session.reader import read_manifest

if TYPE_CHECKING:
    from core.calibration import Calibration


class TallyWriter(SessionWriter):
    """A SessionWriter that also counts the cycles with a clipped track speed; the counts go into
    the manifest (`cycles_clipped`, `cycles_seen`), with or without per-cycle files."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.cycles_seen = 0
        self.cycles_clipped = 0

    def sample(self, row: dict) -> None:
        self.cycles_seen += 1
        self.cycles_clipped += 1 if row.get("clipped") else 0
        super().sample(row)

    def close(self, status: str, reason: str, summary: dict | None = None):
        if not self.closed:
            self.update_manifest(cycles_seen=self.cycles_seen, cycles_clipped=self.cycles_clipped)
        return super().close(status, reason, summary)


@dataclass(frozen=True)
class RunJob:
    """What a worker needs for one run. sessions_dir None: a temporary folder (tune)."""

    cfg: Config
    sessions_dir: str | None
    summary_only: bool = False
    label: str = ""
    calibration: Calibration | None = None  # the steering calibration the run goes through


def _cells(table: dict | None) -> dict:
    try:
        return dict(table["all"] or {})
    except (KeyError, TypeError):
        return {}


def run_job(job: RunJob) -> dict:
    """Run one session; the figures of a results row (status, reason, RMS cells, clipped
    fraction, wall time, session path) and, for the bench, the run's CPU time, the worker's
    peak memory and pid."""
    from ..assembly import run_simulated  # the filterpy import: in the worker, once

    t0 = time.perf_counter()
    cpu0 = time.process_time()
    with tempfile.TemporaryDirectory(prefix="dozer-run-") as tmp:
        result, summary, path = run_simulated(
            job.cfg, Path(job.sessions_dir or tmp), calibration=job.calibration, label=job.label,
            writer_class=TallyWriter, per_cycle_files=not job.summary_only, recover=False)
        manifest = read_manifest(path)
    seen = int(manifest.get("cycles_seen") or 0)
    row = {"status": result.status, "reason": result.reason,
           "clipped_fraction": (int(manifest.get("cycles_clipped") or 0) / seen) if seen else 0.0,
           "wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - cpu0,
           "session": str(path) if job.sessions_dir else "",
           "peak_rss_mb": _peak_rss_mb(), "worker_pid": os.getpid()}
    for measure, table in (("rms", summary.get("rms_mm")), ("true_rms", summary.get("true_rms_mm"))):
        cells = _cells(table)
        for cell in CELL_KEYS:
            row[f"{measure}_{cell}_mm"] = cells.get(cell)
    return row


def _peak_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux
