"""From drives to tables (paper, sec. 4): `process_drive` fits one constant-p drive,
`combine_repeats` turns the drives of one speed into a p(kappa) table, `build_calibration` makes
the Calibration.

Choices:
- A drive's curvature is the mean over consecutive windows (`drift`), its standard error their
  scatter: the speed noise makes a constant-p circle drift, and a single robust circle fit then
  threw away real points and reported a sigma far below the drive-to-drive scatter.
- kappa's sign is the turning sense given by p (sign of p - 100), not the fit. A drive that turns
  less than `min_circle_heading_rad` is of kind "line", whose
  sign is its own; one whose curvature is indistinguishable from 0 is a "dead_zone" drive and gets
  kappa = 0. (The kinds name the shape of the drive; all are fitted by the same windows.)
- Several p with the same curvature (the dead zone) become ONE table point whose p is the
  MIDPOINT of the merged p band ((p_min + p_max) / 2): a straight segment is then commanded in the
  middle of the dead band, the place from which feedback reaches either edge soonest. The merged
  p values stay listed in the point, so the dead zone remains visible.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..files import utc_iso
from .circlefit import decimated_path, heading_change_estimate
from .drift import combine_lags, prism_to_cg_curvature, start_lag, window_count, windowed_curvature
from .maps import choose_map
from .model import (
    KIND_CIRCLE,
    KIND_DEAD_ZONE,
    KIND_LINE,
    Calibration,
    CalibrationError,
    CurvePoint,
    DriveResult,
    SpeedCurve,
)

DEFAULT_WINDOWS = 12  # windows per drive ([calibration] windows)


def process_drive(t, xy, speed_mps: float, p: float, prism_offset_m: float,
                  transient_length_m: float = 0.5, threshold_m: float = 0.005,
                  rng: np.random.Generator | None = None, *, repeat: int = 1,
                  min_circle_heading_rad: float = math.pi / 2,
                  dead_zone_kappa_1pm: float = 0.05, dead_zone_sigmas: float = 3.0,
                  min_points: int = 20, n_windows: int = DEFAULT_WINDOWS,
                  t_command_s: float | None = None, fit_lag: bool = True) -> DriveResult:
    """Fit one constant-p drive. t [s] (n,), xy (n, 2) prism Easting/Northing [m].

    With `t_command_s` [s] (the time p was commanded from standstill), the positions before it
    are the rest position and the start transient gives the actuator lag (`drift.start_lag`;
    not with `fit_lag` False, for the checks during a drive).
    Then drops the first `transient_length_m` of path (the lag's spiral after the p change) and
    estimates the prism curvature from `n_windows` consecutive windows (`drift.windowed_curvature`:
    tolerant of the drift the speed noise gives a circle, with a standard error from the
    windows' scatter), converted to the CG. Heading change >= min_circle_heading_rad: kind
    "circle", kappa signed by p; otherwise kind "line" with the fitted sign, or "dead_zone" with
    kappa = 0 if |kappa| <= max(dead_zone_sigmas * sigma_kappa, dead_zone_kappa_1pm).
    `rng` is accepted for callers of the former RANSAC fit and not used.
    """
    where = f"drive p={p:g} repeat {repeat} at {speed_mps:.3f} m/s"
    tt = np.asarray(t, dtype=float)
    pts = np.asarray(xy, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or tt.shape != (len(pts),):
        raise CalibrationError(f"{where}: need times (n,) and positions (n, 2), got "
                               f"{tt.shape} and {pts.shape}")
    finite = np.isfinite(tt) & np.all(np.isfinite(pts), axis=1)
    order = np.argsort(tt[finite], kind="stable")
    tt, pts = tt[finite][order], pts[finite][order]
    notes: list[str] = []
    if (~finite).sum():
        notes.append(f"{int((~finite).sum())} non-finite rows dropped")
    moving = tt >= t_command_s if t_command_s is not None else np.ones(len(tt), dtype=bool)
    path = pts[moving]
    if len(path) < 2:
        raise CalibrationError(f"{where}: only {len(path)} positions recorded")

    _, s = decimated_path(path)
    start = int(np.searchsorted(s, transient_length_m)) if transient_length_m > 0 else 0
    body = path[start:]
    if len(body) < min_points:
        raise CalibrationError(f"{where}: only {len(body)} positions left after dropping the first "
                               f"{transient_length_m} m (path {s[-1]:.2f} m); drive longer")
    turned = heading_change_estimate(body)
    try:
        win = windowed_curvature(body, window_count(n_windows, turned), threshold_m)
        kappa_cg, dk = prism_to_cg_curvature(win.kappa_1pm, prism_offset_m)
    except ValueError as exc:
        raise CalibrationError(f"{where}: {exc}; drive longer") from None
    lag = start_lag(tt, pts, t_command_s, win.kappa_1pm) \
        if t_command_s is not None and fit_lag else None
    sigma_kappa = win.sigma_kappa * dk
    observed_sense = float(np.sign(win.kappa_1pm))
    r_prism = 1.0 / abs(win.kappa_1pm) if win.kappa_1pm else None
    common = dict(speed_mps=float(speed_mps), p=float(p), repeat=int(repeat),
                  n_points=len(body), n_transient=start, sigma_kappa=sigma_kappa,
                  residual_rms_m=win.residual_rms_m, outliers=win.n_total - win.n_used,
                  heading_change_rad=turned, path_length_m=float(s[-1] - s[start]),
                  n_windows=win.n_windows, lag_s=lag.lag_s if lag else None,
                  lag_sigma_s=lag.sigma_s if lag else None, centre_e_m=None, centre_n_m=None)
    radii = dict(radius_prism_m=r_prism, radius_cg_m=1.0 / abs(kappa_cg) if kappa_cg else None,
                 sigma_r_m=win.sigma_kappa * r_prism ** 2 if r_prism else None)

    if abs(turned) >= min_circle_heading_rad:
        turn_sense = float(np.sign(p - 100.0))
        if turn_sense == 0.0:
            turn_sense = observed_sense
            notes.append("p = 100 yet the drive circled: sign from the observed turn")
        elif observed_sense != turn_sense:
            notes.append(f"observed turn sense {'left' if observed_sense > 0 else 'right'} "
                         f"contradicts p = {p:g}; check the track wiring")
        if abs(turned) < 2.0 * math.pi:
            notes.append(f"arc of {math.degrees(abs(turned)):.0f} deg, less than a full circle")
        return DriveResult(**common, **radii, kappa_1pm=turn_sense * abs(kappa_cg),
                           kappa_fit_1pm=kappa_cg, kind=KIND_CIRCLE, notes="; ".join(notes))

    limit = max(dead_zone_sigmas * sigma_kappa, dead_zone_kappa_1pm)
    if abs(kappa_cg) <= limit:
        notes.append(f"fitted curvature {kappa_cg:+.4f} +- {sigma_kappa:.4f} 1/m is within "
                     f"{limit:.4f} 1/m of 0")
        return DriveResult(**common, kappa_1pm=0.0, kappa_fit_1pm=kappa_cg, radius_prism_m=None,
                           radius_cg_m=None, sigma_r_m=None, kind=KIND_DEAD_ZONE,
                           notes="; ".join(notes))
    if p != 100.0 and observed_sense != np.sign(p - 100.0):
        notes.append(f"curvature {kappa_cg:+.3f} 1/m turns against p = {p:g}")
    notes.append(f"turned {math.degrees(abs(turned)):.0f} deg: arc/line fit")
    return DriveResult(**common, **radii, kappa_1pm=kappa_cg, kappa_fit_1pm=kappa_cg,
                       kind=KIND_LINE, notes="; ".join(notes))


@dataclass
class _Block:
    drives: list[DriveResult]
    p_values: list[float]
    dead: bool

    @property
    def kappa(self) -> float:
        if self.dead:
            return 0.0
        return float(np.mean([d.kappa_1pm for d in self.drives]))


def combine_repeats(drives: Sequence[DriveResult]) -> list[CurvePoint]:
    """Table points of ONE speed, sorted by kappa, strictly increasing in kappa and p.

    Repeats of a p are averaged. Then, in order of p, neighbours whose curvature does not
    increase are pooled (pool-adjacent-violators): the dead zone (all kappa = 0) becomes one point
    at kappa = 0, and a noise inversion becomes one point at the pooled mean. A pooled point's p
    is the midpoint of its p band, its members listed in `p_values`.
    """
    if not drives:
        raise CalibrationError("no drives to combine")
    speeds = sorted({round(d.speed_mps, 6) for d in drives})
    if len(speeds) > 1:
        raise CalibrationError(f"combine_repeats takes drives of one speed, got {speeds} m/s")
    by_p: dict[float, list[DriveResult]] = {}
    for d in drives:
        by_p.setdefault(round(d.p, 9), []).append(d)
    blocks: list[_Block] = []
    for p in sorted(by_p):
        group = by_p[p]
        blocks.append(_Block(list(group), [p], all(d.kind == KIND_DEAD_ZONE for d in group)))
        while len(blocks) >= 2 and blocks[-2].kappa >= blocks[-1].kappa:
            b = blocks.pop()
            a = blocks.pop()
            blocks.append(_Block(a.drives + b.drives, a.p_values + b.p_values, a.dead or b.dead))
    return [_point(b) for b in blocks]


def _point(b: _Block) -> CurvePoint:
    n = len(b.drives)
    # scatter from the fitted values in the dead zone, where kappa_1pm is 0 by definition
    ks = np.array([d.kappa_fit_1pm if b.dead else d.kappa_1pm for d in b.drives])
    scatter = float(np.std(ks, ddof=1)) if n > 1 else 0.0
    fit_sigma = float(np.sqrt(np.mean([d.sigma_kappa ** 2 for d in b.drives])))
    p = 0.5 * (min(b.p_values) + max(b.p_values))
    return CurvePoint(kappa=b.kappa, p=float(p), sigma_kappa=max(scatter, fit_sigma) / math.sqrt(n),
                      n_repeats=n, scatter=scatter, p_values=tuple(float(v) for v in b.p_values),
                      dead_zone=b.dead)


def curves_from_drives(drives: Sequence[DriveResult],
                       extrapolation: str = "linear") -> tuple[SpeedCurve, ...]:
    """One SpeedCurve per speed in the drives, slowest first."""
    by_speed: dict[float, list[DriveResult]] = {}
    for d in drives:
        by_speed.setdefault(round(d.speed_mps, 6), []).append(d)
    return tuple(SpeedCurve(speed_mps=v, points=tuple(combine_repeats(ds)),
                            extrapolation=extrapolation) for v, ds in sorted(by_speed.items()))


def build_calibration(name: str, drives: Sequence[DriveResult], *, instrument: dict | None = None,
                      vehicle: dict | None = None, meta: dict | None = None,
                      extrapolation: str = "linear", created_utc: str | None = None) -> Calibration:
    """A Calibration from processed drives (tables per speed built by `curves_from_drives`), with
    the actuator lag of the drives' start transients (`drift.combine_lags`) and the steering map
    its runs use, chosen by cross-validation (`maps.choose_map`)."""
    curves = curves_from_drives(drives, extrapolation)
    lag_s, lag_sigma_s = combine_lags([d.lag_s for d in drives])
    return Calibration(name=name, created_utc=created_utc or utc_iso(timespec="seconds"),
                       instrument=dict(instrument or {}), vehicle=dict(vehicle or {}),
                       speeds=tuple(c.speed_mps for c in curves), drives=tuple(drives),
                       curves=curves, meta=dict(meta or {}), actuator_lag_s=lag_s,
                       actuator_lag_sigma_s=lag_sigma_s, map_choice=choose_map(curves))
