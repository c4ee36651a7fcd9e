"""From drives to tables (paper, sec. 4): `process_drive` fits one constant-p drive,
`combine_repeats` turns the drives of one speed into a p(kappa) table, `build_calibration` makes
the Calibration.

Choices:
- kappa's sign is the turning sense given by p (sign of p - 100), not the fit. A drive that turns
  less than `min_circle_heading_rad` gets the curvature-parametrised arc fit (kind "line"), whose
  sign is its own; one whose curvature is indistinguishable from 0 is a "dead_zone" drive and gets
  kappa = 0.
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

from .. import circlefit
from ..files import utc_iso
from .model import (KIND_CIRCLE, KIND_DEAD_ZONE, KIND_LINE, Calibration, CalibrationError,
                    CurvePoint, DriveResult, SpeedCurve)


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
    return Calibration(name=name, created_utc=created_utc or utc_iso(timespec="seconds"),
                       instrument=dict(instrument or {}), vehicle=dict(vehicle or {}),
                       speeds=tuple(c.speed_mps for c in curves), drives=tuple(drives),
                       curves=curves, meta=dict(meta or {}))
