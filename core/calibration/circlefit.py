"""Circle and near-straight-line fits for the steering calibration (paper, sec. 4).

Points are an (n, 2) array of plane coordinates [m] (Easting, Northing) in time order. Circles:
Taubin's algebraic fit starts a Levenberg-Marquardt adjustment of the radial residuals; outliers
go by RANSAC (3-point circles) and then iterated 3-sigma on the radial residuals. Drives that
turn too little for a circle get `fit_arc_curvature`, a geometric fit parametrised by curvature
that stays regular at kappa = 0 (a straight line is the circle with kappa = 0).

Pure numpy/scipy; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares


def _as_points(xy, minimum: int) -> np.ndarray:
    pts = np.asarray(xy, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"expected an (n, 2) array of points, got shape {pts.shape}")
    if len(pts) < minimum:
        raise ValueError(f"need at least {minimum} points, got {len(pts)}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points contain NaN or infinity")
    return pts


# --------------------------------------------------------------------------------------------
# circles


@dataclass(frozen=True)
class CircleFit:
    """A fitted circle [m] with the standard deviations from the adjustment.

    sigma_* come from covariance = s0^2 (J^T J)^-1 with s0^2 = sum(res^2) / (n_used - 3);
    residual_rms_m is the RMS of the radial residuals of the points used; `inliers` is a mask
    over all n_total points given to the fit.
    """

    xc: float
    yc: float
    r: float
    sigma_r: float
    sigma_xc: float
    sigma_yc: float
    residual_rms_m: float
    n_used: int
    n_total: int
    inliers: np.ndarray = field(repr=False, compare=False)

    def radial_residuals(self, xy) -> np.ndarray:
        pts = np.asarray(xy, dtype=float)
        return np.hypot(pts[:, 0] - self.xc, pts[:, 1] - self.yc) - self.r


def fit_circle_algebraic(xy) -> tuple[float, float, float]:
    """Taubin's algebraic circle fit (SVD form, after Chernov). Returns (xc, yc, r) [m].

    Nearly unbiased on short arcs, unlike Kasa's fit; exact for noise-free points.
    """
    pts = _as_points(xy, 3)
    mean = pts.mean(axis=0)
    x, y = (pts - mean).T
    z = x * x + y * y
    z_mean = z.mean()
    if z_mean <= 0.0:
        raise ValueError("all points coincide")
    z0 = (z - z_mean) / (2.0 * math.sqrt(z_mean))
    _, _, vt = np.linalg.svd(np.column_stack([z0, x, y]), full_matrices=False)
    a = vt[2].copy()
    a0 = a[0] / (2.0 * math.sqrt(z_mean))
    a3 = -z_mean * a0
    if abs(a0) < 1e-14 * np.abs(a[1:]).max():
        raise ValueError("points are collinear: no finite circle")
    xc = -a[1] / (2.0 * a0) + mean[0]
    yc = -a[2] / (2.0 * a0) + mean[1]
    r = math.sqrt(a[1] ** 2 + a[2] ** 2 - 4.0 * a0 * a3) / (2.0 * abs(a0))
    return float(xc), float(yc), float(r)


def _circle_residuals(params, pts):
    xc, yc, r = params
    return np.hypot(pts[:, 0] - xc, pts[:, 1] - yc) - r


def _circle_jacobian(params, pts):
    xc, yc, _ = params
    dx = pts[:, 0] - xc
    dy = pts[:, 1] - yc
    d = np.hypot(dx, dy)
    d = np.where(d > 0.0, d, 1e-300)
    return np.column_stack([-dx / d, -dy / d, -np.ones(len(pts))])


def fit_circle_geometric(xy, start: tuple[float, float, float] | None = None) -> CircleFit:
    """Geometric (orthogonal-distance) circle fit by Levenberg-Marquardt on radial residuals.

    `start` = (xc, yc, r) [m]; by default Taubin's fit. All points are used (inliers all True).
    """
    pts = _as_points(xy, 4)
    x0 = np.asarray(start if start is not None else fit_circle_algebraic(pts), dtype=float)
    sol = least_squares(_circle_residuals, x0, jac=_circle_jacobian, args=(pts,), method="lm",
                        xtol=1e-15, ftol=1e-15, gtol=1e-15)
    xc, yc, r = sol.x
    if r < 0:  # LM may cross to the mirrored parametrisation
        r = -r
    res = _circle_residuals((xc, yc, r), pts)
    n = len(pts)
    s0_sq = float(res @ res) / (n - 3)
    jac = _circle_jacobian((xc, yc, r), pts)
    try:
        cov = s0_sq * np.linalg.inv(jac.T @ jac)
        sig = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        sig = np.full(3, math.inf)
    return CircleFit(xc=float(xc), yc=float(yc), r=float(r), sigma_r=float(sig[2]),
                     sigma_xc=float(sig[0]), sigma_yc=float(sig[1]),
                     residual_rms_m=float(math.sqrt(np.mean(res * res))), n_used=n, n_total=n,
                     inliers=np.ones(n, dtype=bool))


def _circles_through(p1, p2, p3):
    """Circumcircles of point triples (arrays (k, 2)); collinear triples give r = inf."""
    ax, ay = p1.T
    bx, by = p2.T
    cx, cy = p3.T
    d = 2.0 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
    a2 = ax * ax + ay * ay
    b2 = bx * bx + by * by
    c2 = cx * cx + cy * cy
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = (a2 * (by - cy) + b2 * (cy - ay) + c2 * (ay - by)) / d
        uy = (a2 * (cx - bx) + b2 * (ax - cx) + c2 * (bx - ax)) / d
        r = np.hypot(ax - ux, ay - uy)
    bad = ~np.isfinite(r) | (np.abs(d) < 1e-18)
    r = np.where(bad, np.inf, r)
    return ux, uy, r


def ransac_circle(xy, threshold_m: float, rng: np.random.Generator | None = None,
                  iterations: int = 300) -> np.ndarray:
    """Inlier mask of the 3-point circle with the most points within `threshold_m` [m].

    Ties go to the smaller sum of absolute residuals over the inliers. Deterministic for a given
    `rng`; with 10 % outliers, 300 draws miss a clean triple with probability ~1e-94.
    """
    pts = _as_points(xy, 3)
    if threshold_m <= 0:
        raise ValueError(f"RANSAC threshold must be positive, got {threshold_m} m")
    rng = np.random.default_rng(0) if rng is None else rng
    n = len(pts)
    idx = np.array([rng.choice(n, size=3, replace=False) for _ in range(iterations)])
    ux, uy, r = _circles_through(pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]])
    best_mask = np.ones(n, dtype=bool)
    best_key = (-1, math.inf)
    for k in range(iterations):
        if not np.isfinite(r[k]):
            continue
        res = np.abs(np.hypot(pts[:, 0] - ux[k], pts[:, 1] - uy[k]) - r[k])
        mask = res <= threshold_m
        key = (int(mask.sum()), float(res[mask].sum()))
        if key[0] > best_key[0] or (key[0] == best_key[0] and key[1] < best_key[1]):
            best_key = key
            best_mask = mask
    if best_key[0] < 4:
        raise ValueError("RANSAC found no circle through 4 or more points; threshold too small?")
    return best_mask


def _three_sigma(residuals_fn, fit_fn, pts, mask, max_iterations, floor_m):
    """Iterated 3-sigma: refit on points within 3 s of the fit until the mask is stable."""
    fit = fit_fn(pts[mask])
    for _ in range(max_iterations):
        res = residuals_fn(fit, pts)
        s = math.sqrt(float(np.mean(res[mask] ** 2)))
        new_mask = np.abs(res) <= max(3.0 * s, floor_m)
        if np.array_equal(new_mask, mask) or new_mask.sum() < 4:
            break
        mask = new_mask
        fit = fit_fn(pts[mask])
    return fit, mask


def fit_circle_robust(xy, threshold_m: float = 0.005, rng: np.random.Generator | None = None,
                      max_iterations: int = 5, ransac_iterations: int = 300) -> CircleFit:
    """RANSAC start, iterated 3-sigma on radial residuals (<= max_iterations), then LM on inliers.

    threshold_m: RANSAC inlier band, about 3 sigma of the measurement noise [m].
    """
    pts = _as_points(xy, 5)
    mask = ransac_circle(pts, threshold_m, rng, ransac_iterations)
    fit, mask = _three_sigma(lambda f, q: f.radial_residuals(q), fit_circle_geometric, pts, mask,
                             max_iterations, floor_m=1e-9)
    return CircleFit(xc=fit.xc, yc=fit.yc, r=fit.r, sigma_r=fit.sigma_r, sigma_xc=fit.sigma_xc,
                     sigma_yc=fit.sigma_yc, residual_rms_m=fit.residual_rms_m,
                     n_used=int(mask.sum()), n_total=len(pts), inliers=mask)


def swept_angle(xy, xc: float, yc: float) -> float:
    """Signed angle [rad] swept around (xc, yc) from the first to the last point, CCW positive."""
    pts = np.asarray(xy, dtype=float)
    ang = np.unwrap(np.arctan2(pts[:, 1] - yc, pts[:, 0] - xc))
    return float(ang[-1] - ang[0])


def prism_to_cg_radius(r_prism_m: float, prism_offset_m: float) -> float:
    """CG circle radius [m] from the prism circle in steady turning: sqrt(R^2 - d^2).

    The prism sits d ahead of the CG on the body axis, which is tangent to the CG circle.
    """
    if r_prism_m < abs(prism_offset_m):
        raise ValueError(f"prism circle radius {r_prism_m:.4f} m is smaller than the prism offset "
                         f"{prism_offset_m} m: not a steady turn")
    return math.sqrt(r_prism_m * r_prism_m - prism_offset_m * prism_offset_m)


# --------------------------------------------------------------------------------------------
# near-straight drives


@dataclass(frozen=True)
class LineFit:
    """Orthogonal-regression line: a point on it, the unit direction of travel, residual RMS [m]."""

    point: tuple[float, float]
    direction: tuple[float, float]
    heading_rad: float
    residual_rms_m: float
    n: int


def fit_line(xy) -> LineFit:
    """Total-least-squares line through the points; direction oriented first -> last point."""
    pts = _as_points(xy, 2)
    mean = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - mean, full_matrices=False)
    u = vt[0]
    if u @ (pts[-1] - pts[0]) < 0:
        u = -u
    normal = np.array([-u[1], u[0]])
    res = (pts - mean) @ normal
    return LineFit(point=(float(mean[0]), float(mean[1])), direction=(float(u[0]), float(u[1])),
                   heading_rad=float(math.atan2(u[1], u[0])),
                   residual_rms_m=float(math.sqrt(np.mean(res * res))), n=len(pts))


@dataclass(frozen=True)
class ArcFit:
    """Curvature of a drive from a geometric fit regular at kappa = 0.

    kappa_1pm positive left; heading_change_rad = kappa * path length along the fit (signed);
    residual_rms_m of the orthogonal residuals of the points used; `inliers` a mask over all.
    """

    kappa_1pm: float
    sigma_kappa: float
    heading_rad: float
    heading_change_rad: float
    path_length_m: float
    residual_rms_m: float
    n_used: int
    n_total: int
    inliers: np.ndarray = field(repr=False, compare=False)


def _arc_distance(params, uv):
    """Signed orthogonal distance (positive left) of points from the circle through (0, a) with
    heading phi and curvature kappa, regular at kappa = 0 (Karimaki-type parametrisation).

    With v = q - (0, a), n = (-sin phi, cos phi): A = v.n - kappa |v|^2 / 2 and
    distance = 2 A / (1 + sqrt(1 - 2 kappa A)); for kappa = 0 it is the line distance v.n.
    """
    a, phi, kappa = params
    vx = uv[:, 0]
    vy = uv[:, 1] - a
    big_a = -vx * math.sin(phi) + vy * math.cos(phi) - 0.5 * kappa * (vx * vx + vy * vy)
    return 2.0 * big_a / (1.0 + np.sqrt(np.clip(1.0 - 2.0 * kappa * big_a, 0.0, None)))


def fit_arc_curvature(xy, threshold_m: float = 0.005, max_iterations: int = 5) -> ArcFit:
    """Curvature [1/m] of a near-straight drive (one that does not complete a circle).

    The points go into the frame of their orthogonal-regression line (u along travel, v left);
    there a circle with curvature kappa through (0, a) with heading phi is fitted to the
    orthogonal distances: first with a soft-L1 loss of scale `threshold_m` against gross outliers,
    then iterated 3-sigma with plain least squares. The heading along the path is
    phi + kappa * s, i.e. this is the line/arc fit of the heading as a function of path length
    done on the positions themselves, without differentiating noisy points.
    """
    pts = _as_points(xy, 5)
    line = fit_line(pts)
    u = np.array(line.direction)
    nrm = np.array([-u[1], u[0]])
    rel = pts - np.array(line.point)
    uv = np.column_stack([rel @ u, rel @ nrm])
    # start: parabola v = c0 + c1 u + c2 u^2, curvature ~ 2 c2
    c2, c1, c0 = np.polyfit(uv[:, 0], uv[:, 1], 2)
    start = np.array([c0, math.atan(c1), 2.0 * c2])
    sol = least_squares(_arc_distance, start, args=(uv,), loss="soft_l1", f_scale=threshold_m,
                        method="trf")

    def fit_fn(sub):
        return least_squares(_arc_distance, sol.x, args=(sub,), method="lm",
                             xtol=1e-15, ftol=1e-15, gtol=1e-15)

    mask = np.abs(_arc_distance(sol.x, uv)) <= 3.0 * max(threshold_m, 1e-9)
    if mask.sum() < 5:
        mask = np.ones(len(uv), dtype=bool)
    fit, mask = _three_sigma(lambda f, q: _arc_distance(f.x, q), fit_fn, uv, mask,
                             max_iterations, floor_m=1e-9)
    a, phi, kappa = fit.x
    res = _arc_distance(fit.x, uv[mask])
    n = int(mask.sum())
    s0_sq = float(res @ res) / max(n - 3, 1)
    try:
        cov = s0_sq * np.linalg.inv(fit.jac.T @ fit.jac)
        sigma_kappa = float(math.sqrt(max(cov[2, 2], 0.0)))
    except np.linalg.LinAlgError:
        sigma_kappa = math.inf
    # path length along the fitted arc between the first and last used point (their along-track
    # coordinates on the arc; the chord differs from the arc by kappa^2 L^3 / 24)
    used = uv[mask]
    c, s = math.cos(phi), math.sin(phi)
    along = (used[:, 0] * c + (used[:, 1] - a) * s)
    chord = float(along.max() - along.min())
    if abs(kappa) * chord < 1e-8:
        length = chord
    else:
        length = 2.0 / abs(kappa) * math.asin(min(1.0, abs(kappa) * chord / 2.0))
    return ArcFit(kappa_1pm=float(kappa), sigma_kappa=sigma_kappa,
                  heading_rad=float(line.heading_rad + phi),
                  heading_change_rad=float(kappa * length), path_length_m=float(length),
                  residual_rms_m=float(math.sqrt(np.mean(res * res))), n_used=n,
                  n_total=len(pts), inliers=mask)


# --------------------------------------------------------------------------------------------
# path helpers


def decimated_path(xy, min_step_m: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Indices of vertices at least `min_step_m` apart along the path, and the path length [m]
    reached at every input point.

    Summing raw point-to-point distances would count the measurement noise as path (at 1 cm steps
    and 1.5 mm noise, several per cent); steps of 5 cm cut that to about 0.1 %.
    """
    pts = np.asarray(xy, dtype=float)
    n = len(pts)
    s = np.zeros(n)
    keep = [0]
    acc = 0.0
    last = pts[0]
    for i in range(1, n):
        d = math.hypot(pts[i, 0] - last[0], pts[i, 1] - last[1])
        if d >= min_step_m:
            acc += d
            last = pts[i]
            keep.append(i)
            s[i] = acc
        else:
            s[i] = acc + d
    return np.asarray(keep), s


def heading_change_estimate(xy, min_step_m: float = 0.05) -> float:
    """Signed heading change [rad] along the path (CCW positive) from chords >= min_step_m."""
    pts = np.asarray(xy, dtype=float)
    keep, _ = decimated_path(pts, min_step_m)
    if len(keep) < 3:
        return 0.0
    v = np.diff(pts[keep], axis=0)
    h = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
    # medians of the first and last k chord headings: one outlier at an end vertex would tilt a
    # 5 cm chord by up to 0.5 rad. They sit at chords (k-1)/2 and n-1-(k-1)/2, so the span is
    # scaled from n-k chord intervals to the n chords of the whole path.
    n = len(h)
    k = max(1, min(5, n // 3))
    if n - k <= 0:
        return 0.0
    return float((np.median(h[-k:]) - np.median(h[:k])) * n / (n - k))
