"""The bench's `realtime` section: a 4-lap batch run, with and without its per-cycle files, the
median of 3, each beside the machine-speed probe.
"""

from __future__ import annotations

import resource
import time
from pathlib import Path

from core.config import build_config

from ..assembly import run_simulated
from .common import SEEDS, _machine_probe_us, _ms, _progress


def _timed_runs(cfg, tmp: Path, name: str, runs: int, **writer_options) -> dict:
    """`runs` batch runs of `cfg`, each with the machine probe just before it: the median run
    (by realtime factor) is the figure, every run is listed."""
    rows = []
    for k in range(runs):
        probe = _machine_probe_us()
        t0 = time.perf_counter()
        cpu0 = time.process_time()
        result, summary, path = run_simulated(cfg, tmp / f"{name}-{k}", **writer_options)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - cpu0
        rows.append({"wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
                     "realtime_factor": round(result.sim_time_s / wall, 1),
                     "realtime_factor_cpu": round(result.sim_time_s / cpu, 1),
                     "cycle_compute_ms_p99": _ms(result.cycle_compute_s, 99),
                     "machine_probe_us_per_plant_step": probe, "_result": result})
    median = sorted(rows, key=lambda r: r["realtime_factor"])[len(rows) // 2]
    result = median["_result"]
    for r in rows:
        r.pop("_result")
    return {"realtime_factor": median["realtime_factor"],
            "realtime_factor_cpu": median["realtime_factor_cpu"],
            "machine_probe_us_per_plant_step": median["machine_probe_us_per_plant_step"],
            "wall_s": median["wall_s"], "cycles": result.cycles,
            "sim_time_s": round(result.sim_time_s, 2),
            "cycle_compute_ms": {"p50": _ms(result.cycle_compute_s, 50),
                                 "p99": _ms(result.cycle_compute_s, 99),
                                 "max": _ms(result.cycle_compute_s, 100)},
            "all_runs": rows}


def bench_realtime(tmp: Path, runs: int = 3) -> dict:
    """The 4-lap batch run, `runs` times with its session files and `runs` times summary-only
    (manifest and summary.json, as big sweeps run): simulated s per wall s of the median run,
    the machine probe before each run (shared hosts vary 2x: read the factor beside it), the
    per-cycle compute time of filter + projection + controller, peak memory. Goals (issue 13):
    400x with session files, 600x summary-only."""
    cfg = build_config("nominal", overrides={"run": {"seed": SEEDS[0], "laps": 4}})
    files = _timed_runs(cfg, tmp, "realtime", runs)
    lean = _timed_runs(cfg, tmp, "realtime-summary", runs, per_cycle_files=False)
    _progress(f"realtime: {files['realtime_factor']}x with session files, "
              f"{lean['realtime_factor']}x summary-only (probe "
              f"{files['machine_probe_us_per_plant_step']} / "
              f"{lean['machine_probe_us_per_plant_step']} us per probe step)")
    return {
        "laps": 4, "runs": runs, **files,
        "session_files_included": True,
        "summary_only": lean,
        "goal_realtime_factor": {"session_files": 400, "summary_only": 600},
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }
