"""`dozer-tui sweep`: simulated lap sessions over a grid of config values, seeds and profiles, on
every core or a Dask cluster; results.csv (one row per run, resumable), aggregate.csv (mean, sd
and 95 % interval over the seeds), and plots of the RMS against each swept parameter.

    dozer-tui sweep --param prism_offset_m=0:0.15:0.01 --seeds 1-5 --sim-profile nominal,stress \\
        --out study/anticipation

Never imports textual.
"""

from __future__ import annotations

import sys
from pathlib import Path

from core.interfaces import ConfigError

from ..experiments.aggregate import aggregate, format_aggregate, plot_sweep, write_aggregate
from ..experiments.plan import ALIASES, SweepPlan, parse_param, parse_profiles, parse_seeds
from ..experiments.pool import add_pool_arguments, check_pool_arguments, open_pool
from ..experiments.sweep import run_sweep, sweep_fingerprint, sweep_folder
from ..options import add_config_arguments, calibration_of, config_overrides


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "sweep", help="simulated runs over a grid of config values x seeds x profiles",
        description="Run simulated lap sessions over the product of the --param values, the seeds "
                    "and the profiles; write DIR/results.csv, DIR/aggregate.csv and plots. The "
                    "same command again resumes: finished runs are skipped.")
    add_config_arguments(parser.add_argument_group("every run (as with --batch)"))
    add_pool_arguments(parser)
    parser.add_argument("--param", action="append", default=[], metavar="KEY=VALUES",
                        help="KEY=V1,V2,... or KEY=START:STOP:STEP (STOP included); KEY a config "
                             "key by its TOML path (vehicle.prism_offset_m), several set together "
                             "as KEY1,KEY2=..., or an alias: "
                             + "; ".join(f"{a} = {' and '.join(k)}" for a, k in ALIASES.items())
                             + ". Repeatable: the grid is their product")
    parser.add_argument("--seeds", default="1", help="simulator seeds, e.g. 1-20 or 1,4,7-9 "
                                                     "(default 1)")
    parser.add_argument("--sim-profile", default="nominal",
                        help="simulator profiles, comma-separated (default nominal)")
    parser.add_argument("--out", metavar="DIR", required=True,
                        help="the sweep's folder: results.csv, aggregate.csv, plots, sessions/")
    parser.add_argument("--summary-only", action="store_true",
                        help="each run keeps only its manifest and summary.json (big sweeps)")
    parser.add_argument("--no-plots", action="store_true", help="no PNG plots")
    parser.set_defaults(func=handler)


def handler(args) -> int:
    if not args.param:
        raise ConfigError("sweep: give at least one --param KEY=VALUES")
    params = tuple(parse_param(text) for text in args.param)
    names = [p.name for p in params]
    if len(set(names)) != len(names):
        raise ConfigError(f"sweep: a parameter is given twice ({', '.join(names)})")
    calibration, calibration_ref = calibration_of(args.calibration, args.sessions_dir)
    plan = SweepPlan(params, tuple(parse_seeds(args.seeds)), tuple(parse_profiles(args.sim_profile)),
                     args.config, config_overrides(args), calibrated=calibration is not None)
    plan.check_size()  # counted before anything is built
    check_pool_arguments(args.jobs, args.scheduler)
    plan.combo_configs  # noqa: B018 - every key and value checked before the pool starts
    out = Path(args.out)
    with sweep_folder(out, sweep_fingerprint(plan, calibration_ref)):
        pool = open_pool(args.jobs, args.scheduler)
        try:
            print(f"sweep: {plan.count()} runs on {pool.describe()}, into {out}",
                  file=sys.stderr, flush=True)
            outcome = run_sweep(plan, out, pool, summary_only=args.summary_only,
                                calibration=calibration, held=True)
        finally:
            pool.close()
        table = aggregate(outcome.rows, names)
        write_aggregate(out / "aggregate.csv", table)
        print(format_aggregate(table, names))
        plots = [] if args.no_plots else plot_sweep(table, params, out)
    if outcome.damaged or outcome.lost:
        print(f"sweep: results.csv held {outcome.damaged} damaged row(s) and {outcome.lost} run(s) "
              "lost to I/O errors: dropped and run again", file=sys.stderr)
    for line in outcome.errors:
        print(f"sweep: run failed: {line}", file=sys.stderr)
    print(f"\n{outcome.ran} runs done, {outcome.skipped} already in results.csv, "
          f"{outcome.failed} not completed; {out / 'results.csv'}, {out / 'aggregate.csv'}"
          + "".join(f", {p}" for p in plots), file=sys.stderr)
    if outcome.interrupted:
        print("sweep: interrupted; the finished runs are kept: the same command goes on",
              file=sys.stderr)
        return 130
    return 1 if outcome.errors else 0
