"""Reference trajectories: built-in G2 shapes, point files, CSV export, and lateral-deviation projection.

Frame and signs (reference/control.md 1.4-1.5): x = Easting, y = Northing, heading counter-clockwise
from +x and continuous along the path (not wrapped, so the oval runs from 0 to 2 pi); curvature and
lateral deviation are positive to the LEFT of the direction of travel. Stations are arc lengths in
metres from the start point.

A trajectory is a smooth curve, never its polyline: built-ins are lists of straight / clothoid /
circle pieces evaluated analytically (Gauss-Legendre quadrature for the clothoids), point files are
quintic Hermite curves through their points that match position, heading and curvature at each
point. For projection the curve is sampled every <= 5 mm and the nearest sample is refined on its
osculating circle, which leaves an error of about kappa' u^3 / 6 < 1e-8 m (u <= 2.5 mm); the 0.1 m
chords would be off by up to c^2 / (8 R) = 1.7 mm in the 0.75 m arcs.
"""

from __future__ import annotations

import bisect
import hashlib
import math
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from .interfaces import ConfigError

SEGMENT_TYPES = ("straight", "clothoid", "circle")
GUIDED_POINTS = ("prism", "cg")
EXPORT_HEADER = "s_m,e_m,n_m,heading_rad,curvature_1pm,segment"

DENSE_SPACING_M = 0.005  # projection samples; sagitta 0.004 mm at R 0.75 m before the arc refinement
_NODE_TOL_M = 5e-9  # a station this close to a file point is that point (the CSV has 9 decimals)
_COUNT_TOL_M = 1e-6  # points(): a station this close to the end of a closed path is the start again
_KAPPA_ZERO = 1e-12

# Labels derived for point files without a `segment` column.
_KAPPA_STRAIGHT_1PM = 0.02  # |kappa| below this (R > 50 m) counts as straight
_DKAPPA_CIRCLE_1PM2 = 0.2  # |dkappa/ds| below this counts as constant curvature

_GL_T, _GL_W = np.polynomial.legendre.leggauss(24)
_GL_T = (_GL_T + 1.0) / 2.0  # nodes on [0, 1]
_GL_W = _GL_W / 2.0


class TrajectoryError(ConfigError):
    """A trajectory name, point file or value is wrong; the message names the file, line or value.

    A ConfigError (hence a DozerError): bad input, so the CLI exits with status 2."""


@dataclass(frozen=True)
class Projection:
    """The foot point of a position on the smooth path.

    station_m: arc length of the foot point, in [0, length) for closed paths.
    lat_dev_m: signed perpendicular distance, left of the direction of travel positive.
    With a search window, a foot point beyond the window's edge is reported at the edge, with the
    distance to the osculating circle there.
    """

    station_m: float
    lat_dev_m: float
    segment: str
    curvature_1pm: float
    heading_rad: float
    e_m: float
    n_m: float


# --------------------------------------------------------------------------------------------------
# Geometry from analytic pieces (built-ins)


@dataclass(frozen=True)
class _Piece:
    """Straight, clothoid or circle: kappa(u) = k0 + dk u for u in [0, length]."""

    kind: str
    s0: float
    length: float
    x0: float
    y0: float
    th0: float
    k0: float
    dk: float

    @property
    def k1(self) -> float:
        return self.k0 + self.dk * self.length

    def eval(self, u):
        """x, y, heading, curvature at local arc lengths u (numpy array) [m, m, rad, 1/m]."""
        u = np.asarray(u, dtype=float)
        th = self.th0 + u * (self.k0 + 0.5 * self.dk * u)
        k = self.k0 + self.dk * u
        if self.dk == 0.0 and abs(self.k0) < _KAPPA_ZERO:
            x = self.x0 + u * math.cos(self.th0)
            y = self.y0 + u * math.sin(self.th0)
        elif self.dk == 0.0:
            x = self.x0 + (np.sin(th) - math.sin(self.th0)) / self.k0
            y = self.y0 - (np.cos(th) - math.cos(self.th0)) / self.k0
        else:
            # x = x0 + int_0^u cos(theta(v)) dv by 24-point Gauss-Legendre: exact to 1e-15 m for
            # the heading changes of a clothoid (< 2 rad); cross-checked against Fresnel in the tests.
            v = u[..., None] * _GL_T
            ph = self.th0 + v * (self.k0 + 0.5 * self.dk * v)
            x = self.x0 + u * (np.cos(ph) @ _GL_W)
            y = self.y0 + u * (np.sin(ph) @ _GL_W)
        return x, y, th, k

    def end(self) -> tuple[float, float, float, float]:
        x, y, th, k = self.eval(np.array([self.length]))
        return float(x[0]), float(y[0]), float(th[0]), float(k[0])


def _chain(start: tuple[float, float, float], specs) -> list[_Piece]:
    """Pieces joined end to start from `start` = (x, y, heading); specs are (kind, length, k0, k1)."""
    x, y, th = start
    s = 0.0
    pieces = []
    for kind, length, k0, k1 in specs:
        length, k0, k1 = float(length), float(k0), float(k1)
        if length <= 0.0:
            raise TrajectoryError(f"piece {kind} has non-positive length {length} m")
        dk = 0.0 if kind != "clothoid" else (k1 - k0) / length
        p = _Piece(kind, s, length, x, y, th, k0, dk)
        pieces.append(p)
        x, y, th, _ = p.end()
        s += length
    return pieces


class _PieceGeometry:
    def __init__(self, pieces: list[_Piece]) -> None:
        self.pieces = pieces
        self.length = pieces[-1].s0 + pieces[-1].length
        self._starts = [p.s0 for p in pieces]
        x, y, th, k = pieces[-1].end()
        self.end_pose = (x, y, th, k)

    def _index(self, s: float) -> int:
        return max(0, min(len(self.pieces) - 1, bisect.bisect_right(self._starts, s) - 1))

    def eval(self, s: np.ndarray):
        s = np.asarray(s, dtype=float)
        idx = np.clip(np.searchsorted(self._starts, s, side="right") - 1, 0, len(self.pieces) - 1)
        x = np.empty_like(s)
        y = np.empty_like(s)
        th = np.empty_like(s)
        k = np.empty_like(s)
        for i in np.unique(idx):
            m = idx == i
            p = self.pieces[i]
            x[m], y[m], th[m], k[m] = p.eval(s[m] - p.s0)
        return x, y, th, k

    def dkappa(self, s: np.ndarray) -> np.ndarray:
        idx = np.clip(np.searchsorted(self._starts, s, side="right") - 1, 0, len(self.pieces) - 1)
        return np.array([p.dk for p in self.pieces])[idx]

    def labels(self, s: np.ndarray) -> np.ndarray:
        idx = np.clip(np.searchsorted(self._starts, s, side="right") - 1, 0, len(self.pieces) - 1)
        return np.array([p.kind for p in self.pieces], dtype=object)[idx]

    def kappa_label(self, s: float) -> tuple[float, str]:
        p = self.pieces[self._index(s)]
        return p.k0 + p.dk * (s - p.s0), p.kind

    def segment_table(self) -> list[dict]:
        return [{"kind": p.kind, "start_m": p.s0, "length_m": p.length,
                 "kappa_start": p.k0, "kappa_end": p.k1} for p in self.pieces]

    def max_abs_kappa(self) -> float:
        return max(max(abs(p.k0), abs(p.k1)) for p in self.pieces)


# --------------------------------------------------------------------------------------------------
# Geometry through given points (point files)


def _wrap_pi(a):
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


class _NodeGeometry:
    """A quintic Hermite curve in the station s through nodes with pose and curvature.

    Between nodes i and i+1 each coordinate is the quintic that matches position, first derivative
    (cos th, sin th) and second derivative kappa (-sin th, cos th) at both ends, so heading and
    curvature are continuous and exactly the given values at the nodes.
    """

    def __init__(self, s, x, y, th, k, labels, closed: bool, length: float) -> None:
        self.s = np.asarray(s, float)
        self.x = np.asarray(x, float)
        self.y = np.asarray(y, float)
        self.th = np.asarray(th, float)
        self.k = np.asarray(k, float)
        self.node_labels = list(labels)
        self.closed = closed
        self.length = float(length)
        if closed:  # the closing interval ends at the first node, one turn further on
            turn = 2.0 * math.pi * round((self.th[-1] - self.th[0]) / (2.0 * math.pi))
            S = np.append(self.s, self.length)
            X = np.append(self.x, self.x[0])
            Y = np.append(self.y, self.y[0])
            TH = np.append(self.th, self.th[0] + turn)
            K = np.append(self.k, self.k[0])
        else:
            S, X, Y, TH, K = self.s, self.x, self.y, self.th, self.k
        self._S, self._TH = S, TH
        self._h = np.diff(S)
        self._cx = self._coeffs(X, np.cos(TH), -K * np.sin(TH))
        self._cy = self._coeffs(Y, np.sin(TH), K * np.cos(TH))
        self.end_pose = (float(X[-1]), float(Y[-1]), float(TH[-1]), float(K[-1]))

    def _coeffs(self, p, v, a):
        h = self._h
        p0, p1, v0, v1, a0, a1 = p[:-1], p[1:], v[:-1] * h, v[1:] * h, a[:-1] * h * h, a[1:] * h * h
        dp = p1 - p0
        return np.stack([p0, v0, a0 / 2.0,
                         10.0 * dp - 6.0 * v0 - 4.0 * v1 - (3.0 * a0 - a1) / 2.0,
                         -15.0 * dp + 8.0 * v0 + 7.0 * v1 + (3.0 * a0 - 2.0 * a1) / 2.0,
                         6.0 * dp - 3.0 * (v0 + v1) - (a0 - a1) / 2.0], axis=1)

    def eval(self, s: np.ndarray):
        s = np.asarray(s, dtype=float)
        jn = np.clip(np.searchsorted(self._S, s + _NODE_TOL_M, side="right") - 1, 0, len(self._S) - 1)
        j = np.minimum(jn, len(self._h) - 1)  # interval
        t = (s - self._S[j]) / self._h[j]

        def horner(C):
            c = C[j]
            p = c[:, 0] + t * (c[:, 1] + t * (c[:, 2] + t * (c[:, 3] + t * (c[:, 4] + t * c[:, 5]))))
            d1 = c[:, 1] + t * (2.0 * c[:, 2] + t * (3.0 * c[:, 3] + t * (4.0 * c[:, 4] + t * 5.0 * c[:, 5])))
            d2 = 2.0 * c[:, 2] + t * (6.0 * c[:, 3] + t * (12.0 * c[:, 4] + t * 20.0 * c[:, 5]))
            return p, d1, d2

        x, xd, xdd = horner(self._cx)
        y, yd, ydd = horner(self._cy)
        th0 = self._TH[j]
        th = th0 + _wrap_pi(np.arctan2(yd, xd) - th0)
        k = (xd * ydd - yd * xdd) / np.power(xd * xd + yd * yd, 1.5)
        # On a point the file's own values, bit for bit (the export round trip relies on it).
        node = (np.abs(s - self._S[jn]) <= _NODE_TOL_M) & (jn < len(self.s))
        n = np.minimum(jn, len(self.s) - 1)
        x = np.where(node, self.x[n], x)
        y = np.where(node, self.y[n], y)
        th = np.where(node, self.th[n], th)
        k = np.where(node, self.k[n], k)
        return x, y, th, k

    def dkappa(self, s: np.ndarray) -> np.ndarray:
        eps = 1e-4
        s = np.asarray(s, float)
        lo = np.clip(s - eps, 0.0, self.length)
        hi = np.clip(s + eps, 0.0, self.length)
        return (self.eval(hi)[3] - self.eval(lo)[3]) / np.maximum(hi - lo, 1e-12)

    def _label_index(self, s):
        i = np.searchsorted(self.s, np.asarray(s, float) + _NODE_TOL_M, side="right") - 1
        return np.clip(i, 0, len(self.s) - 1)

    def labels(self, s: np.ndarray) -> np.ndarray:
        return np.array(self.node_labels, dtype=object)[self._label_index(s)]

    def kappa_label(self, s: float) -> tuple[float, str]:
        k = float(self.eval(np.array([s]))[3][0])
        return k, self.node_labels[int(self._label_index(s))]

    def segment_table(self) -> list[dict]:
        rows = []
        starts = [0] + [i for i in range(1, len(self.s)) if self.node_labels[i] != self.node_labels[i - 1]]
        for r, i in enumerate(starts):
            s0 = float(self.s[i])
            s1 = float(self.s[starts[r + 1]]) if r + 1 < len(starts) else self.length
            k_end = float(self.eval(np.array([min(s1, self.length)]))[3][0])
            rows.append({"kind": self.node_labels[i], "start_m": s0, "length_m": s1 - s0,
                         "kappa_start": float(self.k[i]), "kappa_end": k_end})
        return rows

    def max_abs_kappa(self) -> float:
        return float(np.max(np.abs(self.k)))


# --------------------------------------------------------------------------------------------------
# The trajectory


class Trajectory:
    """A reference path for one vehicle point. Construct with `load_trajectory`."""

    def __init__(self, name: str, geometry, closed: bool, source: str, guided_point: str = "prism") -> None:
        if guided_point not in GUIDED_POINTS:
            raise TrajectoryError(f"guided point must be one of {', '.join(GUIDED_POINTS)}, got {guided_point!r}")
        self.name = name
        self.source = source
        self.closed = closed
        self.guided_point = guided_point
        self._geo = geometry
        self.length_m = float(geometry.length)
        n = max(3, math.ceil(self.length_m / DENSE_SPACING_M))
        self._h = self.length_m / n
        s = np.arange(n if closed else n + 1) * self._h
        if not closed:
            s[-1] = self.length_m
        x, y, th, k = geometry.eval(s)
        self._N = len(s)
        self._ds, self._dx, self._dy, self._dth, self._dk = s, x, y, th, k
        self._dkl = geometry.dkappa(s)
        # Python lists for the scalar refinement: indexing numpy arrays element-wise is slow.
        self._lx, self._ly, self._lth, self._lk, self._ldk = (a.tolist() for a in (x, y, th, k, self._dkl))
        x0, y0, th0, _ = geometry.eval(np.array([0.0]))
        self._start = (float(x0[0]), float(y0[0]), float(th0[0]))
        self._turn = geometry.end_pose[2] - self._start[2] if closed else 0.0
        self._window_cache: dict[float, np.ndarray] = {}

    def __repr__(self) -> str:
        return (f"Trajectory({self.name!r}, length_m={self.length_m:.6f}, closed={self.closed}, "
                f"source={self.source!r})")

    def with_guided_point(self, guided_point: str) -> "Trajectory":
        """The same path declared for the other vehicle point ("prism" or "cg")."""
        return Trajectory(self.name, self._geo, self.closed, self.source, guided_point)

    # -- evaluation -----------------------------------------------------------------------------

    def _wrap(self, s):
        s = np.asarray(s, dtype=float)
        if self.closed:
            w = np.mod(s, self.length_m)
            return np.where(w >= self.length_m, 0.0, w)
        return np.clip(s, 0.0, self.length_m)

    def _eval(self, s_m):
        s = self._wrap(s_m)
        return s, self._geo.eval(np.atleast_1d(s))

    def pose_at(self, s_m):
        """(e, n, heading) [m, m, rad] at station s_m; wraps for closed paths, clamps for open ones.

        Scalars give floats, arrays give arrays."""
        s, (x, y, th, _) = self._eval(s_m)
        if np.ndim(s_m) == 0:
            return float(x[0]), float(y[0]), float(th[0])
        return x.reshape(np.shape(s_m)), y.reshape(np.shape(s_m)), th.reshape(np.shape(s_m))

    def curvature_at(self, s_m):
        """Curvature [1/m], left positive, at station s_m (float or numpy array)."""
        s, (_, _, _, k) = self._eval(s_m)
        return float(k[0]) if np.ndim(s_m) == 0 else k.reshape(np.shape(s_m))

    def segment_at(self, s_m) -> str:
        return str(self._geo.labels(np.atleast_1d(self._wrap(s_m)))[0])

    def _station_count(self, spacing_m: float) -> np.ndarray:
        if not (spacing_m > 0.0 and math.isfinite(spacing_m)):
            raise TrajectoryError(f"point spacing must be a positive number of metres, got {spacing_m}")
        if self.closed:
            n = int(math.floor((self.length_m - _COUNT_TOL_M) / spacing_m)) + 1
            return np.arange(n) * spacing_m
        n = int(math.floor((self.length_m + _COUNT_TOL_M) / spacing_m)) + 1
        s = np.arange(n) * spacing_m
        if s[-1] < self.length_m - _COUNT_TOL_M:
            s = np.append(s, self.length_m)
        return np.minimum(s, self.length_m)

    def points(self, spacing_m: float = 0.1) -> dict[str, np.ndarray]:
        """Points every spacing_m from station 0 (closed: up to but excluding the length; open: to
        the end): s_m, e_m, n_m, heading_rad, curvature_1pm (float arrays) and segment (str objects)."""
        s = self._station_count(spacing_m)
        x, y, th, k = self._geo.eval(s)
        return {"s_m": s, "e_m": x, "n_m": y, "heading_rad": th, "curvature_1pm": k,
                "segment": self._geo.labels(s)}

    def start_pose(self) -> tuple[float, float, float]:
        return self._start

    def min_radius_m(self) -> float:
        k = self._geo.max_abs_kappa()
        return math.inf if k < _KAPPA_ZERO else 1.0 / k

    def segment_table(self) -> list[dict]:
        """One row per piece (built-ins) or per run of equal labels (files):
        kind, start_m, length_m, kappa_start, kappa_end."""
        return [dict(r) for r in self._geo.segment_table()]

    def bounding_box(self) -> tuple[float, float, float, float]:
        """e_min, n_min, e_max, n_max [m] of the smooth path (5 mm samples)."""
        return (float(self._dx.min()), float(self._dy.min()), float(self._dx.max()), float(self._dy.max()))

    def csv_text(self, spacing_m: float = 0.1) -> str:
        p = self.points(spacing_m)
        lines = [EXPORT_HEADER]
        for i in range(len(p["s_m"])):
            nums = (p["s_m"][i], p["e_m"][i], p["n_m"][i], p["heading_rad"][i], p["curvature_1pm"][i])
            lines.append(",".join(_fmt(v) for v in nums) + "," + p["segment"][i])
        return "\n".join(lines) + "\n"

    def digest(self) -> str:
        """sha256 (hex) of the exported 0.1 m point list."""
        return hashlib.sha256(self.csv_text(0.1).encode("utf-8")).hexdigest()

    # -- projection -----------------------------------------------------------------------------

    def _offsets(self, window_m: float) -> np.ndarray:
        off = self._window_cache.get(window_m)
        if off is None:
            if not (window_m > 0.0 and math.isfinite(window_m)):
                raise TrajectoryError(f"projection window must be a positive number of metres, got {window_m}")
            k = min(int(math.ceil(window_m / self._h)), self._N // 2)
            off = np.arange(-k, k + 1)
            self._window_cache[window_m] = off
        return off

    def project(self, e_m: float, n_m: float, near_station_m: float | None = None,
                window_m: float = 0.6) -> Projection:
        """Foot point of (e, n) on the smooth path: over the whole path when near_station_m is None,
        else only within +-window_m of that station (wrapping on closed paths)."""
        if near_station_m is None:
            i = int(np.argmin((self._dx - e_m) ** 2 + (self._dy - n_m) ** 2))
            return self._refine(e_m, n_m, i)
        return self._refine(e_m, n_m, *self._nearest_in_window(e_m, n_m, near_station_m, self._offsets(window_m)))

    def _nearest_in_window(self, e_m: float, n_m: float, near_station_m: float,
                           offsets: np.ndarray) -> tuple[int, int, int]:
        """Index of the nearest sample within the window and the window's first and last index
        (not wrapped: they may run past either end of a closed path)."""
        c = int(round(near_station_m / self._h))
        idx = offsets + c
        if self.closed:
            xs = self._dx.take(idx, mode="wrap")
            ys = self._dy.take(idx, mode="wrap")
        else:
            idx = np.clip(idx, 0, self._N - 1)
            xs = self._dx[idx]
            ys = self._dy[idx]
        j = int(np.argmin((xs - e_m) ** 2 + (ys - n_m) ** 2))
        return int(idx[j]), int(idx[0]), int(idx[-1])

    def _walk(self, e: float, n: float, i: int, lo: int, hi: int) -> Projection | None:
        """`_refine` from sample i if the osculating-circle walk settles inside (lo, hi) within
        a few steps; None if it does not (far off the path, or at the window's edge)."""
        h, N = self._h, self._N
        lx, ly, lth, lk = self._lx, self._ly, self._lth, self._lk
        for _ in range(6):
            m = i % N
            c, sn = math.cos(lth[m]), math.sin(lth[m])
            ex, ny = e - lx[m], n - ly[m]
            dx = ex * c + ny * sn
            dy = -ex * sn + ny * c
            k = lk[m]
            u = math.atan2(k * dx, 1.0 - k * dy) / k if abs(k) > _KAPPA_ZERO else dx
            j = i + int(round(u / h))
            if j == i:
                return self._refine(e, n, i, lo, hi) if lo < i < hi else None
            if not lo < j < hi:
                return None
            i = j
        return None

    def _refine(self, e: float, n: float, i: int, lo: int | None = None, hi: int | None = None) -> Projection:
        # Project onto the osculating circle at the nearest sample, moving to the next sample while
        # the foot point lies more than half a spacing away from it; never outside [lo, hi].
        h, N = self._h, self._N
        if lo is None:
            lo, hi = (-N, 2 * N) if self.closed else (0, N - 1)
        lx, ly, lth, lk = self._lx, self._ly, self._lth, self._lk
        for _ in range(8):
            m = i % N
            x0, y0, th, k = lx[m], ly[m], lth[m], lk[m]
            c, sn = math.cos(th), math.sin(th)
            ex, ny = e - x0, n - y0
            dx = ex * c + ny * sn  # along the tangent
            dy = -ex * sn + ny * c  # along the left normal
            u = math.atan2(k * dx, 1.0 - k * dy) / k if abs(k) > _KAPPA_ZERO else dx
            j = min(max(i + int(round(u / h)), lo), hi)
            if j == i:
                break
            i = j
        r2 = dx * dx + dy * dy
        q = 1.0 - 2.0 * k * dy + k * k * r2
        lat = (2.0 * dy - k * r2) / (1.0 + math.sqrt(max(q, 0.0)))  # = (1 - sqrt(q)) / k, stable at k = 0
        if i == lo or i == hi:  # the foot point lies outside the window: stop at its edge
            u = min(max(u, (lo - i) * h), (hi - i) * h)
        if abs(k) > _KAPPA_ZERO:
            fx, fy = math.sin(k * u) / k, 2.0 * math.sin(0.5 * k * u) ** 2 / k
        else:
            fx, fy = u, 0.0
        heading = th + u * (k + 0.5 * self._ldk[i % N] * u)
        s = i * h + u
        L = self.length_m
        if self.closed:
            laps = math.floor(s / L)
            s -= laps * L
            heading -= laps * self._turn
            if s >= L:  # rounding
                s = 0.0
        else:
            s = min(max(s, 0.0), L)
        kappa, label = self._geo.kappa_label(s)
        return Projection(station_m=s, lat_dev_m=lat, segment=label, curvature_1pm=kappa,
                          heading_rad=heading, e_m=x0 + c * fx - sn * fy, n_m=y0 + sn * fx + c * fy)


class Projector:
    """Monotone station tracker for the control loop: each update searches only +-window_m around
    the last station, so it cannot jump to the other branch where the figure eight crosses itself."""

    def __init__(self, traj: Trajectory, start_station_m: float = 0.0, window_m: float = 0.6) -> None:
        self.traj = traj
        self._offsets = traj._offsets(window_m)
        self._s = float(traj._wrap(start_station_m))
        self._wraps = 0

    @property
    def station_m(self) -> float:
        return self._s

    @property
    def laps_completed(self) -> int:
        """Net count of forward passes over the end of a closed path (never below 0)."""
        return max(self._wraps, 0)

    def reset(self, station_m: float = 0.0) -> None:
        self._s = float(self.traj._wrap(station_m))
        self._wraps = 0

    def update(self, e_m: float, n_m: float) -> Projection:
        t = self.traj
        # Between two control cycles the foot point moves a few samples: walk to it from the last
        # station (osculating-circle steps, bounded by the window) instead of scanning the whole
        # window. A walk that does not settle falls back to the nearest sample in the window.
        c = int(round(self._s / t._h))
        lo, hi = c + int(self._offsets[0]), c + int(self._offsets[-1])
        p = t._walk(e_m, n_m, c, lo, hi)
        if p is None:
            p = t._refine(e_m, n_m, *t._nearest_in_window(e_m, n_m, self._s, self._offsets))
        if t.closed:
            ds = p.station_m - self._s
            if ds < -0.5 * t.length_m:
                self._wraps += 1
            elif ds > 0.5 * t.length_m:
                self._wraps -= 1
        self._s = p.station_m
        return p


def _fmt(v: float) -> str:
    return f"{round(float(v), 9) + 0.0:.9f}"  # + 0.0 turns -0.0 into 0.0


# --------------------------------------------------------------------------------------------------
# Built-in shapes


def _oval() -> list[_Piece]:
    """11.000 m oval: straight, clothoid 0.5 m, arc R 0.75 m, clothoid, straight, mirrored turn
    (reference/control.md 4.2-4.3). Closure is exact by symmetry."""
    R, Lc = 0.75, 0.50
    Ls = 5.5 - math.pi * R - Lc  # 2.6438 m: P = 2 Ls + 2 (pi R + Lc) = 11 m
    La = math.pi * R - Lc
    k = 1.0 / R
    turn = [("clothoid", Lc, 0.0, k), ("circle", La, k, k), ("clothoid", Lc, k, 0.0)]
    return _chain((0.0, 0.0, 0.0), [("straight", Ls, 0.0, 0.0), *turn, ("straight", Ls, 0.0, 0.0), *turn])


def _eight() -> list[_Piece]:
    """Figure eight: a left loop east of the crossing and a right loop west of it, joined through the
    crossing by S-transitions (clothoid +k -> 0, straight, clothoid 0 -> -k). Each loop turns by
    pi + 2 alpha and is symmetric about the horizontal through the crossing, which fixes the
    straight's length; the west half is the mirror image of the east half. Starts at the southern
    apex of the east loop, heading east."""
    R, Lc, alpha = 0.80, 0.50, math.radians(35.0)
    k = 1.0 / R
    La = R * (math.pi + 2.0 * alpha) - Lc
    # Height of the loop's midpoint above its entry point (entry heading -alpha at the origin).
    probe = _chain((0.0, 0.0, -alpha), [("clothoid", Lc, 0.0, k), ("circle", La / 2.0, k, k)])
    rise = probe[-1].end()[1]
    d = rise / math.sin(alpha)  # entry point to crossing along the straight
    u0 = R * alpha - Lc / 2.0  # arc length into the east arc where the heading is 0
    if u0 <= 0.0:
        raise TrajectoryError("eight: the start must lie in the arc (alpha > Lc / 2R)")
    specs = [("circle", La - u0, k, k), ("clothoid", Lc, k, 0.0), ("straight", 2.0 * d, 0.0, 0.0),
             ("clothoid", Lc, 0.0, -k), ("circle", La, -k, -k), ("clothoid", Lc, -k, 0.0),
             ("straight", 2.0 * d, 0.0, 0.0), ("clothoid", Lc, 0.0, k), ("circle", u0, k, k)]
    return _chain((0.0, 0.0, 0.0), specs)


def _kidney_specs(Lb: float, Lt: float, Lw: float):
    """Bottom straight, east turn (R 0.8 m), short straight, concave turn (R 1.0 m, -0.9 rad), top
    straight, west turn (R 0.7 m); Lb, Lt and the west arc length Lw are solved for closure."""
    k1, k2, k3 = 1 / 0.8, -1 / 1.0, 1 / 0.7
    Lc1, Lc2, Lc3 = 0.5, 0.4, 0.45
    phi_e = math.pi + 0.5
    phi_c = 0.9
    La1 = phi_e / k1 - Lc1
    La2 = phi_c / abs(k2) - Lc2
    return [("straight", Lb, 0.0, 0.0),
            ("clothoid", Lc1, 0.0, k1), ("circle", La1, k1, k1), ("clothoid", Lc1, k1, 0.0),
            ("straight", 0.4, 0.0, 0.0),
            ("clothoid", Lc2, 0.0, k2), ("circle", La2, k2, k2), ("clothoid", Lc2, k2, 0.0),
            ("straight", Lt, 0.0, 0.0),
            ("clothoid", Lc3, 0.0, k3), ("circle", Lw, k3, k3), ("clothoid", Lc3, k3, 0.0)]


def _kidney() -> list[_Piece]:
    """Kidney: three convex turns and one concave (negative-kappa) stretch on the north side; the
    closure (end pose = start pose + one turn) is solved by least squares over three lengths."""
    from scipy.optimize import least_squares

    def residual(v):
        x, y, th, _ = _chain((0.0, 0.0, 0.0), _kidney_specs(*v))[-1].end()
        return [x, y, th - 2.0 * math.pi]

    sol = least_squares(residual, [2.0, 1.5, 2.0], method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    err = max(abs(r) for r in residual(sol.x))
    if err > 1e-10 or min(sol.x) <= 0.0:
        raise TrajectoryError(f"kidney: closure did not converge (end pose off by {err:.3g}, lengths {sol.x})")
    return _chain((0.0, 0.0, 0.0), _kidney_specs(*sol.x))


_BUILTINS = {"oval": _oval, "eight": _eight, "kidney": _kidney}


def builtin_names() -> list[str]:
    return list(_BUILTINS)


@lru_cache(maxsize=None)
def _builtin(name: str) -> Trajectory:
    return Trajectory(name, _PieceGeometry(_BUILTINS[name]()), closed=True, source=f"builtin:{name}")


# --------------------------------------------------------------------------------------------------
# Point files

_COLUMN_NAMES = {
    "s": ("s_m", "s", "station", "station_m"),
    "e": ("e_m", "e", "east", "easting", "x", "x_m"),
    "n": ("n_m", "n", "north", "northing", "y", "y_m"),
    "heading": ("heading_rad", "heading", "theta", "theta_rad"),
    "kappa": ("curvature_1pm", "curvature", "kappa", "kappa_1pm"),
    "segment": ("segment", "seg", "label", "kind"),
}
_LABEL_ALIASES = {"straight": "straight", "line": "straight", "clothoid": "clothoid", "spiral": "clothoid",
                  "circle": "circle", "arc": "circle"}
_SPLIT = re.compile(r"[,\s;]+")


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _read_point_file(path: Path) -> dict:
    """Parse a point file into columns; raises TrajectoryError naming the file and line."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TrajectoryError(f"trajectory file {path} not found (built-ins: {', '.join(_BUILTINS)})") from None
    except IsADirectoryError:
        raise TrajectoryError(f"trajectory file {path} is a directory") from None
    except UnicodeDecodeError as exc:
        raise TrajectoryError(f"{path}: not a text file ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise TrajectoryError(f"cannot read trajectory file {path}: {exc.strerror}") from None

    cols: dict[str, int] | None = None
    rows: list[tuple[int, dict]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        toks = [t.strip().strip('"').strip("'") for t in _SPLIT.split(line) if t.strip()]
        if cols is None and not rows and not any(_is_number(t) for t in toks):
            cols = _header_columns(path, lineno, toks)
            continue
        if cols is None:
            cols = {"e": 0, "n": 1}
        need = max(cols.values()) + 1
        if len(toks) < need:
            what = "E N" if need == 2 else f"{need} columns"
            raise TrajectoryError(f"{path}:{lineno}: expected {what}, found {len(toks)} value(s): {line!r}")
        row = {}
        for key, c in cols.items():
            tok = toks[c]
            if key == "segment":
                label = _LABEL_ALIASES.get(tok.lower())
                if label is None:
                    raise TrajectoryError(f"{path}:{lineno}: unknown segment {tok!r} "
                                          f"(expected {', '.join(SEGMENT_TYPES)})")
                row[key] = label
                continue
            try:
                v = float(tok)
            except ValueError:
                raise TrajectoryError(f"{path}:{lineno}: {tok!r} is not a number ({key} column)") from None
            if not math.isfinite(v):
                raise TrajectoryError(f"{path}:{lineno}: non-finite value {tok!r} ({key} column)")
            row[key] = v
        rows.append((lineno, row))

    if len(rows) < 3:
        raise TrajectoryError(f"{path}: {len(rows)} point(s); a trajectory needs at least 3")
    for (l0, r0), (l1, r1) in zip(rows, rows[1:]):
        if r0["e"] == r1["e"] and r0["n"] == r1["n"]:
            raise TrajectoryError(f"{path}:{l1}: point ({r1['e']}, {r1['n']}) repeats line {l0}")
        if "s" in r1 and r1["s"] <= r0["s"]:
            raise TrajectoryError(f"{path}:{l1}: station {r1['s']} m is not greater than {r0['s']} m on line {l0}")
    keys = rows[0][1].keys()
    out = {key: [r[key] for _, r in rows] for key in keys}
    out["lines"] = [lineno for lineno, _ in rows]
    return out


def _header_columns(path: Path, lineno: int, toks: list[str]) -> dict[str, int]:
    cols: dict[str, int] = {}
    for i, tok in enumerate(toks):
        for key, names in _COLUMN_NAMES.items():
            if tok.lower() in names:
                if key in cols:
                    raise TrajectoryError(f"{path}:{lineno}: header names the {key} column twice")
                cols[key] = i
    for key in ("e", "n"):
        if key not in cols:
            raise TrajectoryError(f"{path}:{lineno}: header {' '.join(toks)!r} has no {key.upper()} column "
                                  f"(expected one of {', '.join(_COLUMN_NAMES[key])})")
    return cols


def _classify(s: np.ndarray, k: np.ndarray, closed: bool) -> list[str]:
    """straight / circle / clothoid from the curvature at the points."""
    if closed:
        ks = np.concatenate([k[-1:], k, k[:1]])
        ss = np.concatenate([s[-1:] - s[-1] - (s[1] - s[0]), s, s[-1:] + (s[1] - s[0])])
        dk = np.gradient(ks, ss)[1:-1]
    else:
        dk = np.gradient(k, s)
    labels = np.where(np.abs(k) < _KAPPA_STRAIGHT_1PM, "straight",
                      np.where(np.abs(dk) < _DKAPPA_CIRCLE_1PM2, "circle", "clothoid"))
    return [str(v) for v in labels]


def _load_file(path: Path) -> Trajectory:
    cols = _read_point_file(path)
    e = np.array(cols["e"])
    n = np.array(cols["n"])
    step = np.hypot(np.diff(e), np.diff(n))
    spacing = float(np.median(step))
    gap = math.hypot(e[-1] - e[0], n[-1] - n[0])
    closed = gap <= 1.5 * spacing
    explicit_close = gap <= 1e-6 * spacing
    full = all(key in cols for key in ("s", "heading", "kappa"))
    labels = cols.get("segment")
    if explicit_close:  # the last point repeats the first
        last_s = cols["s"][-1] if full else None
        cols = {key: v[:-1] for key, v in cols.items()}
        e, n = e[:-1], n[:-1]
        labels = cols.get("segment")
        if len(e) < 3:
            raise TrajectoryError(f"{path}: {len(e)} distinct point(s); a trajectory needs at least 3")

    if full:
        s = np.array(cols["s"]) - cols["s"][0]
        th = np.unwrap(np.array(cols["heading"]))
        k = np.array(cols["kappa"])
        if explicit_close:
            length = last_s - cols["s"][0]
        elif closed:
            chord = math.hypot(e[-1] - e[0], n[-1] - n[0])
            km = 0.5 * (k[-1] + k[0])
            x = km * chord / 2.0
            length = float(s[-1] + (chord if abs(x) < 1e-12 else 2.0 * math.asin(min(1.0, x)) / km))
        else:
            length = float(s[-1])
    else:
        s, th, k, length = _spline_nodes(e, n, closed)
    if labels is None:
        labels = _classify(s, k, closed)
    geo = _NodeGeometry(s, e, n, th, k, labels, closed, length)
    return Trajectory(path.stem, geo, closed=closed, source=str(path))


def _spline_nodes(e: np.ndarray, n: np.ndarray, closed: bool):
    """Station, heading and curvature at the points from a cubic spline through them (periodic when
    closed), parametrised by chord length; stations are the spline's arc lengths."""
    from scipy.interpolate import CubicSpline

    if closed:
        e, n = np.append(e, e[0]), np.append(n, n[0])
    u = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(e), np.diff(n)))])
    bc = "periodic" if closed else "not-a-knot"
    cx = CubicSpline(u, e, bc_type=bc)
    cy = CubicSpline(u, n, bc_type=bc)
    # Arc length of each interval by Gauss-Legendre on |r'(u)|.
    du = np.diff(u)
    q = u[:-1, None] + du[:, None] * _GL_T
    seg = du * (np.hypot(cx(q, 1), cy(q, 1)) @ _GL_W)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    xd, yd, xdd, ydd = cx(u, 1), cy(u, 1), cx(u, 2), cy(u, 2)
    th = np.unwrap(np.arctan2(yd, xd))
    k = (xd * ydd - yd * xdd) / np.power(xd * xd + yd * yd, 1.5)
    if closed:
        return s[:-1], th[:-1], k[:-1], float(s[-1])
    return s, th, k, float(s[-1])


def load_trajectory(name_or_path: str) -> Trajectory:
    """A built-in by name (`oval`, `eight`, `kidney`, optionally `builtin:oval`) or a point file.

    Point files: one point per line, at least E N, separated by whitespace, commas or semicolons;
    `#` starts a comment. An optional first line of column names (e.g. `e_m,n_m`, `N E`, or the
    export header) lets the columns come in any order; other columns are ignored, a `segment` column
    gives the labels. The path is closed when the last point is within 1.5 median spacings of the
    first (a repeated first point is dropped). With s_m, heading_rad and curvature_1pm columns the
    values are taken as given at the points; otherwise they come from a cubic spline through the
    points (periodic when closed) and the labels from the curvature."""
    name = str(name_or_path).strip()
    key = name[len("builtin:"):] if name.startswith("builtin:") else name
    if key.lower() in _BUILTINS:
        return _builtin(key.lower())
    if name.startswith("builtin:"):
        raise TrajectoryError(f"unknown built-in trajectory {key!r} (built-ins: {', '.join(_BUILTINS)})")
    path = Path(name).expanduser()
    if not path.exists():
        raise TrajectoryError(f"trajectory {name!r} is neither a built-in ({', '.join(_BUILTINS)}) "
                              f"nor an existing point file")
    return _load_file(path)


def export_csv(traj: Trajectory, path, spacing_m: float = 0.1) -> None:
    """Write the point list every spacing_m as CSV with the header EXPORT_HEADER."""
    text = traj.csv_text(spacing_m)
    try:
        with open(path, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
    except OSError as exc:
        raise TrajectoryError(f"cannot write {path}: {exc.strerror}") from None
