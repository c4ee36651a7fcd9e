"""Lateral deviation: the foot point of a position on the smooth path (`Projection`), found on a
table of samples (`SampleTable`); `tracking` follows it from cycle to cycle for the control loop.

A trajectory is a smooth curve, never its polyline: for projection the curve is sampled every
<= 5 mm and the nearest sample is refined on its osculating circle, which leaves an error of
about kappa' u^3 / 6 < 1e-8 m (u <= 2.5 mm); the 0.1 m chords would be off by up to
c^2 / (8 R) = 1.7 mm in the 0.75 m arcs. Lateral deviation is positive to the LEFT of the
direction of travel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from math import atan2, cos, sin

import numpy as np

from ..interfaces import with_fast_of
from .geometry import KAPPA_ZERO_1PM, Geometry, TrajectoryError

DENSE_SPACING_M = 0.005  # projection samples; sagitta 0.004 mm at R 0.75 m before the arc refinement


@with_fast_of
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


class SampleTable:
    """The path sampled every <= DENSE_SPACING_M, and the foot-point search on those samples.

    Sample i lies at station i * h; on a closed path indices past either end wrap around."""

    def __init__(self, geometry: Geometry, closed: bool, length_m: float, turn_rad: float) -> None:
        self._geo = geometry
        self.closed = closed
        self.length_m = length_m
        self._turn = turn_rad  # heading gained over one lap of a closed path
        n = max(3, math.ceil(length_m / DENSE_SPACING_M))
        self.h = length_m / n
        s = np.arange(n if closed else n + 1) * self.h
        if not closed:
            s[-1] = length_m
        x, y, th, k = geometry.eval(s)
        self.N = len(s)
        self.x, self.y = x, y
        # Python lists for the scalar refinement: indexing numpy arrays element-wise is slow.
        self._lx, self._ly, self._lth, self._lk, self._ldk = (
            a.tolist() for a in (x, y, th, k, geometry.dkappa(s)))
        self._window_cache: dict[float, np.ndarray] = {}

    def offsets(self, window_m: float) -> np.ndarray:
        """Sample offsets -k..k covering +-window_m (at most half a closed path either way)."""
        off = self._window_cache.get(window_m)
        if off is None:
            if not (window_m > 0.0 and math.isfinite(window_m)):
                raise TrajectoryError(f"projection window must be a positive number of metres, got {window_m}")
            k = min(int(math.ceil(window_m / self.h)), self.N // 2)
            off = np.arange(-k, k + 1)
            self._window_cache[window_m] = off
        return off

    def project(self, e_m: float, n_m: float) -> Projection:
        """Foot point of (e, n) searched over the whole path."""
        i = int(np.argmin((self.x - e_m) ** 2 + (self.y - n_m) ** 2))
        return self.refine(e_m, n_m, i)

    def project_near(self, e_m: float, n_m: float, near_station_m: float, offsets: np.ndarray) -> Projection:
        """Foot point of (e, n) searched only at near_station_m + offsets samples."""
        return self.refine(e_m, n_m, *self.nearest_in_window(e_m, n_m, near_station_m, offsets))

    def nearest_in_window(self, e_m: float, n_m: float, near_station_m: float,
                          offsets: np.ndarray) -> tuple[int, int, int]:
        """Index of the nearest sample within the window and the window's first and last index
        (not wrapped: they may run past either end of a closed path)."""
        idx = offsets + int(round(near_station_m / self.h))
        if self.closed:
            xs = self.x.take(idx, mode="wrap")
            ys = self.y.take(idx, mode="wrap")
        else:
            idx = np.clip(idx, 0, self.N - 1)
            xs = self.x[idx]
            ys = self.y[idx]
        j = int(np.argmin((xs - e_m) ** 2 + (ys - n_m) ** 2))
        return int(idx[j]), int(idx[0]), int(idx[-1])

    def walk(self, e: float, n: float, i: int, lo: int, hi: int) -> Projection | None:
        """`refine` from sample i if the osculating-circle walk settles inside (lo, hi) within
        a few steps; None if it does not (far off the path, or at the window's edge)."""
        h, N = self.h, self.N
        lx, ly, lth, lk = self._lx, self._ly, self._lth, self._lk
        for _ in range(6):
            m = i % N
            x0, y0, th, k = lx[m], ly[m], lth[m], lk[m]
            c, sn = cos(th), sin(th)
            ex, ny = e - x0, n - y0
            dx = ex * c + ny * sn
            dy = -ex * sn + ny * c
            u = atan2(k * dx, 1.0 - k * dy) / k if abs(k) > KAPPA_ZERO_1PM else dx
            j = i + round(u / h)  # round() of a float is an int
            if j == i:  # settled: what `refine` would find from here, without its first step again
                return self._foot(i, lo, hi, x0, y0, th, k, c, sn, dx, dy, u) if lo < i < hi else None
            if not lo < j < hi:
                return None
            i = j
        return None

    def refine(self, e: float, n: float, i: int, lo: int | None = None, hi: int | None = None) -> Projection:
        """Foot point on the osculating circle at sample i, moving to the next sample while the
        foot point lies more than half a spacing away from it; never outside [lo, hi]."""
        h, N = self.h, self.N
        if lo is None:
            lo, hi = (-N, 2 * N) if self.closed else (0, N - 1)
        lx, ly, lth, lk = self._lx, self._ly, self._lth, self._lk
        for _ in range(8):
            m = i % N
            x0, y0, th, k = lx[m], ly[m], lth[m], lk[m]
            c, sn = cos(th), sin(th)
            ex, ny = e - x0, n - y0
            dx = ex * c + ny * sn  # along the tangent
            dy = -ex * sn + ny * c  # along the left normal
            u = atan2(k * dx, 1.0 - k * dy) / k if abs(k) > KAPPA_ZERO_1PM else dx
            j = min(max(i + round(u / h), lo), hi)
            if j == i:
                break
            i = j
        return self._foot(i, lo, hi, x0, y0, th, k, c, sn, dx, dy, u)

    def _foot(self, i: int, lo: int, hi: int, x0: float, y0: float, th: float, k: float, c: float,
              sn: float, dx: float, dy: float, u: float) -> Projection:
        """The projection from sample i = (x0, y0, th, k), cos and sin of th, the position
        (dx, dy) in the sample's tangent frame and the foot point's arc length u from it."""
        h, N = self.h, self.N
        r2 = dx * dx + dy * dy
        q = 1.0 - 2.0 * k * dy + k * k * r2
        lat = (2.0 * dy - k * r2) / (1.0 + math.sqrt(max(q, 0.0)))  # = (1 - sqrt(q)) / k, stable at k = 0
        if i == lo or i == hi:  # the foot point lies outside the window: stop at its edge
            u = min(max(u, (lo - i) * h), (hi - i) * h)
        if abs(k) > KAPPA_ZERO_1PM:
            fx, fy = sin(k * u) / k, 2.0 * sin(0.5 * k * u) ** 2 / k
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
        return Projection.of(station_m=s, lat_dev_m=lat, segment=label, curvature_1pm=kappa,
                             heading_rad=heading, e_m=x0 + c * fx - sn * fy,
                             n_m=y0 + sn * fx + c * fy)
