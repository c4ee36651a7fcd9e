"""What a calibration is: the processed drives, the p(kappa) table of each speed with its
monotone Hermite interpolant, and `Calibration`, which maps p <-> kappa at any speed.

kappa is the CG curvature [1/m], positive LEFT; p = 100 v_right / v_left. Beyond the table ends
p(kappa) continues LINEARLY with the Hermite end slope (or is clipped, `extrapolation="clip"`),
never with the cubic spline, which is kept only for comparison (paper, Figure 6).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline, PchipInterpolator
from scipy.optimize import brentq

from ..interfaces import DozerError

KIND_CIRCLE = "circle"
KIND_LINE = "line"
KIND_DEAD_ZONE = "dead_zone"
KINDS = (KIND_CIRCLE, KIND_LINE, KIND_DEAD_ZONE)
EXTRAPOLATIONS = ("linear", "clip")
# The Hermite variant: scipy's PchipInterpolator sets the inner slopes by Fritsch & Butland's
# (1984) weighted harmonic mean (zero where the data turn) and the end slopes one-sided (Moler);
# that satisfies Fritsch & Carlson's (1980) monotonicity conditions, so it never overshoots.
PCHIP_VARIANT = ("PCHIP: Fritsch-Butland harmonic-mean slopes, one-sided ends "
                 "(scipy PchipInterpolator)")
POLY_MAX_DEGREE = 5
MAP_PCHIP = "pchip"
MAP_EQ9 = "eq9"
MAPS = (MAP_EQ9, MAP_PCHIP)  # the simpler first: a tie of their cross-validated errors goes to it


class CalibrationError(DozerError):
    """A calibration is missing, unreadable, too small, or does not cover what is asked of it."""


@dataclass(frozen=True)
class DriveResult:
    """One constant-p drive, processed.

    kappa_1pm: CG curvature [1/m], positive left, signed by the turning sense of p (circles) or
    by the fit (near-straight drives); 0 for the dead zone. kappa_fit_1pm: the fitted value with
    the sign of the observed turn, kept for the record. radius_*: None when no circle applies.
    sigma_kappa: standard error of the CG curvature, from the scatter of the `n_windows` window
    estimates (drift included; `drift.windowed_curvature`); sigma_r_m: that of the prism radius.
    outliers: points removed by the windows' outlier steps; n_points: points after the start
    transient was dropped (n_transient of them). heading_change_rad: signed, CCW positive;
    path_length_m: of the prism after the transient. lag_s, lag_sigma_s: the actuator lag fitted
    to the start transient and its adjustment sigma (None: no rest position before the start).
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
    n_windows: int = 0  # windows of the drift-tolerant estimate (0: a file from before them)
    lag_s: float | None = None  # actuator lag from the start transient [s]
    lag_sigma_s: float | None = None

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
            # PCHIP sets an end derivative to (nearly) zero where the table's slope changes sign
            # of curvature there; as an extrapolation slope that sends kappa_of_p beyond the table
            # to 1e16 1/m. At least half the end interval's chord slope keeps the inverse sane.
            chord = float((p[j] - p[i]) / (k[j] - k[i]))
            slopes.append(max(float(d(end)), 0.5 * chord))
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

    def polynomial_degree(self) -> int:
        """Degree of the comparison regression: below the interpolating one, at most 5."""
        return max(1, min(POLY_MAX_DEGREE, len(self.points) - 2))

    def polynomial_p_of_kappa(self, kappa):
        """Least-squares polynomial through the table (degree `polynomial_degree`), for
        comparison only: the paper's simplest choice, whose overshoot is why it uses Hermite.

        NaN outside the table: it is never extrapolated.
        """
        poly = np.polynomial.Polynomial.fit(self.kappas, self.ps, self.polynomial_degree())
        k = np.asarray(kappa, dtype=float)
        k0, k1 = self.kappa_range
        out = np.where((k >= k0) & (k <= k1), poly(k), np.nan)
        return out if out.ndim else float(out)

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
class MapChoice:
    """Which steering map a calibration's runs use, and why (`maps.choose_map`).

    map: one of MAPS. cv_error_1pm: each candidate's cross-validated error [1/m] (None: it
    could not be evaluated), the weighted RMS of the held-out nodes' residuals; margin_1pm: one
    standard error of their paired difference, on the same scale; nodes: how many were held
    out; method: how; reason: the choice in a sentence for the manifest and `calibration show`.
    """

    map: str
    cv_error_1pm: dict
    margin_1pm: float | None
    nodes: int
    method: str
    reason: str

    def __post_init__(self) -> None:
        if self.map not in MAPS:
            raise CalibrationError(f"steering map must be one of {', '.join(MAPS)}, "
                                   f"got {self.map!r}")

    def record(self) -> dict:
        return {"map": self.map, "cv_error_1pm": dict(self.cv_error_1pm),
                "margin_1pm": self.margin_1pm, "nodes": self.nodes, "method": self.method,
                "reason": self.reason}


@dataclass(frozen=True)
class Calibration:
    """A complete calibration: the drives, one table per speed, and where it came from.

    created_utc: ISO 8601; instrument: identity of the total station (and of the interface box,
    if given); vehicle: at least track_gauge_m (geometric) and prism_offset_m; meta: free-form,
    JSON-able. actuator_lag_s, actuator_lag_sigma_s: the dozer's actuator lag from the drives'
    start transients and its standard error [s] (None: a calibration from before they were
    identified; the filter then keeps its configured lag). map_choice: the steering map its
    runs use by cross-validation (None: a file from before the choice; its runs keep the PCHIP
    table they were made with).
    """

    name: str
    created_utc: str
    instrument: dict
    vehicle: dict
    speeds: tuple[float, ...]
    drives: tuple[DriveResult, ...]
    curves: tuple[SpeedCurve, ...]
    meta: dict = field(default_factory=dict)
    actuator_lag_s: float | None = None
    actuator_lag_sigma_s: float | None = None
    map_choice: MapChoice | None = None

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
            def f(k, y=y):
                return float(self.p_of_kappa(k, speed_mps)) - y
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

    def effective_gauge(self) -> tuple[float, float]:
        """The gauge B_eff [m] that makes eq. (9) fit every table point best, and its standard
        error [m] (`effective_gauge_of` the tables)."""
        return effective_gauge_of(self.curves)


def gauge_usable(gauge_m: float) -> bool:
    """Whether a fitted gauge [m] can steer a run: within the range of
    `controller.effective_gauge_m` (above 0, at most 2 m)."""
    return math.isfinite(gauge_m) and 0.0 < gauge_m <= 2.0


def effective_gauge_of(curves: Iterable[SpeedCurve]) -> tuple[float, float]:
    """The gauge B_eff [m] that makes eq. (9) fit the tables' points best, and its standard
    error [m]: weighted least squares of kappa_i = g_i / B_eff over the points outside the dead
    zone (g_i = kappa B by eq. (9), weights 1 / sigma_i^2), the error scaled up by the misfit
    when eq. (9) does not describe the dozer within the points' errors (slip). (inf, inf) when
    eq. (9) cannot be fitted (fewer than 2 such points, or no positive gauge)."""
    g, k, w = [], [], []
    for c in curves:
        for q in c.points:
            if q.dead_zone or q.kappa == 0.0 or not q.sigma_kappa > 0:
                continue
            g.append(2.0 * (q.p - 100.0) / (100.0 + q.p))
            k.append(q.kappa)
            w.append(1.0 / q.sigma_kappa ** 2 if math.isfinite(q.sigma_kappa) else 0.0)
    g_a, k_a, w_a = np.array(g), np.array(k), np.array(w)
    den = float(np.sum(w_a * g_a * g_a))
    if len(g) < 2 or den <= 0:
        return math.inf, math.inf
    u = float(np.sum(w_a * g_a * k_a)) / den  # 1 / B_eff
    if u <= 0:
        return math.inf, math.inf
    chi2 = float(np.sum(w_a * (k_a - u * g_a) ** 2)) / (len(g) - 1)
    sigma_u = math.sqrt(max(chi2, 1.0) / den)
    return 1.0 / u, sigma_u / (u * u)


def _speeds_text(speeds: Iterable[float]) -> str:
    return ", ".join(f"{s:.3f}" for s in speeds) + " m/s"
