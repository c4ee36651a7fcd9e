"""A small scripted grid search of one controller's gains on the simulator's training seeds.

    python -m tools.tune_controllers CONTROLLER PROFILE '{"key": [v1, v2], ...}' \
        [--seeds 1,2,3] [--laps 3] [--calibrated] [--config FILE.toml]
        [--extra '{...}'] [--override '{"table": {...}}']

Keys are those of the `[controller.TABLE]` table (for `pid`: `gains_precontrol.kp` and the like,
dotted into [controller]); a key `filter.NAME` sets the estimator's `[filter] NAME` instead, so
the filter's noise settings can be chosen for the tracking objective with the law that uses
them. Every combination runs on every seed (summary only, no per-cycle files); lap 1 is
excluded. Prints one line per combination (true and measured total), then the best three
(lowest mean true total RMS) per segment, best last. `--override` changes any other table
(the plant, the station) for a diagnostic run, e.g. the station's latency at zero to see what
it costs; an empty grid `{}` runs once. `--config` starts from a config file (a snippet of
`dozer-tui tune`), so `'{}' --config tuned.toml --seeds 11,12,13,21,22 --laps 4 --calibrated`
checks tuned settings on held-out seeds.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import tempfile
from pathlib import Path

from core.config import build_config, overrides_at
from dozer_tui.assembly import run_simulated

TABLES = {"pid": None, "pure-pursuit": "pure_pursuit", "stanley": "stanley", "lqr": "lqr",
          "preview": "preview"}


SEGMENTS = ("straight", "clothoid", "circle", "total")


def run_overrides(controller: str, point: dict, seed: int, laps: int, extra: dict,
                  override: dict | None = None) -> dict:
    """The config overrides of one run: the grid point's `filter.NAME` keys into [filter], the
    others into the controller's table, `extra` into [controller], `override` underneath."""
    table = TABLES[controller]
    gains = {k: v for k, v in point.items() if not k.startswith("filter.")}
    filt = {k.removeprefix("filter."): v for k, v in point.items() if k.startswith("filter.")}
    ctl = {"name": controller, **extra, **({table: overrides_at(gains)} if table else overrides_at(gains))}
    over = {**(override or {}), "run": {"seed": seed, "laps": laps}, "controller": ctl}
    over["filter"] = {**over.get("filter", {}), **filt}
    return over


def evaluate(controller: str, profile: str, point: dict, seeds, laps: int, extra: dict,
             tmp: Path, calibration=None, override: dict | None = None,
             config_file: str | None = None) -> tuple[dict, dict]:
    """Mean true and measured RMS [mm] per segment over the seeds; inf if a run did not complete."""
    trues, meas = [], []
    for seed in seeds:
        cfg = build_config(profile, config_file=config_file,
                           overrides=run_overrides(controller, point, seed, laps, extra, override),
                           calibrated=calibration is not None)
        result, summary, path = run_simulated(cfg, tmp, calibration=calibration,
                                              per_cycle_files=False)
        if result.status != "completed":
            failed = dict.fromkeys(SEGMENTS, float("inf"))
            return failed, failed
        trues.append(summary["true_rms_mm"]["all"])
        meas.append(summary["rms_mm"]["all"])
    mean = lambda rows: {k: sum(r[k] for r in rows) / len(rows) for k in SEGMENTS}  # noqa: E731
    return {**mean(trues), "per_seed": [t["total"] for t in trues]}, mean(meas)


def _cells(rms: dict) -> str:
    return " / ".join(f"{rms[k]:.3f}" for k in SEGMENTS)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("controller", choices=list(TABLES))
    ap.add_argument("profile", choices=("nominal", "stress"))
    ap.add_argument("grid", help="JSON: key -> list of values")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--laps", type=int, default=3)
    ap.add_argument("--extra", default="{}", help="JSON: other [controller] keys, fixed")
    ap.add_argument("--calibrated", action="store_true",
                    help="through the calibration bench fits on the simulator (seed 99), as "
                         "`dozer-tui bench --only controllers` runs; else the ideal map")
    ap.add_argument("--config", metavar="FILE.toml",
                    help="a config file under the grid (e.g. a `dozer-tui tune` snippet)")
    ap.add_argument("--override", default="{}",
                    help="JSON: other tables' values (plant, total_station, filter), fixed")
    args = ap.parse_args(argv)
    calibration = None
    if args.calibrated:
        from dozer_tui.benchmarks.accuracy import fitted_calibration
        calibration, _ = fitted_calibration(args.profile)
    grid = json.loads(args.grid)
    seeds = [int(s) for s in args.seeds.split(",")]
    keys = list(grid)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for values in itertools.product(*(grid[k] for k in keys)):
            point = dict(zip(keys, values))
            true, meas = evaluate(args.controller, args.profile, point, seeds, args.laps,
                                  json.loads(args.extra), Path(tmp), calibration,
                                  json.loads(args.override), args.config)
            rows.append((true, meas, point))
            print(f"{true['total']:8.3f} {meas['total']:8.3f}  {json.dumps(point)}",
                  file=sys.stderr, flush=True)
    rows.sort(key=lambda r: r[0]["total"])
    print("best (str / clo / arc / total mm):")
    for true, meas, point in rows[:3][::-1]:
        print(f"true {_cells(true)}  measured {_cells(meas)}  {json.dumps(point)}")
        if len(seeds) > 1 and "per_seed" in true:
            print(f"  true total per seed {', '.join(f'{v:.3f}' for v in true['per_seed'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
