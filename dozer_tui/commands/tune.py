"""`dozer-tui tune --controller NAME`: the gains and the filter's process noise that minimise the
mean total RMS on training seeds of the simulator, checked on held-out seeds, written as a TOML
snippet for `--config`.

Runs that stop early or clip a track speed persistently score a large penalty. The keys searched
per controller are `experiments.tune.TUNABLES` plus `FILTER_TUNABLES` (`--law-only`: the gains
alone), or `--keys`. Never imports textual.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from core.config import build_config
from core.files import atomic_write_text
from core.interfaces import ConfigError

from ..experiments.plan import parse_seeds
from ..experiments.pool import add_pool_arguments, check_pool_arguments, open_pool
from ..experiments.progress import ProgressBar
from ..experiments.tune import (
    CLIPPED_LIMIT,
    FAILURE_PENALTY_MM,
    FILTER_TUNABLES,
    LIKELIHOOD_WEIGHT_MM,
    TUNABLES,
    search_space,
    tune_gains,
    tuned_toml,
)
from ..options import add_config_arguments, calibration_of, config_overrides


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "tune", help="tune a controller's gains and the filter's process noise together on the "
                     "simulator (training and held-out seeds)",
        description="Nelder-Mead on the log-gains and the filter's process noise, each "
                    "evaluation one simulated run per training seed; the best values are run "
                    "on the test seeds too and written as a TOML snippet for --config.")
    parser.add_argument("--controller", required=True, choices=sorted(TUNABLES),
                        help="whose gains: " + "; ".join(
                            f"{name}: {', '.join(t.key for t in keys)}"
                            for name, keys in TUNABLES.items()))
    parser.add_argument("--keys", metavar="KEY,KEY",
                        help="search these filter.* and controller.* keys instead (e.g. "
                             "filter.sigma_omega_base_radps,controller.lqr.q_dev)")
    parser.add_argument("--law-only", action="store_true",
                        help="the law's gains alone, without the filter's "
                             + ", ".join(t.key for t in FILTER_TUNABLES))
    parser.add_argument("--sim-profile", default="nominal", help="simulator profile (default nominal)")
    parser.add_argument("--train-seeds", default="1-10", help="seeds the gains are fitted on")
    parser.add_argument("--test-seeds", default="11-20", help="held-out seeds (reported only)")
    parser.add_argument("--budget", type=int, default=60,
                        help="at most this many evaluations (default 60)")
    parser.add_argument("--objective", choices=("measured", "true"), default="measured",
                        help="minimise the measured total RMS plus the innovations' "
                             "likelihood term (default; what hardware has) or the true RMS")
    parser.add_argument("--likelihood-weight", type=float, default=LIKELIHOOD_WEIGHT_MM,
                        metavar="MM",
                        help="measured objective: mm added per nat of the innovations' mean "
                             "negative log-likelihood per update above the start's (default "
                             f"{LIKELIHOOD_WEIGHT_MM:g}; 0: the measured RMS alone)")
    parser.add_argument("--out", metavar="FILE.toml",
                        help="where the snippet goes (default tuned-CONTROLLER-PROFILE.toml)")
    add_config_arguments(parser.add_argument_group("every run (as with --batch)"), controller=False)
    add_pool_arguments(parser)
    parser.set_defaults(func=handler)


def handler(args) -> int:
    train, test = parse_seeds(args.train_seeds), parse_seeds(args.test_seeds)
    if set(train) & set(test):
        raise ConfigError(f"--train-seeds and --test-seeds share seeds "
                          f"{sorted(set(train) & set(test))}: the held-out figure needs others")
    check_pool_arguments(args.jobs, args.scheduler)
    if args.keys and args.law_only:
        raise ConfigError("--keys names the keys itself: give it or --law-only, not both")
    if not (args.likelihood_weight >= 0.0 and args.likelihood_weight < float("inf")):
        raise ConfigError(f"--likelihood-weight must be 0 or more, got {args.likelihood_weight}")
    keys = [k.strip() for k in args.keys.split(",") if k.strip()] if args.keys else None
    tunables = search_space(args.controller, keys, with_filter=not args.law_only)
    calibration, calibration_ref = calibration_of(args.calibration, args.sessions_dir)
    base = build_config(profile=args.sim_profile, config_file=args.config,
                        overrides=config_overrides(args), calibrated=calibration is not None)
    scored = [lap for lap in range(1, base.run.laps + 1) if lap not in base.run.excluded_laps]
    if not scored:
        raise ConfigError(f"tune: with {base.run.laps} lap(s) every lap is left out of the RMS "
                          f"(run.excluded_laps = {list(base.run.excluded_laps)}), so there is "
                          f"nothing to optimise: give --laps {max(base.run.excluded_laps) + 1} or more")
    if not base.controller.precontrol and args.controller == "pid":
        raise ConfigError("--controller pid tunes [controller.gains_precontrol]: pre-control "
                          "is off in this configuration")
    out = Path(args.out or f"tuned-{args.controller}-{args.sim_profile}.toml")
    pool = open_pool(args.jobs, args.scheduler)
    bar = ProgressBar(args.budget + 3, f"tune {args.controller}")
    bar.line = _evaluations_line(bar)
    try:
        print(f"tune: {args.controller} on {len(train)} training seeds, at most {args.budget} "
              f"evaluations, on {pool.describe()}", file=sys.stderr, flush=True)
        result = tune_gains(base, args.controller, train, test, pool, args.budget,
                            args.objective, on_evaluation=bar.update, calibration=calibration,
                            tunables=tunables, likelihood_weight=args.likelihood_weight,
                            log=_log_evaluation)
    finally:
        bar.finish()
        pool.close()
    what = "true" if args.objective == "true" else "measured"
    header = [f"dozer-tui tune --controller {args.controller} --sim-profile {args.sim_profile} "
              f"--train-seeds {args.train_seeds} --test-seeds {args.test_seeds} "
              f"--objective {args.objective} --trajectory {base.run.trajectory} "
              f"--budget {args.budget} --keys {','.join(result.keys)}"
              + (f" --likelihood-weight {args.likelihood_weight:g}"
                 if args.objective == "measured" else "")
              + (f" --calibration {calibration_ref}" if calibration_ref else ""),
              f"mean {what} total RMS: training {result.train_mm:.3f} mm "
              f"({result.train_failures} failed), held-out {result.test_mm:.3f} mm "
              f"({result.test_failures} failed); from {result.start_train_mm:.3f} mm",
              f"a failed run (stopped early, or clipped in over {CLIPPED_LIMIT:.0%} of its "
              f"cycles) counts {FAILURE_PENALTY_MM:g} mm"]
    if result.nll_start is not None and result.nll_best is not None:
        header.append(f"innovations' NLL per update (training): {result.nll_start:.4f} -> "
                      f"{result.nll_best:.4f}, weighed {args.likelihood_weight:g} mm per nat")
    text = tuned_toml(result, header)
    atomic_write_text(out, text)
    print(f"{'key':<44}{'start':>12}{'tuned':>12}")
    for key, a, b in zip(result.keys, result.start, result.best):
        print(f"{key:<44}{a:>12.6g}{b:>12.6g}")
    print(f"\nmean {what} total RMS [mm]: training {result.train_mm:.3f} (start "
          f"{result.start_train_mm:.3f}), held-out {result.test_mm:.3f}; "
          f"{result.evaluations} evaluations")
    print(f"snippet: {out} (use with --config {out})")
    return 0


def _log_evaluation(entry: dict) -> None:
    """One line per evaluation on stderr (JSON), so a search cut short still says what it found."""
    print("evaluation " + json.dumps(entry), file=sys.stderr, flush=True)


def _evaluations_line(bar: ProgressBar):
    runs_line = bar.line

    def line() -> str:
        return runs_line().replace(" runs", " evaluations")

    return line
