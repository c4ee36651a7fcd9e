"""The filter's noise from recorded sessions: maximum likelihood of the innovations (`fit_noise`).

A filter whose noise is right produces white innovations nu with covariance S, so the
likelihood of a recording given the `[filter]` values is the product of their Gaussian
densities (the prediction-error decomposition). The negative log-likelihood summed over the
scored updates of every replay, 0.5 (log det S + min(d2, gate)) + log(2 pi): a position the gate
rejects counts as if at the gate (the outlier it is taken for), which keeps the objective
continuous. It needs the positions and the commands only, never the simulator's truth.

The search runs on the logarithms of the positive values (relative steps) and on the signed
ones (`slip_mean`, `icr_shift_m`) in units of their SCALE, bounded by core.config.BOUNDS; L-BFGS-B
with forward differences. Uncertainty: the inverse Hessian of the negative log-likelihood in
those coordinates at the optimum (central differences), carried back to the value. Where the
Hessian is not positive definite (a flat or a saddle direction: the gate's kink, a value the
data hardly identify), each value whose own curvature is positive gets its conditional
uncertainty, 1 / sqrt(H_ii), the one it has with the others held, and says so.

The model's terms (TERMS: the lag, the mean slip, the skid, the coloured turn-rate disturbance)
join the fit one at a time, in the order asked, each only if it earns its place: a
likelihood-ratio test against the fit without it (2 dNLL above the chi-square 95 % point for its
number of values). Each test fits the term's own values with the others held (a re-fit of all
could only gain more: the test is on the safe side, and a replay costs a second); the terms
kept are then fitted together with the rest.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..config import BOUNDS
from ..interfaces import ConfigError
from .replay import innovation_stats, replay

if TYPE_CHECKING:
    from ..config import FilterConfig
    from .recording import Recording

# the noise terms fitted by default: the total station's along and across the line of sight,
# the motion model's on the speed and on the turn rate
FIT_KEYS = ("sigma_meas_m", "sigma_cross_m", "sigma_speed_rel", "sigma_omega_base_radps",
            "sigma_omega_rel")
# the model's terms a fit may add, each with the [filter] values it fits
TERMS = {
    "lag": ("model_lag_s",),
    "slip": ("slip_mean",),
    "skid": ("icr_shift_m",),
    "coloured": ("omega_bias_corr_s", "sigma_omega_bias_radps"),
}
# where a term that is off starts (0 is no term: the search needs a value that is one)
TERM_START = {"omega_bias_corr_s": 1.0, "sigma_omega_bias_radps": 0.01}
# signed values, searched linearly in these units (a log needs a sign)
SCALE = {"slip_mean": 0.01, "icr_shift_m": 0.01}
LR_CHI2_95 = {1: 3.841, 2: 5.991}
LOG_2PI = math.log(2.0 * math.pi)
HESSIAN_STEP = 0.02  # in the search's coordinates: 2 % of a value, 0.02 of a SCALE
GRADIENT_STEP = 1e-4


def negative_log_likelihood(recordings: Sequence[Recording],
                            values: dict[str, float] | None = None) -> tuple[float, int]:
    """(NLL, scored updates) of the recordings' innovations with these `[filter]` values
    replacing each recording's own."""
    total, count = 0.0, 0
    for rec in recordings:
        fcfg = dataclasses.replace(rec.cfg.filter, **values) if values else rec.cfg.filter
        r = replay(rec, fcfg, track=False)
        idx = r.scored()
        det = r.s_ee[idx] * r.s_nn[idx] - r.s_en[idx] ** 2
        d2 = np.minimum(r.nis[idx], r.gate)
        total += float(np.sum(0.5 * (np.log(det) + d2) + LOG_2PI))
        count += idx.size
    return total, count


def bounds_of(key: str) -> tuple[float, float]:
    """(lo, hi) of `filter.key` from core.config.BOUNDS; for a value searched in logs a lower end
    of 0 becomes a millionth of the upper (a log needs a positive floor; that little is none)."""
    b = BOUNDS[f"filter.{key}"]
    lo = b.lo if b.lo > 0 or key in SCALE else b.hi * 1e-6
    return float(lo), float(b.hi)


def _to_x(key: str, value: float) -> float:
    """A value in the search's coordinate: its logarithm, or a signed one in units of SCALE."""
    return value / SCALE[key] if key in SCALE else math.log(value)


def _from_x(key: str, x: float) -> float:
    return x * SCALE[key] if key in SCALE else math.exp(x)


@dataclass
class NoiseFit:
    """The fitted `[filter]` values. keys: fitted; start, values, sigma: per key (sigma NaN
    where undetermined: at a bound, or the curvature not positive); at_bound: the keys the
    optimum sits on a bound of; nll_start, nll over `updates` scored innovations; stats_before,
    stats_after: innovation_stats with the start and the fitted values; terms: what the test of
    each model term found, one line each."""

    keys: tuple[str, ...]
    start: dict[str, float]
    values: dict[str, float]
    sigma: dict[str, float]
    at_bound: tuple[str, ...]
    nll_start: float
    nll: float
    updates: int
    sessions: tuple[str, ...]
    stats_before: dict
    stats_after: dict
    evaluations: int
    message: str
    terms: tuple[str, ...] = ()
    extra: dict = field(default_factory=dict)
    conditional: bool = False  # sigma with the other values held (the Hessian not definite)

    def toml(self, keys: Sequence[str] | None = None) -> str:
        """A `[filter]` table for --config: the fitted values `keys` (default all) with their
        uncertainty."""
        keys = self.keys if keys is None else tuple(keys)
        unknown = [k for k in keys if k not in self.values]
        if unknown:
            raise ConfigError(f"filter fit: {', '.join(unknown)} was not fitted (fitted: "
                              f"{', '.join(self.keys)})")
        b, a = self.stats_before, self.stats_after
        lines = [f"# dozer-tui filter fit: maximum likelihood of the innovations over "
                 f"{len(self.sessions)} session(s), {self.updates} updates",
                 *(f"#   {name}" for name in self.sessions),
                 f"# mean NIS {b.get('mean_nis', math.nan):.3f} -> "
                 f"{a.get('mean_nis', math.nan):.3f} (expected 2), outside the 95 % band "
                 f"{100 * b.get('outside_95', math.nan):.1f} % -> "
                 f"{100 * a.get('outside_95', math.nan):.1f} % (expected 5 %)"]
        lines.extend(f"# {note}" for note in self.terms)
        lines.append("[filter]")
        for key in keys:
            v, s = self.values[key], self.sigma[key]
            note = "at its bound" if key in self.at_bound else (
                f"+- {s:.2g}{' (others held)' if self.conditional else ''}"
                if math.isfinite(s) else "uncertainty not determined")
            lines.append(f"{key} = {float(f'{v:.4g}')!r}  # {note}")
        return "\n".join(lines) + "\n"


def fit_noise(recordings: Sequence[Recording], keys: Sequence[str] = FIT_KEYS, *,
              terms: Sequence[str] = ("lag",), max_iter: int = 60, uncertainty: bool = True,
              progress: Callable[[str], None] | None = None) -> NoiseFit:
    """Fit `keys` of `[filter]` (shared by all recordings; every other value stays each
    recording's own) from the start values of the first recording. `terms`: the model terms
    (TERMS) to test, in order, each kept if it earns its place. `max_iter`: L-BFGS-B iterations
    per fit."""
    if not recordings:
        raise ConfigError("filter fit needs at least one session")
    unknown = [t for t in terms if t not in TERMS]
    if unknown:
        raise ConfigError(f"filter fit: unknown term {', '.join(unknown)} (known: "
                          f"{', '.join(TERMS)})")
    for key in keys:
        if f"filter.{key}" not in BOUNDS or not isinstance(
                getattr(recordings[0].cfg.filter, key, None), float):
            raise ConfigError(f"filter fit: {key} is not a [filter] number")
    say = progress or (lambda msg: None)
    fcfg0 = recordings[0].cfg.filter
    start = _start_values(fcfg0, keys)
    counter = {"n": 0}
    nll0, updates = negative_log_likelihood(recordings, start)
    counter["n"] += 1
    if updates == 0:
        raise ConfigError("filter fit: the sessions hold no scored innovations (too short?)")
    say(f"start: NLL {nll0:.1f} over {updates} updates")
    values, nll, message = _optimise(recordings, start, max_iter, counter, say)
    notes = []
    for term in terms:
        added = tuple(k for k in TERMS[term] if k not in values)
        if not added:
            continue
        trial = _start_values(fcfg0, added, off_start=True)
        values_t, nll_t, message_t = _optimise(recordings, trial, max_iter, counter, say,
                                               held=values)
        gain = 2.0 * (nll - nll_t)
        limit = LR_CHI2_95[len(added)]
        found = ", ".join(f"{k} {values_t[k]:.4g}" for k in added)
        if gain > limit:
            note = f"{term} fitted ({found}): 2 dNLL = {gain:.1f} > {limit} (it earns its place)"
            values, nll, message = values_t, nll_t, message_t
        else:
            note = (f"{term} not fitted: 2 dNLL = {gain:.1f} <= {limit} ({found} would not "
                    f"earn its place); each session's own kept")
        notes.append(note)
        say(note)
    if len(values) > len(start):  # the terms kept, fitted together with the rest
        values, nll, message = _optimise(recordings, values, max_iter, counter, say)
    fitted = tuple(values)
    at_bound = tuple(k for k in fitted if _on_bound(k, values[k]))
    sigma = {k: math.nan for k in fitted}
    conditional = False
    if uncertainty:
        free = [k for k in fitted if k not in at_bound]
        x_sigma, conditional = _x_sigmas(recordings, values, free, counter)
        sigma.update(x_sigma)
        sigma = {k: (s * (SCALE[k] if k in SCALE else values[k])) if math.isfinite(s)
                 else math.nan for k, s in sigma.items()}
    start_all = {**start, **_start_values(fcfg0, fitted)}
    before = innovation_stats([replay(r, dataclasses.replace(r.cfg.filter, **start), False)
                               for r in recordings])
    after = innovation_stats([replay(r, dataclasses.replace(r.cfg.filter, **values), False)
                              for r in recordings])
    return NoiseFit(keys=fitted, start=start_all, values=values, sigma=sigma, at_bound=at_bound,
                    nll_start=nll0, nll=nll, updates=updates,
                    sessions=tuple(r.name for r in recordings), stats_before=before,
                    stats_after=after, evaluations=counter["n"], message=message,
                    terms=tuple(notes), conditional=conditional)


def _start_values(fcfg: FilterConfig, keys: Sequence[str], off_start: bool = False
                  ) -> dict[str, float]:
    """The start of the search: the configured values, inside the bounds (a sigma_cross_m of 0,
    isotropic noise, starts as sigma_meas_m; with `off_start` a term that is off as TERM_START)."""
    out = {}
    for key in keys:
        v = float(getattr(fcfg, key))
        if key == "sigma_cross_m" and v <= 0.0:
            v = fcfg.sigma_meas_m
        if off_start and v <= 0.0 and key in TERM_START:
            v = TERM_START[key]
        lo, hi = bounds_of(key)
        out[key] = min(max(v, lo), hi)
    return out


def _on_bound(key: str, value: float) -> bool:
    lo, hi = bounds_of(key)
    x = _to_x(key, value)
    return abs(x - _to_x(key, lo)) < 1e-3 or abs(x - _to_x(key, hi)) < 1e-3


def _optimise(recordings, start: dict[str, float], max_iter: int, counter: dict,
              say: Callable[[str], None], held: dict[str, float] | None = None
              ) -> tuple[dict[str, float], float, str]:
    """Fit the values `start` names from there, with `held` values fixed; returns all the
    values (held ones too), the NLL and the optimizer's message."""
    from scipy.optimize import minimize

    keys = list(start)
    held = held or {}
    _, updates = negative_log_likelihood(recordings, {**held, **start})
    counter["n"] += 1

    def f(x: np.ndarray) -> float:
        counter["n"] += 1
        nll, _ = negative_log_likelihood(recordings, {**held, **_values(keys, x)})
        return nll / updates if math.isfinite(nll) else 1e6

    x0 = np.array([_to_x(k, start[k]) for k in keys])
    bounds = [tuple(_to_x(k, b) for b in bounds_of(k)) for k in keys]
    res = minimize(f, x0, method="L-BFGS-B", bounds=bounds,
                   options={"maxiter": max_iter, "eps": GRADIENT_STEP,
                            "ftol": 1e-12, "gtol": 1e-7})
    values = {**held, **_values(keys, res.x)}
    nll = float(res.fun) * updates
    say(f"fit of {', '.join(keys)}: NLL {nll:.1f} after {res.nit} iterations ({res.message})")
    return values, nll, str(res.message)


def _values(keys: Sequence[str], x: np.ndarray) -> dict[str, float]:
    return {k: _from_x(k, float(v)) for k, v in zip(keys, x, strict=True)}


def _x_sigmas(recordings, values: dict[str, float], free: list[str], counter: dict
              ) -> tuple[dict[str, float], bool]:
    """Standard deviations of the `free` values in the search's coordinates (_to_x): the square
    roots of the inverse Hessian's diagonal (central differences of step HESSIAN_STEP), and
    False; where the Hessian is not positive definite the conditional ones, 1 / sqrt(H_ii)
    (NaN where H_ii is not positive), and True."""
    n = len(free)
    if n == 0:
        return {}, False
    x0 = np.array([_to_x(k, values[k]) for k in free])
    h = HESSIAN_STEP

    def nll(x: np.ndarray) -> float:
        counter["n"] += 1
        return negative_log_likelihood(recordings, {**values, **_values(free, x)})[0]

    f0 = nll(x0)
    hess = np.zeros((n, n))
    step = np.eye(n) * h
    plus = [nll(x0 + step[i]) for i in range(n)]
    minus = [nll(x0 - step[i]) for i in range(n)]
    for i in range(n):
        hess[i, i] = (plus[i] - 2.0 * f0 + minus[i]) / h ** 2
    for i in range(n):
        for j in range(i + 1, n):
            fpp = nll(x0 + step[i] + step[j])
            fmm = nll(x0 - step[i] - step[j])
            # f(x+hi+hj) + f(x-hi-hj) = 2 f0 + h^2 (Hii + Hjj + 2 Hij) + O(h^4)
            hess[i, j] = hess[j, i] = ((fpp + fmm - 2.0 * f0) / h ** 2
                                       - hess[i, i] - hess[j, j]) / 2.0
    eig = np.linalg.eigvalsh(hess) if np.isfinite(hess).all() else np.array([-1.0])
    if eig.min() > 0:
        cov = np.linalg.inv(hess)
        return {k: math.sqrt(cov[i, i]) for i, k in enumerate(free)}, False
    # not a minimum in every direction: no joint figure; each value's own, the others held
    return {k: 1.0 / math.sqrt(hess[i, i]) if hess[i, i] > 0 else math.nan
            for i, k in enumerate(free)}, True
