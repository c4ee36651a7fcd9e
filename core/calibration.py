"""Steering calibration: drives -> fitted circles -> a p(kappa) table per speed (paper, sec. 4).

Each calibration drive holds p constant at one speed. `process_drive` turns its prism track into a
`DriveResult` (CG curvature, fit quality); `combine_repeats` averages the repeats of each p and
merges equal curvatures (the dead zone) so that kappa is strictly increasing; `SpeedCurve` is the
monotone Hermite interpolant p(kappa) the pre-control uses (reference/control.md 5.4), with the
cubic spline beside it only for comparison; `Calibration` interpolates between speeds and is saved
as JSON in `<sessions_dir>/calibrations/<name>.json`.

Choices (reference/control.md 5.2-5.4):
- kappa is positive LEFT; its sign is the turning sense given by p (sign of p - 100), not the fit.
  A drive that turns less than `min_circle_heading_rad` gets the curvature-parametrised arc fit
  (kind "line"), whose sign is its own; one whose curvature is indistinguishable from 0 is a
  "dead_zone" drive and gets kappa = 0.
- Several p with the same curvature (the dead zone) become ONE table point whose p is the
  MIDPOINT of the merged p band ((p_min + p_max) / 2): a straight segment is then commanded in the
  middle of the dead band, the place from which feedback reaches either edge soonest. The merged
  p values stay listed in the point, so the dead zone remains visible.
- Beyond the table ends p(kappa) continues LINEARLY with the Hermite end slope (or is clipped,
  `extrapolation="clip"`); never with the cubic.
"""

from __future__ import annotations

import json
import math
import os
import re
import tempfile
from dataclasses import MISSING, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
from scipy.interpolate import CubicSpline, PchipInterpolator
from scipy.optimize import brentq

from . import circlefit
from .interfaces import DozerError
from .vehicle import p_from_curvature

SCHEMA = "dozer-tui/calibration"
SCHEMA_VERSION = 1

KIND_CIRCLE = "circle"
KIND_LINE = "line"
KIND_DEAD_ZONE = "dead_zone"
KINDS = (KIND_CIRCLE, KIND_LINE, KIND_DEAD_ZONE)
EXTRAPOLATIONS = ("linear", "clip")


class CalibrationError(DozerError):
    """A calibration is missing, unreadable, too small, or does not cover what is asked of it."""


# --------------------------------------------------------------------------------------------
# records


@dataclass(frozen=True)
class DriveResult:
    """One constant-p drive, processed.

    kappa_1pm: CG curvature [1/m], positive left, signed by the turning sense of p (circles) or
    by the fit (near-straight drives); 0 for the dead zone. kappa_fit_1pm: the fitted value with
    the sign of the observed turn, kept for the record. radius_*: None when no circle applies.
    sigma_r_m: standard deviation of the prism radius from the adjustment; sigma_kappa that of
    the CG curvature. outliers: points removed by the outlier step; n_points: points after the
    start transient was dropped (n_transient of them). heading_change_rad: signed, CCW positive;
    path_length_m: of the prism after the transient.
    """

    speed_mps: float
    p: float
    repeat: int
    n_points: int
    kappa_1pm: float
    kappa_fit_1pm: float
    radius_prism_m: float | None
    radius_cg_m: float | None
    sigma_r_m: float | None
    sigma_kappa: float
    residual_rms_m: float
    outliers: int
    heading_change_rad: float
    path_length_m: float
    kind: str
    centre_e_m: float | None = None
    centre_n_m: float | None = None
    n_transient: int = 0
    notes: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise CalibrationError(f"drive kind must be one of {', '.join(KINDS)}, "
                                   f"got {self.kind!r}")


@dataclass(frozen=True)
class CurvePoint:
    """One support point of a p(kappa) table.

    kappa [1/m]: mean over the repeats (0 in the dead zone); p: the p driven, or for merged
    points the midpoint of the merged p values `p_values`; sigma_kappa: standard uncertainty of
    the mean, max(scatter, rms fit sigma) / sqrt(n_repeats); scatter: sample standard deviation
    of the repeats' curvature (0 for a single drive).
    """

    kappa: float
    p: float
    sigma_kappa: float
    n_repeats: int
    scatter: float
    p_values: tuple[float, ...] = ()
    dead_zone: bool = False


@dataclass(frozen=True)
class SpeedCurve:
    """The p(kappa) table of one speed with its monotone Hermite (PCHIP) interpolant.

    points: strictly increasing in kappa and in p. extrapolation: "linear" (end slope of the
    Hermite curve, or the end secant where shape preservation made that slope 0) or "clip".
    """

    speed_mps: float
    points: tuple[CurvePoint, ...]
    extrapolation: str = "linear"
    _pchip: PchipInterpolator = field(init=False, repr=False, compare=False)
    _spline: CubicSpline = field(init=False, repr=False, compare=False)
    _end_slopes: tuple[float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        pts = tuple(sorted(self.points, key=lambda q: q.kappa))
        object.__setattr__(self, "points", pts)
        where = f"calibration table at {self.speed_mps:.3f} m/s"
        if self.extrapolation not in EXTRAPOLATIONS:
            raise CalibrationError(f"{where}: extrapolation must be one of "
                                   f"{', '.join(EXTRAPOLATIONS)}, got {self.extrapolation!r}")
        if len(pts) < 2:
            raise CalibrationError(f"{where}: needs at least 2 curvatures, has {len(pts)}")
        k = self.kappas
        p = self.ps
        if not (np.all(np.isfinite(k)) and np.all(np.isfinite(p))):
            raise CalibrationError(f"{where}: curvature or p is not a finite number")
        if np.any(np.diff(k) <= 0):
            raise CalibrationError(f"{where}: curvatures are not distinct (merge duplicates)")
        if np.any(np.diff(p) <= 0):
            raise CalibrationError(f"{where}: p does not increase with curvature; "
                                   "the table is not invertible")
        pchip = PchipInterpolator(k, p, extrapolate=False)
        d = pchip.derivative()
        slopes = []
        for end, (i, j) in zip((k[0], k[-1]), ((0, 1), (-2, -1))):
            s = float(d(end))
            slopes.append(s if s > 0 else float((p[j] - p[i]) / (k[j] - k[i])))
        object.__setattr__(self, "_pchip", pchip)
        object.__setattr__(self, "_spline", CubicSpline(k, p, extrapolate=False))
        object.__setattr__(self, "_end_slopes", (slopes[0], slopes[1]))

    @property
    def kappas(self) -> np.ndarray:
        return np.array([q.kappa for q in self.points])

    @property
    def ps(self) -> np.ndarray:
        return np.array([q.p for q in self.points])

    @property
    def kappa_range(self) -> tuple[float, float]:
        return self.points[0].kappa, self.points[-1].kappa

    def p_of_kappa(self, kappa):
        """p [%] for curvature kappa [1/m]: PCHIP inside the table, linear or clipped outside."""
        k = np.asarray(kappa, dtype=float)
        k0, k1 = self.kappa_range
        p0, p1 = self.points[0].p, self.points[-1].p
        s0, s1 = self._end_slopes if self.extrapolation == "linear" else (0.0, 0.0)
        out = self._pchip(np.clip(k, k0, k1))
        out = np.where(k <= k0, p0 + s0 * (k - k0), out)  # the ends exactly, not PCHIP's rounding
        out = np.where(k >= k1, p1 + s1 * (k - k1), out)
        return out if out.ndim else float(out)

    def kappa_of_p(self, p):
        """Curvature [1/m] for p [%]: the inverse of `p_of_kappa` (clip mode: clipped at ends)."""
        pv = np.asarray(p, dtype=float)
        flat = np.atleast_1d(pv).ravel()
        k = self.kappas
        ps = self.ps
        res = np.empty_like(flat)
        s0, s1 = self._end_slopes
        for n, y in enumerate(flat):
            if y <= ps[0]:
                res[n] = k[0] + (y - ps[0]) / s0 if self.extrapolation == "linear" else k[0]
            elif y >= ps[-1]:
                res[n] = k[-1] + (y - ps[-1]) / s1 if self.extrapolation == "linear" else k[-1]
            else:
                i = int(np.searchsorted(ps, y, side="right")) - 1
                res[n] = _solve_cubic_piece(self._pchip.c[:, i], k[i], k[i + 1], y)
        out = res.reshape(pv.shape)
        return out if out.ndim else float(out)

    def spline_p_of_kappa(self, kappa):
        """The not-a-knot cubic spline through the table, for comparison only (paper, Figure 6).

        NaN outside the table: it is never extrapolated.
        """
        out = self._spline(np.asarray(kappa, dtype=float))
        return out if np.ndim(out) else float(out)

    def covers(self, kappa_min: float, kappa_max: float) -> bool:
        k0, k1 = self.kappa_range
        tol = 1e-12
        return k0 - tol <= kappa_min and kappa_max <= k1 + tol

    def effective_gauge_m(self) -> float:
        """Gauge B_eff [m] that makes eq. (9) fit the table best (least squares in kappa)."""
        p = self.ps
        g = 2.0 * (p - 100.0) / (100.0 + p)  # kappa * B by eq. (9)
        k = self.kappas
        den = float(g @ k)
        return float(g @ g) / den if den > 0 else math.inf


def _solve_cubic_piece(c, x0: float, x1: float, y: float) -> float:
    """x in [x0, x1] with c0 t^3 + c1 t^2 + c2 t + c3 = y (t = x - x0), the piece increasing.

    Newton steps kept inside a shrinking bracket (bisection when a step leaves it).
    """
    h = x1 - x0
    lo, hi = 0.0, h
    y0 = c[3]
    y1 = ((c[0] * h + c[1]) * h + c[2]) * h + c[3]
    t = h * (y - y0) / (y1 - y0) if y1 != y0 else 0.5 * h
    for _ in range(60):
        f = ((c[0] * t + c[1]) * t + c[2]) * t + c[3] - y
        if f > 0:
            hi = t
        else:
            lo = t
        df = (3.0 * c[0] * t + 2.0 * c[1]) * t + c[2]
        t_new = t - f / df if df > 0 else 0.5 * (lo + hi)
        if not lo <= t_new <= hi:
            t_new = 0.5 * (lo + hi)
        if abs(t_new - t) <= 1e-15 * max(h, 1.0):
            t = t_new
            break
        t = t_new
    return x0 + t


@dataclass(frozen=True)
class Calibration:
    """A complete calibration: the drives, one table per speed, and where it came from.

    created_utc: ISO 8601; instrument: identity of the total station (and the track box);
    vehicle: at least track_gauge_m (geometric) and prism_offset_m; meta: free-form, JSON-able.
    """

    name: str
    created_utc: str
    instrument: dict
    vehicle: dict
    speeds: tuple[float, ...]
    drives: tuple[DriveResult, ...]
    curves: tuple[SpeedCurve, ...]
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        curves = tuple(sorted(self.curves, key=lambda c: c.speed_mps))
        object.__setattr__(self, "curves", curves)
        object.__setattr__(self, "drives", tuple(self.drives))
        object.__setattr__(self, "speeds", tuple(float(s) for s in self.speeds))
        if not curves:
            raise CalibrationError(f"calibration '{self.name}' has no curvature table")
        table_speeds = tuple(c.speed_mps for c in curves)
        if len(set(table_speeds)) != len(table_speeds):
            raise CalibrationError(f"calibration '{self.name}' has two tables for one speed")
        if self.speeds != table_speeds:
            raise CalibrationError(f"calibration '{self.name}': speeds {list(self.speeds)} do not "
                                   f"match its tables {list(table_speeds)}")

    def curve(self, speed_mps: float) -> SpeedCurve:
        """The table driven at exactly this speed (within 0.1 mm/s)."""
        for c in self.curves:
            if abs(c.speed_mps - speed_mps) < 1e-4:
                return c
        raise CalibrationError(f"calibration '{self.name}' has no table at {speed_mps:.3f} m/s "
                               f"(has {_speeds_text(self.speeds)})")

    def _bracket(self, speed_mps: float) -> tuple[SpeedCurve, SpeedCurve, float]:
        """Neighbouring tables and the weight of the upper one; clipped outside the speed range."""
        c = self.curves
        if speed_mps <= c[0].speed_mps:
            return c[0], c[0], 0.0
        if speed_mps >= c[-1].speed_mps:
            return c[-1], c[-1], 0.0
        i = int(np.searchsorted([x.speed_mps for x in c], speed_mps, side="right")) - 1
        lo, hi = c[i], c[i + 1]
        return lo, hi, (speed_mps - lo.speed_mps) / (hi.speed_mps - lo.speed_mps)

    def p_of_kappa(self, kappa, speed_mps: float):
        """p [%] for curvature [1/m] at a speed: linear in speed between the two nearest tables."""
        lo, hi, w = self._bracket(speed_mps)
        if w == 0.0:
            return lo.p_of_kappa(kappa)
        return (1.0 - w) * lo.p_of_kappa(kappa) + w * hi.p_of_kappa(kappa)

    def kappa_of_p(self, p, speed_mps: float):
        """Curvature [1/m] for p [%] at a speed: the inverse of `p_of_kappa` at that speed."""
        lo, hi, w = self._bracket(speed_mps)
        if w == 0.0:
            return lo.kappa_of_p(p)
        pv = np.asarray(p, dtype=float)
        flat = np.atleast_1d(pv).ravel()
        res = np.empty_like(flat)
        for n, y in enumerate(flat):
            # both tables increase, so the blend's root lies between the two single roots
            a, b = sorted((float(lo.kappa_of_p(y)), float(hi.kappa_of_p(y))))
            if b - a < 1e-15:
                res[n] = a
                continue
            f = lambda k: float(self.p_of_kappa(k, speed_mps)) - y  # noqa: E731
            fa, fb = f(a), f(b)
            if fa == 0.0 or fb == 0.0 or fa * fb > 0:  # flat (clipped) ends: take the nearer root
                res[n] = a if abs(fa) <= abs(fb) else b
            else:
                res[n] = brentq(f, a, b, xtol=1e-14, rtol=1e-14)
        out = res.reshape(pv.shape)
        return out if out.ndim else float(out)

    def kappa_range(self, speed_mps: float) -> tuple[float, float]:
        """Curvatures [1/m] both neighbouring tables cover at this speed."""
        lo, hi, w = self._bracket(speed_mps)
        (a0, a1), (b0, b1) = lo.kappa_range, hi.kappa_range
        return max(a0, b0), min(a1, b1)

    def covers(self, kappa_min: float, kappa_max: float, speed_mps: float) -> bool:
        lo, hi, _ = self._bracket(speed_mps)
        return lo.covers(kappa_min, kappa_max) and hi.covers(kappa_min, kappa_max)

    def check_covers(self, kappa_min: float, kappa_max: float, speed_mps: float,
                     needed_by: str = "the trajectory") -> None:
        """Raise CalibrationError unless the tables at this speed span kappa_min..kappa_max [1/m].

        needed_by names the user, e.g. "trajectory 'kidney'".
        """
        if self.covers(kappa_min, kappa_max, speed_mps):
            return
        k0, k1 = self.kappa_range(speed_mps)
        raise CalibrationError(
            f"calibration '{self.name}' covers curvature {k0:.2f}..{k1:.2f} 1/m at "
            f"{speed_mps:.2f} m/s; {needed_by} needs {kappa_min:.2f}..{kappa_max:.2f} 1/m "
            f"(drive more p values beyond the table ends, or choose a gentler path)")

    def drives_at(self, speed_mps: float) -> list[DriveResult]:
        return [d for d in self.drives if abs(d.speed_mps - speed_mps) < 1e-4]


def _speeds_text(speeds: Iterable[float]) -> str:
    return ", ".join(f"{s:.3f}" for s in speeds) + " m/s"


# --------------------------------------------------------------------------------------------
# processing


def process_drive(t, xy, speed_mps: float, p: float, prism_offset_m: float,
                  transient_length_m: float = 0.5, threshold_m: float = 0.005,
                  rng: np.random.Generator | None = None, *, repeat: int = 1,
                  min_circle_heading_rad: float = math.pi / 2,
                  dead_zone_kappa_1pm: float = 0.05, dead_zone_sigmas: float = 3.0,
                  min_points: int = 20) -> DriveResult:
    """Fit one constant-p drive. t [s] (n,), xy (n, 2) prism Easting/Northing [m].

    Drops the first `transient_length_m` of path (the actuator-lag spiral after the p change),
    then: heading change >= min_circle_heading_rad -> robust circle fit (RANSAC, 3-sigma, LM),
    prism circle -> CG circle, kappa = sign(p - 100) / R_cg; otherwise the curvature-parametrised
    arc/line fit (kind "line"), and kind "dead_zone" with kappa = 0 if
    |kappa| <= max(dead_zone_sigmas * sigma_kappa, dead_zone_kappa_1pm).
    """
    where = f"drive p={p:g} repeat {repeat} at {speed_mps:.3f} m/s"
    tt = np.asarray(t, dtype=float)
    pts = np.asarray(xy, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or tt.shape != (len(pts),):
        raise CalibrationError(f"{where}: need times (n,) and positions (n, 2), got "
                               f"{tt.shape} and {pts.shape}")
    finite = np.isfinite(tt) & np.all(np.isfinite(pts), axis=1)
    order = np.argsort(tt[finite], kind="stable")
    pts = pts[finite][order]
    notes: list[str] = []
    if (~finite).sum():
        notes.append(f"{int((~finite).sum())} non-finite rows dropped")
    if len(pts) < 2:
        raise CalibrationError(f"{where}: only {len(pts)} positions recorded")

    _, s = circlefit.decimated_path(pts)
    start = int(np.searchsorted(s, transient_length_m)) if transient_length_m > 0 else 0
    n_transient = start
    pts = pts[start:]
    if len(pts) < min_points:
        raise CalibrationError(f"{where}: only {len(pts)} positions left after dropping the first "
                               f"{transient_length_m} m (path {s[-1]:.2f} m); drive longer")

    turn_sense = float(np.sign(p - 100.0))
    turned = circlefit.heading_change_estimate(pts)
    common = dict(speed_mps=float(speed_mps), p=float(p), repeat=int(repeat),
                  n_points=len(pts), n_transient=n_transient)

    if abs(turned) >= min_circle_heading_rad:
        try:
            fit = circlefit.fit_circle_robust(pts, threshold_m=threshold_m, rng=rng)
        except ValueError as exc:
            raise CalibrationError(f"{where}: circle fit failed: {exc}") from None
        sweep = circlefit.swept_angle(pts[fit.inliers], fit.xc, fit.yc)
        observed_sense = float(np.sign(sweep))
        if turn_sense == 0.0:
            turn_sense = observed_sense
            notes.append("p = 100 yet the drive circled: sign from the observed turn")
        elif observed_sense != turn_sense:
            notes.append(f"observed turn sense {'left' if observed_sense > 0 else 'right'} "
                         f"contradicts p = {p:g}; check the track wiring")
        try:
            r_cg = circlefit.prism_to_cg_radius(fit.r, prism_offset_m)
        except ValueError as exc:
            raise CalibrationError(f"{where}: {exc}") from None
        sigma_r_cg = fit.sigma_r * fit.r / r_cg  # d R_cg / d R_prism = R_prism / R_cg
        if abs(sweep) < 2.0 * math.pi:
            notes.append(f"arc of {math.degrees(abs(sweep)):.0f} deg, less than a full circle")
        return DriveResult(
            **common, kappa_1pm=turn_sense / r_cg, kappa_fit_1pm=observed_sense / r_cg,
            radius_prism_m=fit.r, radius_cg_m=r_cg, sigma_r_m=fit.sigma_r,
            sigma_kappa=sigma_r_cg / (r_cg * r_cg), residual_rms_m=fit.residual_rms_m,
            outliers=fit.n_total - fit.n_used, heading_change_rad=sweep,
            path_length_m=abs(sweep) * fit.r, kind=KIND_CIRCLE, centre_e_m=fit.xc,
            centre_n_m=fit.yc, notes="; ".join(notes))

    try:
        arc = circlefit.fit_arc_curvature(pts, threshold_m=threshold_m)
    except ValueError as exc:
        raise CalibrationError(f"{where}: line fit failed: {exc}") from None
    k_fit = arc.kappa_1pm
    limit = max(dead_zone_sigmas * arc.sigma_kappa, dead_zone_kappa_1pm)
    base = dict(**common, sigma_kappa=arc.sigma_kappa, residual_rms_m=arc.residual_rms_m,
                outliers=arc.n_total - arc.n_used, heading_change_rad=arc.heading_change_rad,
                path_length_m=arc.path_length_m)
    if abs(k_fit) <= limit:
        notes.append(f"fitted curvature {k_fit:+.4f} +- {arc.sigma_kappa:.4f} 1/m is within "
                     f"{limit:.4f} 1/m of 0")
        return DriveResult(**base, kappa_1pm=0.0, kappa_fit_1pm=k_fit, radius_prism_m=None,
                           radius_cg_m=None, sigma_r_m=None, kind=KIND_DEAD_ZONE,
                           notes="; ".join(notes))
    r_prism = 1.0 / abs(k_fit)
    r_cg = math.sqrt(max(r_prism * r_prism - prism_offset_m * prism_offset_m, 0.0)) or r_prism
    if turn_sense != 0.0 and np.sign(k_fit) != turn_sense:
        notes.append(f"curvature {k_fit:+.3f} 1/m turns against p = {p:g}")
    k_cg = math.copysign(1.0 / r_cg, k_fit)
    sigma_kappa = arc.sigma_kappa * (r_prism / r_cg) ** 3  # kappa_cg = (kappa^-2 - d^2)^-1/2
    notes.append(f"turned {math.degrees(abs(arc.heading_change_rad)):.0f} deg: arc/line fit")
    return DriveResult(**{**base, "sigma_kappa": sigma_kappa}, kappa_1pm=k_cg,
                       kappa_fit_1pm=k_cg, radius_prism_m=r_prism, radius_cg_m=r_cg,
                       sigma_r_m=arc.sigma_kappa * r_prism * r_prism, kind=KIND_LINE,
                       notes="; ".join(notes))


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
    """A Calibration from processed drives (tables per speed built by `curves_from_drives`)."""
    curves = curves_from_drives(drives, extrapolation)
    return Calibration(name=name, created_utc=created_utc or _utc_now(),
                       instrument=dict(instrument or {}), vehicle=dict(vehicle or {}),
                       speeds=tuple(c.speed_mps for c in curves), drives=tuple(drives),
                       curves=curves, meta=dict(meta or {}))


def _utc_now() -> str:
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def default_calibration_name(source: str) -> str:
    """The name a new calibration gets unless the operator gives one: source and UTC time, e.g.
    `sim-nominal-20261215T203000Z` (source `sim-nominal`, `geocom`, `sps930`)."""
    return f"{source}-{datetime.now(timezone.utc).strftime('%Y%m%dT%H%M%SZ')}"


# --------------------------------------------------------------------------------------------
# files


def _num(x: float | None) -> float | None:
    """JSON has no inf or NaN: store them as null."""
    if x is None or not math.isfinite(x):
        return None
    return float(x)


def _drive_to_dict(d: DriveResult) -> dict:
    out: dict[str, Any] = {}
    for name in DriveResult.__dataclass_fields__:
        v = getattr(d, name)
        out[name] = _num(v) if isinstance(v, float) else v
    return out


def _curve_to_dict(c: SpeedCurve) -> dict:
    return {"speed_mps": c.speed_mps, "extrapolation": c.extrapolation,
            "effective_gauge_m": _num(c.effective_gauge_m()),
            "points": [{"kappa": q.kappa, "p": q.p, "sigma_kappa": _num(q.sigma_kappa),
                        "n_repeats": q.n_repeats, "scatter": q.scatter,
                        "p_values": list(q.p_values), "dead_zone": q.dead_zone}
                       for q in c.points]}


def calibration_to_dict(cal: Calibration) -> dict:
    return {"schema": SCHEMA, "version": SCHEMA_VERSION, "name": cal.name,
            "created_utc": cal.created_utc, "instrument": cal.instrument, "vehicle": cal.vehicle,
            "speeds_mps": list(cal.speeds), "curves": [_curve_to_dict(c) for c in cal.curves],
            "drives": [_drive_to_dict(d) for d in cal.drives], "meta": cal.meta}


def _opt_float(v) -> float | None:
    return None if v is None else float(v)


def _drive_from_dict(d: dict) -> DriveResult:
    optional = {"radius_prism_m", "radius_cg_m", "sigma_r_m", "centre_e_m", "centre_n_m"}
    kw: dict[str, Any] = {}
    for name, f in DriveResult.__dataclass_fields__.items():
        if name not in d:
            if f.default is not MISSING:
                kw[name] = f.default
                continue
            raise KeyError(name)
        v = d[name]
        if name in optional:
            kw[name] = _opt_float(v)
        elif name in ("repeat", "n_points", "outliers", "n_transient"):
            if isinstance(v, bool) or not isinstance(v, int):
                raise TypeError(f"{name} must be a whole number, got {v!r}")
            kw[name] = v
        elif name in ("kind", "notes"):
            if not isinstance(v, str):
                raise TypeError(f"{name} must be a string, got {v!r}")
            kw[name] = v
        else:
            kw[name] = math.inf if v is None else float(v)
    return DriveResult(**kw)


def _curve_from_dict(d: dict) -> SpeedCurve:
    pts = tuple(CurvePoint(kappa=float(q["kappa"]), p=float(q["p"]),
                           sigma_kappa=math.inf if q["sigma_kappa"] is None
                           else float(q["sigma_kappa"]),
                           n_repeats=int(q["n_repeats"]), scatter=float(q["scatter"]),
                           p_values=tuple(float(v) for v in q.get("p_values", ())),
                           dead_zone=bool(q.get("dead_zone", False)))
                for q in d["points"])
    return SpeedCurve(speed_mps=float(d["speed_mps"]), points=pts,
                      extrapolation=str(d.get("extrapolation", "linear")))


def calibration_from_dict(data: dict) -> Calibration:
    """Inverse of `calibration_to_dict`; raises KeyError/TypeError/ValueError/CalibrationError."""
    if not isinstance(data, dict):
        raise TypeError("the file does not hold a JSON object")
    if data.get("schema") != SCHEMA:
        raise ValueError(f"not a dozer-tui calibration (schema {data.get('schema')!r}, "
                         f"expected {SCHEMA!r})")
    version = data.get("version")
    if not isinstance(version, int) or version > SCHEMA_VERSION or version < 1:
        raise ValueError(f"schema version {version!r} is not supported (this program reads "
                         f"1..{SCHEMA_VERSION})")
    for key, kind in (("instrument", dict), ("vehicle", dict), ("meta", dict), ("curves", list),
                      ("drives", list), ("speeds_mps", list), ("name", str),
                      ("created_utc", str)):
        if key not in data:
            raise KeyError(key)
        if not isinstance(data[key], kind):
            raise TypeError(f"'{key}' must be a {kind.__name__}")
    return Calibration(name=data["name"], created_utc=data["created_utc"],
                       instrument=data["instrument"], vehicle=data["vehicle"],
                       speeds=tuple(float(s) for s in data["speeds_mps"]),
                       drives=tuple(_drive_from_dict(d) for d in data["drives"]),
                       curves=tuple(_curve_from_dict(c) for c in data["curves"]),
                       meta=data["meta"])


def _atomic_write(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def save_calibration(cal: Calibration, path: str | Path) -> Path:
    """Write the calibration as JSON (temp file + os.replace: never half-written). Returns path."""
    p = Path(path)
    text = json.dumps(calibration_to_dict(cal), indent=2, allow_nan=False) + "\n"
    try:
        _atomic_write(p, lambda fh: fh.write(text.encode("utf-8")))
    except OSError as exc:
        raise CalibrationError(f"cannot write calibration file {p}: "
                               f"{exc.strerror or exc}") from None
    return p


def load_calibration(path: str | Path) -> Calibration:
    """Read a calibration file; any problem is a CalibrationError naming the file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CalibrationError(f"calibration file {p} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"calibration file {p} cannot be read: {exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"calibration file {p} is not valid JSON (line {exc.lineno}: "
                               f"{exc.msg}); re-run the calibration or restore the file") from None
    try:
        return calibration_from_dict(data)
    except KeyError as exc:
        raise CalibrationError(f"calibration file {p}: missing entry {exc}") from None
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"calibration file {p}: {exc}") from None
    except CalibrationError as exc:
        raise CalibrationError(f"calibration file {p}: {exc}") from None


_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def library_dir(sessions_dir: str | Path) -> Path:
    return Path(sessions_dir) / "calibrations"


def _check_name(name: str) -> str:
    if not _NAME.match(name) or len(name) > 100:
        raise CalibrationError(f"calibration name {name!r} must start with a letter or digit and "
                               "use only letters, digits, '.', '_' and '-'")
    return name


def save_to_library(cal: Calibration, sessions_dir: str | Path) -> Path:
    """Save as <sessions_dir>/calibrations/<name>.json (replacing one of the same name)."""
    return save_calibration(cal, library_dir(sessions_dir) / f"{_check_name(cal.name)}.json")


def list_library(sessions_dir: str | Path) -> list[str]:
    """Names of the calibrations in the library, sorted."""
    d = library_dir(sessions_dir)
    if not d.is_dir():
        return []
    return sorted(f.stem for f in d.glob("*.json") if f.is_file() and not f.name.startswith("."))


def resolve_calibration(name_or_path: str | Path, sessions_dir: str | Path) -> Path:
    """A path if that file exists, else the library entry of that name (".json" optional)."""
    given = Path(name_or_path)
    if given.is_file():
        return given
    name = str(name_or_path)
    stem = name[:-5] if name.endswith(".json") else name
    if _NAME.match(stem):
        candidate = library_dir(sessions_dir) / f"{stem}.json"
        if candidate.is_file():
            return candidate
    names = list_library(sessions_dir)
    have = f"available: {', '.join(names)}" if names else "the library is empty"
    raise CalibrationError(f"no calibration '{name}': not a file, and not in the library "
                           f"{library_dir(sessions_dir)} ({have})")


# --------------------------------------------------------------------------------------------
# presentation


def plot_calibration(cal: Calibration, png_path: str | Path, samples: int = 400) -> Path:
    """PNG of p over curvature: table points with error bars, Hermite and spline curves per
    speed, and eq. (9) with the geometric gauge (and the fitted effective gauge)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # lazy: core stays light
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 6.0), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    colours = ["tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown"]
    k_all = np.concatenate([c.kappas for c in cal.curves])
    k_lo, k_hi = float(k_all.min()), float(k_all.max())
    for n, c in enumerate(cal.curves):
        col = colours[n % len(colours)]
        v_cm = c.speed_mps * 100.0
        grid = np.linspace(*c.kappa_range, samples)
        ax.plot(grid, c.p_of_kappa(grid), "-", color=col, lw=1.8,
                label=f"{v_cm:.0f} cm/s Hermite (PCHIP)")
        ax.plot(grid, c.spline_p_of_kappa(grid), "--", color=col, lw=1.0, alpha=0.8,
                label=f"{v_cm:.0f} cm/s cubic spline")
        ax.errorbar(c.kappas, c.ps, xerr=[q.sigma_kappa for q in c.points], fmt="o", ms=4,
                    color=col, capsize=3, label=f"{v_cm:.0f} cm/s table points")
        drives = cal.drives_at(c.speed_mps)
        if drives:
            ax.plot([d.kappa_1pm for d in drives], [d.p for d in drives], "x", ms=4, color=col,
                    alpha=0.5)
    gauge = cal.vehicle.get("track_gauge_m")
    grid = np.linspace(k_lo, k_hi, samples)
    if isinstance(gauge, (int, float)) and gauge > 0:
        ok = np.abs(grid * gauge) < 1.9
        ax.plot(grid[ok], p_from_curvature(grid[ok], gauge), ":", color="black", lw=1.2,
                label=f"eq. (9), geometric gauge {gauge:.3f} m")
    b_eff = cal.curves[-1].effective_gauge_m()
    if math.isfinite(b_eff) and b_eff > 0:
        ok = np.abs(grid * b_eff) < 1.9
        ax.plot(grid[ok], p_from_curvature(grid[ok], b_eff), "-.", color="grey", lw=1.0,
                label=f"eq. (9), fitted gauge {b_eff:.3f} m "
                      f"({cal.curves[-1].speed_mps * 100:.0f} cm/s)")
    ax.axhline(100.0, color="0.85", lw=0.8, zorder=0)
    ax.axvline(0.0, color="0.85", lw=0.8, zorder=0)
    ax.set_xlabel("curvature kappa [1/m] (positive left)")
    ax.set_ylabel("steering parameter p [%]")
    ax.set_title(f"Calibration '{cal.name}' ({cal.created_utc})")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    out = Path(png_path)
    _atomic_write(out, lambda fh: fig.savefig(fh, format="png"))
    return out


def _f(x: float | None, fmt: str, scale: float = 1.0) -> str:
    return "-" if x is None or not math.isfinite(x) else format(x * scale, fmt)


def format_calibration(cal: Calibration) -> str:
    """Plain-text report for `dozer-tui calibration show`: tables per speed and fit quality."""
    lines = [f"calibration '{cal.name}'  created {cal.created_utc}"]
    if cal.instrument:
        ident = ", ".join(f"{k}={v}" for k, v in cal.instrument.items() if v not in ("", None))
        lines.append(f"instrument: {ident}")
    if cal.vehicle:
        lines.append("vehicle: " + ", ".join(f"{k}={v}" for k, v in cal.vehicle.items()))
    for c in cal.curves:
        k0, k1 = c.kappa_range
        lines += ["", f"speed {c.speed_mps:.3f} m/s: curvature {k0:+.3f}..{k1:+.3f} 1/m, "
                      f"{len(c.points)} points, extrapolation {c.extrapolation}, "
                      f"fitted gauge {_f(c.effective_gauge_m(), '.4f')} m",
                  f"  {'kappa[1/m]':>10} {'p[%]':>8} {'sigma[1/m]':>10} {'repeats':>7} "
                  f"{'scatter':>8}  note"]
        for q in c.points:
            note = ""
            if len(q.p_values) > 1:
                band = f"p {min(q.p_values):g}..{max(q.p_values):g}"
                note = f"dead zone {band}" if q.dead_zone else f"merged {band}"
            lines.append(f"  {q.kappa:+10.4f} {q.p:8.2f} {q.sigma_kappa:10.4f} {q.n_repeats:7d} "
                         f"{q.scatter:8.4f}  {note}")
        drives = sorted(cal.drives_at(c.speed_mps), key=lambda d: (d.p, d.repeat))
        if drives:
            lines.append(f"  {'p':>6} {'rep':>3} {'kind':>9} {'kappa':>8} {'R_prism':>8} "
                         f"{'R_cg':>8} {'s_r[mm]':>7} {'rms[mm]':>7} {'outl':>4} {'turn[deg]':>9} "
                         f"{'path[m]':>7}  notes")
            for d in drives:
                lines.append(
                    f"  {d.p:6.1f} {d.repeat:3d} {d.kind:>9} {d.kappa_1pm:+8.4f} "
                    f"{_f(d.radius_prism_m, '8.4f'):>8} {_f(d.radius_cg_m, '8.4f'):>8} "
                    f"{_f(d.sigma_r_m, '7.3f', 1e3):>7} {d.residual_rms_m * 1e3:7.2f} "
                    f"{d.outliers:4d} {math.degrees(d.heading_change_rad):9.1f} "
                    f"{d.path_length_m:7.2f}  {d.notes}")
    return "\n".join(lines)
