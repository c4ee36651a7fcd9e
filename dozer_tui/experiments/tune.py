"""Tuning a controller's gains: the keys searched per controller, a run's score, the objective
over the training seeds and the Nelder-Mead search on the log-gains, and the TOML snippet.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from core.config import Config, apply_overrides, overrides_at, validate, value_at
from core.interfaces import ConfigError

from .run import RunJob, run_job

if TYPE_CHECKING:
    from core.calibration import Calibration


CLIPPED_LIMIT = 0.05  # a run that clips a track speed in more of its cycles clips persistently


@dataclass(frozen=True)
class Tunable:
    """A config key the tuner may change, by its TOML path, within [low, high] (> 0: the search
    runs on log-values, so a gain's scale does not matter)."""

    key: str
    low: float
    high: float


def _lqr_weights(table: str) -> tuple[Tunable, ...]:
    # the LQR's gains depend only on the ratios of its weights: r_kappa stays 1 and the state
    # weights move, each over a few decades around both profiles' defaults; q_lag (0 by
    # default, a log-search cannot start there) stays as configured
    return (Tunable(f"controller.{table}.q_integral", 1.0e2, 1.0e9),
            Tunable(f"controller.{table}.q_dev", 1.0e3, 1.0e10),
            Tunable(f"controller.{table}.q_heading", 1.0, 1.0e6))


# Per controller name (core.controllers.CONTROLLERS), the keys `tune` searches: those of its
# `[controller.NAME]` table (pid: [controller.gains_precontrol]), within bounds that hold both
# profiles' defaults and stay inside core.config.BOUNDS. Another controller plugs in with its row.
TUNABLES: dict[str, tuple[Tunable, ...]] = {
    "pid": (Tunable("controller.gains_precontrol.kp", 500.0, 80000.0),
            Tunable("controller.gains_precontrol.ki", 5.0, 20000.0),
            Tunable("controller.gains_precontrol.kd", 20.0, 40000.0)),
    "pure-pursuit": (Tunable("controller.pure_pursuit.lookahead_m", 0.005, 0.5),),
    "stanley": (Tunable("controller.stanley.k_heading_1pm", 0.5, 500.0),
                Tunable("controller.stanley.k_dev_1ps", 0.2, 200.0)),
    "lqr": _lqr_weights("lqr"),
    "preview": (*_lqr_weights("preview"), Tunable("controller.preview.horizon_s", 0.2, 5.0)),
}


FAILURE_PENALTY_MM = 1000.0  # a run that stops early or clips persistently scores this


def score_row(row: dict, objective: str = "measured") -> float:
    """One run's score [mm]: its total RMS (measured or true), or the penalty if it failed."""
    value = row.get("true_rms_total_mm" if objective == "true" else "rms_total_mm")
    if (row.get("status") != "completed" or row.get("clipped_fraction", 0.0) > CLIPPED_LIMIT
            or value is None or not math.isfinite(value)):
        return FAILURE_PENALTY_MM
    return float(value)


@dataclass
class TuneResult:
    controller: str
    keys: tuple[str, ...]
    start: tuple[float, ...]
    best: tuple[float, ...]
    train_mm: float
    test_mm: float
    train_failures: int
    test_failures: int
    evaluations: int
    start_train_mm: float


class GainsObjective:
    """Mean score over the seeds of the config `base` with `keys` set to the values, the runs on
    `pool`; evaluations are remembered (Nelder-Mead revisits points)."""

    def __init__(self, base: Config, keys: Sequence[str], seeds: Sequence[int], pool,
                 objective: str = "measured", on_evaluation: Callable[[], None] | None = None,
                 calibration: Calibration | None = None):
        self.base, self.keys, self.seeds, self.pool = base, tuple(keys), tuple(seeds), pool
        self.calibration = calibration
        self.objective = objective
        self.on_evaluation = on_evaluation or (lambda: None)
        self.cache: dict[tuple[float, ...], tuple[float, int]] = {}

    def config(self, values: Sequence[float], seed: int | None = None) -> Config:
        keys = {key: float(value) for key, value in zip(self.keys, values)}
        if seed is not None:
            keys["run.seed"] = int(seed)
        cfg = apply_overrides(self.base, overrides_at(keys), "tune")
        validate(cfg)
        return cfg

    def evaluate(self, values: Sequence[float], seeds: Sequence[int] | None = None
                 ) -> tuple[float, int]:
        """(mean score [mm], failed runs) of `values` on `seeds` (the training seeds if None)."""
        values = tuple(round(float(v), 6) for v in values)
        seeds = tuple(seeds if seeds is not None else self.seeds)
        memo = (values, seeds)
        if memo in self.cache:
            return self.cache[memo]
        jobs = [RunJob(self.config(values, s), None, True, calibration=self.calibration)
                for s in seeds]
        scores, failed = [], 0
        for _, row in self.pool.map_completed(run_job, jobs):
            if isinstance(row, Exception):
                raise row
            score = score_row(row, self.objective)
            failed += score == FAILURE_PENALTY_MM
            scores.append(score)
        out = (sum(scores) / len(scores), failed)
        self.cache[memo] = out
        self.on_evaluation()
        return out


def tune_gains(base: Config, controller: str, train_seeds: Sequence[int],
               test_seeds: Sequence[int], pool, budget: int = 60, objective: str = "measured",
               on_evaluation: Callable[[], None] | None = None,
               calibration: Calibration | None = None) -> TuneResult:
    """Nelder-Mead on the log-gains of `controller`'s TUNABLES from the config's own values,
    at most `budget` evaluations (each one run per training seed, through `calibration` if
    given); the best on the held-out seeds too."""
    import numpy as np
    from scipy.optimize import minimize

    if controller not in TUNABLES:
        raise ConfigError(f"--controller {controller}: no tunable keys known (known: "
                          f"{', '.join(TUNABLES)})")
    if budget < 2:
        raise ConfigError(f"--budget must be at least 2 evaluations, got {budget}")
    # the runs drive the controller being tuned, whatever the base configuration names
    base = dataclasses.replace(base, controller=dataclasses.replace(base.controller,
                                                                    name=controller))
    tunables = TUNABLES[controller]
    keys = tuple(t.key for t in tunables)
    start = tuple(float(value_at(base, k)) for k in keys)
    low = np.log([t.low for t in tunables])
    high = np.log([t.high for t in tunables])
    x0 = np.clip(np.log(np.maximum(start, 1e-9)), low, high)
    fn = GainsObjective(base, keys, train_seeds, pool, objective, on_evaluation, calibration)
    # a simplex of 0.5 in log (x1.65) around the start: the gains' scale is unknown within
    # a factor of a few, and a smaller one stalls on the runs' seed-to-seed noise
    simplex = np.vstack([x0] + [np.clip(x0 + 0.5 * np.eye(len(x0))[i], low, high)
                                for i in range(len(x0))])

    def f(x):
        return fn.evaluate(np.exp(x))[0]

    res = minimize(f, x0, method="Nelder-Mead", bounds=list(zip(low, high)),
                   options={"maxfev": budget, "initial_simplex": simplex, "xatol": 0.01,
                            "fatol": 0.005})
    best = tuple(round(float(v), 6) for v in np.exp(res.x))
    start_train = fn.evaluate(start)[0]
    if start_train < fn.evaluate(best)[0]:  # never worse than where it began
        best = tuple(round(v, 6) for v in start)
    train_mm, train_failed = fn.evaluate(best)
    test_mm, test_failed = fn.evaluate(best, test_seeds)
    return TuneResult(controller, keys, start, best, train_mm, test_mm, train_failed,
                      test_failed, len(fn.cache), start_train)


def tuned_toml(result: TuneResult, header: Sequence[str] = ()) -> str:
    """A TOML snippet with the controller's name and the tuned keys, usable with --config."""
    tables: dict[str, list[str]] = {"controller": [f"name = {json.dumps(result.controller)}"]}
    for key, value in zip(result.keys, result.best):
        table, _, name = key.rpartition(".")
        tables.setdefault(table, []).append(f"{name} = {value!r}")
    lines = [f"# {h}" for h in header]
    for table, entries in tables.items():
        lines += [f"[{table}]", *entries, ""]
    return "\n".join(lines)
