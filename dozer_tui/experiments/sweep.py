"""A sweep: the runs of a plan not yet in the folder's results.csv, on a pool, row by row."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from core.interfaces import ConfigError
from core.session import recover_crashed

from .plan import SweepPlan, cell_text
from .progress import ProgressBar
from .results import ResultsFile, read_results, result_columns
from .run import RunJob, run_job

if TYPE_CHECKING:
    from core.calibration import Calibration


@dataclass
class SweepOutcome:
    total: int
    skipped: int
    ran: int
    failed: int  # runs that did not complete (stopped early) or raised
    errors: list[str]
    interrupted: bool
    rows: list[dict]  # every row of results.csv, as strings


def run_sweep(plan: SweepPlan, out_dir: Path, pool, *, summary_only: bool = False,
              progress: ProgressBar | None = None, label: str = "sweep",
              calibration: Calibration | None = None, calibration_ref: str = "") -> SweepOutcome:
    """Run the runs of `plan` not yet in `out_dir/results.csv` on `pool`; returns the outcome.
    `calibration`: every run goes through it; `calibration_ref` (its file) joins the settings a
    resumed sweep must match.
    ConfigError (before any run) for bad keys or values, or a folder holding another sweep.
    KeyboardInterrupt ends it cleanly: finished rows are kept, `interrupted` is set."""
    configs = plan.configs()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fp_path = out_dir / "sweep.json"
    fingerprint = plan.fingerprint()
    if calibration is not None:
        fingerprint["calibration"] = calibration_ref
    if fp_path.exists():
        old = json.loads(fp_path.read_text())
        if old != json.loads(json.dumps(fingerprint)):
            raise ConfigError(f"{out_dir} holds a sweep with other settings ({fp_path}): give the "
                              f"same options to resume it, or another --out")
    else:
        fp_path.write_text(json.dumps(fingerprint, indent=2) + "\n")
    sessions = out_dir / "sessions"
    sessions.mkdir(exist_ok=True)
    recover_crashed(sessions)
    results = ResultsFile(out_dir / "results.csv", result_columns(plan), len(plan.params))
    todo = [s for s in configs if s.key() not in results.done]
    skipped = len(configs) - len(todo)
    jobs = [RunJob(configs[s], str(sessions), summary_only,
                   f"{label}_{s.profile}_s{s.seed}_" + "_".join(cell_text(v) for _, v in s.values),
                   calibration)
            for s in todo]
    bar = progress or ProgressBar(len(todo), label)
    bar.total = len(todo)
    failed, errors, interrupted = 0, [], False
    try:
        for i, outcome in pool.map_completed(run_job, jobs):
            spec = todo[i]
            if isinstance(outcome, Exception):
                failed += 1
                errors.append(f"{', '.join(spec.key())}: {type(outcome).__name__}: {outcome}")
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
    return SweepOutcome(len(configs), skipped, bar.done, failed, errors, interrupted,
                        read_results(out_dir / "results.csv"))
