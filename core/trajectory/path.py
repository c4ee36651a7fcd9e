"""The `Trajectory`: a reference path for one vehicle point, over either geometry backend.

It wraps stations on closed paths and clamps them on open ones, samples the path into points
(also as the CSV text `export` writes and the digest is taken of), and answers the projection
queries of the control loop through its `SampleTable`.
"""

from __future__ import annotations

import hashlib
import math
from typing import TYPE_CHECKING

import numpy as np

from .frame import local_origin_for
from .geometry import KAPPA_ZERO_1PM, Geometry, TrajectoryError, check_path_length
from .projection import Projection, SampleTable

if TYPE_CHECKING:
    from .alignment import Design
    from .closure import Closure

GUIDED_POINTS = ("prism", "cg")
EXPORT_HEADER = "s_m,e_m,n_m,heading_rad,curvature_1pm,segment"
_COUNT_TOL_M = 1e-6  # points(): a station this close to the end of a closed path is the start again


class Trajectory:
    """A reference path for one vehicle point. Construct with `load_trajectory`.

    design: the elements it was made of when it comes from a fitted point file or LandXML.
    closure: how a loop that met its start within the closure tolerance was closed (None when
    it closed as it was, or is open).
    local_origin: (E, N) [m] the control loop computes relative to (see `frame`): (0, 0) for a
    path on the lab floor, the start rounded to whole metres in projected coordinates."""

    def __init__(self, name: str, geometry: Geometry, closed: bool, source: str,
                 guided_point: str = "prism", design: Design | None = None,
                 closure: Closure | None = None) -> None:
        if guided_point not in GUIDED_POINTS:
            raise TrajectoryError(f"guided point must be one of {', '.join(GUIDED_POINTS)}, got {guided_point!r}")
        self.name = name
        self.source = source
        self.closed = closed
        self.guided_point = guided_point
        self.design = design
        self.closure = closure
        self._geo = geometry
        self.length_m = float(geometry.length)
        check_path_length(self.length_m, source)  # before it is sampled
        x0, y0, th0, _ = geometry.eval(np.array([0.0]))
        self._start = (float(x0[0]), float(y0[0]), float(th0[0]))
        turn = geometry.end_pose[2] - self._start[2] if closed else 0.0
        self.samples = SampleTable(geometry, closed, self.length_m, turn)
        self.local_origin = local_origin_for(self.bounding_box(), self._start[:2])
        self._local: Trajectory | None = None

    def __repr__(self) -> str:
        return (f"Trajectory({self.name!r}, length_m={self.length_m:.6f}, closed={self.closed}, "
                f"source={self.source!r})")

    def with_guided_point(self, guided_point: str) -> Trajectory:
        """The same path declared for the other vehicle point ("prism" or "cg")."""
        return Trajectory(self.name, self._geo, self.closed, self.source, guided_point, self.design,
                          self.closure)

    def to_local(self) -> Trajectory:
        """The same path moved so that `local_origin` is (0, 0): what the control loop and the
        simulator run on. The trajectory itself when its origin is (0, 0); made once."""
        e0, n0 = self.local_origin
        if e0 == 0.0 and n0 == 0.0:
            return self
        if self._local is None:
            self._local = Trajectory(self.name, self._geo.translated(-e0, -n0), self.closed,
                                     self.source, self.guided_point, self.design, self.closure)
        return self._local

    # -- evaluation -----------------------------------------------------------------------------

    def _wrap(self, s):
        s = np.asarray(s, dtype=float)
        if self.closed:
            w = np.mod(s, self.length_m)
            return np.where(w >= self.length_m, 0.0, w)
        return np.clip(s, 0.0, self.length_m)

    def wrap_station(self, s_m: float) -> float:
        """s_m [m] onto the path: modulo the length when closed, clamped to [0, length] when open."""
        return float(self._wrap(s_m))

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

    def curvature_rate_at(self, s_m: np.ndarray) -> np.ndarray:
        """d curvature / ds [1/m^2] at the stations s_m (an array)."""
        return self._geo.dkappa(self._wrap(s_m))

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
        return math.inf if k < KAPPA_ZERO_1PM else 1.0 / k

    def segment_table(self) -> list[dict]:
        """One row per piece (built-ins) or per run of equal labels (files):
        kind, start_m, length_m, kappa_start, kappa_end."""
        return [dict(r) for r in self._geo.segment_table()]

    def elements(self) -> tuple[tuple[float, float, float], list[tuple[str, float, float, float]]] | None:
        """(start E, N, heading) and (kind, length_m, k0_1pm, k1_1pm) of each element, for a path
        made of lines, clothoids and arcs (built-ins, fitted point files, LandXML); None for a
        path through given points (our CSV export read back)."""
        pieces = getattr(self._geo, "pieces", None)
        if pieces is None:
            return None
        return ((pieces[0].x0, pieces[0].y0, pieces[0].th0),
                [(p.kind, p.length, p.k0, p.k1) for p in pieces])

    def bounding_box(self) -> tuple[float, float, float, float]:
        """e_min, n_min, e_max, n_max [m] of the smooth path (5 mm samples)."""
        x, y = self.samples.x, self.samples.y
        return (float(x.min()), float(y.min()), float(x.max()), float(y.max()))

    def csv_text(self, spacing_m: float = 0.1) -> str:
        """The point list every spacing_m [m] as CSV text with the header EXPORT_HEADER, 9
        decimals (it reads back through `load_trajectory` to the same points)."""
        pts = self.points(spacing_m)
        lines = [EXPORT_HEADER]
        for i in range(len(pts["s_m"])):
            nums = (pts["s_m"][i], pts["e_m"][i], pts["n_m"][i], pts["heading_rad"][i], pts["curvature_1pm"][i])
            lines.append(",".join(_fmt(v) for v in nums) + "," + pts["segment"][i])
        return "\n".join(lines) + "\n"

    def digest(self) -> str:
        """sha256 (hex) of the exported 0.1 m point list."""
        return hashlib.sha256(self.csv_text(0.1).encode("utf-8")).hexdigest()

    # -- projection -----------------------------------------------------------------------------

    def project(self, e_m: float, n_m: float, near_station_m: float | None = None,
                window_m: float = 0.6) -> Projection:
        """Foot point of (e, n) on the smooth path: over the whole path when near_station_m is None,
        else only within +-window_m of that station (wrapping on closed paths)."""
        if near_station_m is None:
            return self.samples.project(e_m, n_m)
        return self.samples.project_near(e_m, n_m, near_station_m, self.samples.offsets(window_m))


def _fmt(v: float) -> str:
    return f"{round(float(v), 9) + 0.0:.9f}"  # + 0.0 turns -0.0 into 0.0
