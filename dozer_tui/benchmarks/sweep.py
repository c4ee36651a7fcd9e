"""The bench's `sweep` section: summary-only sweep runs per minute on pools of 1, 2, 4 ... and all
cores, the parallel efficiency, the peak memory per worker.
"""

from __future__ import annotations

import time

from core.config import build_config

from .common import _machine_probe_us, _progress


def _worker_counts(cores: int) -> list[int]:
    """1, 2, 4, ... up to the core count, and the core count itself."""
    counts, n = [], 1
    while n < cores:
        counts.append(n)
        n *= 2
    return counts + [cores]


def bench_sweep(runs_per_worker: int = 4, laps: int = 2, rounds: int = 3) -> dict:
    """Summary-only 2-lap oval runs through `experiments.run.run_job` on pools of 1, 2, 4 ... and
    all cores: runs per minute, the parallel efficiency per worker count (runs per minute over
    that count times the one-worker rate), the peak memory of each worker.

    Only the runs are timed: every pool is started, and each of its workers has imported the
    engine and driven one run (`experiments.pool.warm_workers`), before any clock starts; each worker
    then has `runs_per_worker` runs, so the wait for the last one is a small part of the time.
    The pools take turns for `rounds` rounds and the figures are the medians over the rounds,
    so a change in the machine's other load falls on every worker count alike (the efficiency
    of each round is listed too). `busy_fraction` (the runs' own wall time over workers x
    elapsed) shows idle workers; `parallel_efficiency_cpu` (the one-worker CPU time per run over
    this count's, times its busy fraction) is the efficiency with the cores to ourselves: the
    wall figure falls below it when other processes share the cores (see the load averages).
    """
    import os
    import statistics

    from ..experiments.pool import LocalPool, warm_workers
    from ..experiments.run import RunJob, run_job

    cores = os.cpu_count() or 1
    counts = _worker_counts(cores)
    out: dict = {"cores": cores, "laps_per_run": laps, "runs_per_worker": runs_per_worker,
                 "rounds": rounds, "summary_only": True,
                 "load_average_1min_before": round(os.getloadavg()[0], 2),
                 "machine_probe_us_per_plant_step_before": _machine_probe_us()}
    pools = {}
    timed: dict[int, list[tuple[float, list]]] = {w: [] for w in counts}
    try:
        for w in counts:
            pools[w] = LocalPool(w)
            warm_workers(pools[w], build_config(overrides={"run": {"laps": 1, "seed": 100}}))
        for _ in range(rounds):
            for w in counts:
                jobs = [RunJob(build_config(overrides={"run": {"laps": laps, "seed": 1 + k}}),
                               None, True) for k in range(w * runs_per_worker)]
                t0 = time.perf_counter()
                rows = [row for _, row in pools[w].map_completed(run_job, jobs)]
                timed[w].append((time.perf_counter() - t0, rows))
                bad = [r for r in rows if isinstance(r, Exception)]
                if bad:
                    raise bad[0]
    finally:
        for pool in pools.values():
            pool.close()
    rates = {w: [60.0 * len(rows) / wall for wall, rows in timed[w]] for w in counts}
    for w in counts:
        rows = [r for _, batch in timed[w] for r in batch]
        peak: dict[int, float] = {}
        for r in rows:
            peak[r["worker_pid"]] = max(peak.get(r["worker_pid"], 0.0), r["peak_rss_mb"])
        busy = statistics.median(sum(r["wall_s"] for r in batch) / (w * wall)
                                 for wall, batch in timed[w])
        out[f"workers_{w}"] = {
            "runs": len(rows), "runs_per_min": round(statistics.median(rates[w]), 2),
            "runs_per_min_per_round": [round(x, 2) for x in rates[w]],
            "mean_run_wall_s": round(statistics.mean(r["wall_s"] for r in rows), 3),
            "mean_run_cpu_s": round(statistics.mean(r["cpu_s"] for r in rows), 3),
            "busy_fraction": round(busy, 3),
            "peak_rss_mb_per_worker": sorted(round(v, 1) for v in peak.values())}
        _progress(f"sweep: {w} worker(s): {out[f'workers_{w}']['runs_per_min']} runs/min, "
                  f"peak {max(peak.values()):.0f} MB per worker")
    one_cpu = out["workers_1"]["mean_run_cpu_s"]
    out["parallel_efficiency"] = {
        str(w): round(statistics.median(rates[w][r] / (w * rates[1][r]) for r in range(rounds)), 3)
        for w in counts}
    out["parallel_efficiency_per_round"] = {
        str(w): [round(rates[w][r] / (w * rates[1][r]), 3) for r in range(rounds)] for w in counts}
    out["parallel_efficiency_cpu"] = {
        str(w): round(one_cpu / out[f"workers_{w}"]["mean_run_cpu_s"]
                      * out[f"workers_{w}"]["busy_fraction"], 3) for w in counts}
    out["peak_rss_mb_per_worker_max"] = max(max(out[f"workers_{w}"]["peak_rss_mb_per_worker"])
                                            for w in counts)
    out["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    out["machine_probe_us_per_plant_step_after"] = _machine_probe_us()
    return out
