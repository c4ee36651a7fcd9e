"""Tuning a controller's gains and the filter's settings together: the keys searched (a preset per
controller: its gains plus the filter's process noise, or any `filter.*` / `controller.*` keys), a
run's score, the objective over the training seeds, the Nelder-Mead search and the TOML snippet.

The law and the filter must move together: the filter's process noise sets how far the estimate
trusts the model between positions, so how smooth and how late the law's input is, and the best
gains depend on it (each alone does little or harm, docs/controllers.md).

Objectives: `true` (the simulator's truth, the true total RMS) and `measured`, what hardware has:
the measured total RMS plus `likelihood_weight` mm per nat of the innovations' mean negative
log-likelihood per update (core.estimation, over a replay of each run's own recording) above
its value at the start. The measured RMS holds the station's noise (constant across settings,
so it does not move the optimum) and, through the law, the tracking; the likelihood term keeps
the filter's noise where its innovations stay consistent, so the search cannot buy a lower
measured RMS with a filter that no longer describes the measurements.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from core.config import BOUNDS, Config, apply_overrides, overrides_at, validate, value_at
from core.interfaces import ConfigError

from .run import RunJob, run_job

if TYPE_CHECKING:
    from core.calibration import Calibration


CLIPPED_LIMIT = 0.05  # a run that clips a track speed in more of its cycles clips persistently


@dataclass(frozen=True)
class Tunable:
    """A config key the tuner may change, by its TOML path, within [low, high]. low > 0: the
    search runs on log-values, so a gain's scale does not matter; low == 0 (a noise term whose
    best may be none, sigma_omega_rel): on the values themselves, in units of a quarter of the
    range, as a log cannot reach 0."""

    key: str
    low: float
    high: float

    @property
    def linear(self) -> bool:
        return self.low <= 0.0

    def to_search(self, value: float) -> float:
        if self.linear:
            return value / self._unit
        return math.log(max(value, self.low * 1e-3))

    def from_search(self, u: float) -> float:
        return u * self._unit if self.linear else math.exp(u)

    @property
    def _unit(self) -> float:
        return (self.high - self.low) / 4.0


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


# The filter's process noise, searched with every law's gains by default: the turn rate's floor
# (log) and its part proportional to |omega| (linear, from 0). The measurement noise is the
# instrument's figure (`filter fit`), not a tuning knob.
FILTER_TUNABLES: tuple[Tunable, ...] = (
    Tunable("filter.sigma_omega_base_radps", 0.002, 0.5),
    Tunable("filter.sigma_omega_rel", 0.0, 0.3),
)


def search_space(controller: str, keys: Sequence[str] | None = None,
                 with_filter: bool = True) -> tuple[Tunable, ...]:
    """The keys `tune` searches: `keys` if given (each a numeric `filter.*` or `controller.*`
    key; the bounds of a preset's row where it has one, else core.config.BOUNDS), else the
    controller's TUNABLES and, with_filter, FILTER_TUNABLES."""
    if controller not in TUNABLES:
        raise ConfigError(f"--controller {controller}: no tunable keys known (known: "
                          f"{', '.join(TUNABLES)})")
    if not keys:
        return TUNABLES[controller] + (FILTER_TUNABLES if with_filter else ())
    known = {t.key: t for row in (*TUNABLES.values(), FILTER_TUNABLES) for t in row}
    out = []
    for key in keys:
        if not key.startswith(("filter.", "controller.")):
            raise ConfigError(f"--keys {key}: only filter.* and controller.* keys are tuned")
        value = value_at(Config(), key)  # ConfigError for an unknown key
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"--keys {key}: not a number ({value!r}), nothing to search")
        if key in known:
            out.append(known[key])
            continue
        b = BOUNDS[key]
        # an open lower end of 0 (a sigma that divides, a weight): a log floor a millionth of
        # the upper end; a closed 0 is reachable: linear
        low = b.hi * 1e-6 if (b.lo == 0.0 and b.lo_open) else float(b.lo)
        out.append(Tunable(key, low, float(b.hi)))
    if len({t.key for t in out}) != len(out):
        raise ConfigError(f"--keys {','.join(keys)}: a key is given twice")
    return tuple(out)


FAILURE_PENALTY_MM = 1000.0  # a run that stops early or clips persistently scores this


LIKELIHOOD_WEIGHT_MM = 0.1  # measured objective: mm per nat per update of the innovations' NLL


def score_row(row: dict, objective: str = "measured") -> float:
    """One run's score [mm]: its total RMS (measured or true), or the penalty if it failed."""
    value = row.get("true_rms_total_mm" if objective == "true" else "rms_total_mm")
    if (row.get("status") != "completed" or row.get("clipped_fraction", 0.0) > CLIPPED_LIMIT
            or value is None or not math.isfinite(value)):
        return FAILURE_PENALTY_MM
    return float(value)


def run_with_likelihood(job: RunJob) -> dict:
    """run_job, and the run's innovations replayed from its own recording (a temporary
    session): `nll_per_update`, their mean negative log-likelihood per scored update
    (core.estimation), what a lab run also has. In a worker."""
    from core.estimation import load_recording, negative_log_likelihood

    with tempfile.TemporaryDirectory(prefix="dozer-tune-") as tmp:
        row = run_job(dataclasses.replace(job, sessions_dir=tmp, summary_only=False))
        if row["status"] == "completed":
            nll, updates = negative_log_likelihood([load_recording(row["session"])])
            row["nll_per_update"] = nll / updates if updates else math.nan
        row["session"] = ""
    return row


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
    objective: str = "measured"
    # measured objective: the innovations' mean NLL per update at the start and the best
    # (training seeds), the reference the likelihood term counts from
    nll_start: float | None = None
    nll_best: float | None = None


class GainsObjective:
    """Mean score over the seeds of the config `base` with `keys` set to the values, the runs on
    `pool`; evaluations are remembered (Nelder-Mead revisits points). The measured objective
    (`likelihood_weight` > 0) adds the weight times the mean NLL per update above `nll_ref`
    (the first evaluation's, the start, unless set)."""

    def __init__(self, base: Config, keys: Sequence[str], seeds: Sequence[int], pool,
                 objective: str = "measured", on_evaluation: Callable[[], None] | None = None,
                 calibration: Calibration | None = None,
                 likelihood_weight: float = LIKELIHOOD_WEIGHT_MM):
        self.base, self.keys, self.seeds, self.pool = base, tuple(keys), tuple(seeds), pool
        self.calibration = calibration
        self.objective = objective
        self.on_evaluation = on_evaluation or (lambda: None)
        self.weight = likelihood_weight if objective == "measured" else 0.0
        self.nll_ref: float | None = None
        self.cache: dict[tuple, tuple[float, int]] = {}
        self.nll: dict[tuple, float] = {}
        self.log: Callable[[dict], None] | None = None  # each evaluation's values and score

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
        fn = run_with_likelihood if self.weight else run_job
        scores, failed, nlls = [], 0, []
        for _, row in self.pool.map_completed(fn, jobs):
            if isinstance(row, Exception):
                raise row
            score = score_row(row, self.objective)
            failed += score == FAILURE_PENALTY_MM
            scores.append(score)
            nll = row.get("nll_per_update")
            if score != FAILURE_PENALTY_MM and self.weight and nll is not None:
                nlls.append(nll)
        score = sum(scores) / len(scores)
        if nlls:
            self.nll[memo] = nll = sum(nlls) / len(nlls)
            if self.nll_ref is None:
                self.nll_ref = nll
            score += self.weight * (nll - self.nll_ref) if not failed else 0.0
        out = (score, failed)
        self.cache[memo] = out
        self.on_evaluation()
        if self.log is not None:
            self.log({"values": dict(zip(self.keys, values)), "seeds": list(seeds),
                      "score_mm": round(score, 4), "failed": failed,
                      **({"nll_per_update": round(self.nll[memo], 5)} if memo in self.nll else {})})
        return out


def tune_gains(base: Config, controller: str, train_seeds: Sequence[int],
               test_seeds: Sequence[int], pool, budget: int = 60, objective: str = "measured",
               on_evaluation: Callable[[], None] | None = None,
               calibration: Calibration | None = None,
               tunables: Sequence[Tunable] | None = None,
               likelihood_weight: float = LIKELIHOOD_WEIGHT_MM,
               log: Callable[[dict], None] | None = None) -> TuneResult:
    """Nelder-Mead on `tunables` (default: `controller`'s TUNABLES; log-values, or the values
    of a key from 0) from the config's own values, at most `budget` evaluations (each one run
    per training seed, through `calibration` if given); the best on the held-out seeds too.
    `log` is given each evaluation (values, seeds, score), so a search cut short is not lost."""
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
    tunables = tuple(tunables or TUNABLES[controller])
    keys = tuple(t.key for t in tunables)
    start = tuple(float(value_at(base, k)) for k in keys)
    low = np.array([t.to_search(t.low) for t in tunables])
    high = np.array([t.to_search(t.high) for t in tunables])
    x0 = np.clip([t.to_search(v) for t, v in zip(tunables, start)], low, high)
    fn = GainsObjective(base, keys, train_seeds, pool, objective, on_evaluation, calibration,
                        likelihood_weight)
    fn.log = log

    def values(x) -> tuple[float, ...]:
        return tuple(t.from_search(float(u)) for t, u in zip(tunables, x))

    start_train = fn.evaluate(start)[0]  # first: the likelihood term's reference
    # a simplex of 0.5 in log (x1.65) around the start: the gains' scale is unknown within
    # a factor of a few, and a smaller one stalls on the runs' seed-to-seed noise (a key from 0:
    # an eighth of its range)
    simplex = np.vstack([x0] + [np.clip(x0 + 0.5 * np.eye(len(x0))[i], low, high)
                                for i in range(len(x0))])

    def f(x):
        return fn.evaluate(values(x))[0]

    res = minimize(f, x0, method="Nelder-Mead", bounds=list(zip(low, high)),
                   options={"maxfev": budget, "initial_simplex": simplex, "xatol": 0.01,
                            "fatol": 0.005})
    best = tuple(round(float(v), 6) for v in values(res.x))
    if start_train < fn.evaluate(best)[0]:  # never worse than where it began
        best = tuple(round(v, 6) for v in start)
    train_mm, train_failed = fn.evaluate(best)
    test_mm, test_failed = fn.evaluate(best, test_seeds)
    rounded = lambda v: tuple(round(float(x), 6) for x in v)  # noqa: E731
    return TuneResult(controller, keys, start, best, train_mm, test_mm, train_failed,
                      test_failed, len(fn.cache), start_train, objective,
                      fn.nll.get((rounded(start), tuple(train_seeds))),
                      fn.nll.get((rounded(best), tuple(train_seeds))))


def tuned_toml(result: TuneResult, header: Sequence[str] = ()) -> str:
    """A TOML snippet with the controller's name and the tuned keys (the filter's in [filter]),
    usable with --config."""
    tables: dict[str, list[str]] = {"controller": [f"name = {json.dumps(result.controller)}"]}
    for key, value in zip(result.keys, result.best):
        table, _, name = key.rpartition(".")
        tables.setdefault(table, []).append(f"{name} = {value!r}")
    lines = [f"# {h}" for h in header]
    for table, entries in tables.items():
        lines += [f"[{table}]", *entries, ""]
    return "\n".join(lines)
