"""Design alignments: a start pose and a chain of lines, clothoids and arcs (`Alignment`), what they
were made from (`Design`), and the foot points of surveyed points on them.

The elements are the specs `(kind, length_m, k0_1pm, k1_1pm)` the built-in shapes are chained
from, evaluated by the same pieces (`pieces`), in a local frame whose origin (`origin_e_m`,
`origin_n_m`) is kept apart so projected coordinates (E ~ 5e5, N ~ 5e6) lose no precision. Frame
and signs as for trajectories: x = Easting, y = Northing, heading counter-clockwise from +x,
curvature positive to the left; elements join continuous in position and heading (curvature may
jump). `fitting` makes an alignment from surveyed points, `landxml` reads and writes one.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from ..interfaces import ConfigError
from .closure import Closure, ClosureTolerance, close_chain
from .pieces import PieceGeometry, chain


class AlignmentError(ConfigError):
    """The points cannot be represented by lines, clothoids and arcs within the tolerance.

    worst_index: 0-based index of the point farthest from the best fit (None when not applicable);
    max_residual_m: its distance."""

    def __init__(self, message: str, worst_index: int | None = None, max_residual_m: float | None = None):
        super().__init__(message)
        self.worst_index = worst_index
        self.max_residual_m = max_residual_m


@dataclass(frozen=True)
class Alignment:
    """Lines, clothoids and arcs chained from `start` = (x, y, heading) [m, m, rad] in the local frame.

    specs: ((kind, length_m, k0_1pm, k1_1pm), ...); absolute E = origin_e_m + x, N = origin_n_m + y.
    closed: the end pose is the start pose (heading + 2 pi turns).
    rms_m, max_m, worst_index: perpendicular distances of the fitted points (None for a design).
    closure: how the elements were changed to close the loop exactly (`closed_within`), or None.
    """

    start: tuple[float, float, float]
    specs: tuple[tuple[str, float, float, float], ...]
    closed: bool = False
    origin_e_m: float = 0.0
    origin_n_m: float = 0.0
    rms_m: float | None = None
    max_m: float | None = None
    worst_index: int | None = None
    n_points: int = 0
    closure: Closure | None = None

    @property
    def length_m(self) -> float:
        return float(sum(spec[1] for spec in self.specs))

    @cached_property
    def geometry(self) -> PieceGeometry:
        """The elements as pieces, in the local frame."""
        return PieceGeometry(chain(self.start, self.specs))

    def element_starts_m(self) -> np.ndarray:
        """Station of each element's start [m]; the last entry is the total length."""
        return np.concatenate([[0.0], np.cumsum([spec[1] for spec in self.specs])])

    def evaluate(self, s_m):
        """x, y (local frame), heading, curvature at stations s_m [m, m, rad, 1/m].

        Closed alignments wrap the station; open ones extend their first and last element."""
        geo = self.geometry
        s = np.asarray(s_m, dtype=float)
        if self.closed:
            s = np.mod(s, geo.length)
        x, y, th, k = geo.eval(np.atleast_1d(s).ravel())
        shape = np.shape(s_m)
        return x.reshape(shape), y.reshape(shape), th.reshape(shape), k.reshape(shape)

    def closed_within(self, tol: ClosureTolerance) -> Alignment:
        """The alignment closed when its end meets its start within tol: as it is when it closes
        exactly, else with the smallest change of its elements that does (see `closure`); open
        (as it is) otherwise."""
        specs, closure, closed = close_chain(self.start, self.specs, tol)
        if not closed:
            return replace(self, closed=False, closure=None)
        return replace(self, specs=specs, closed=True, closure=closure)

    def end_pose(self) -> tuple[float, float, float]:
        """x, y, heading [m, m, rad] at the end of the last element (local frame)."""
        return self.geometry.end_pose[:3]

    def offsets(self, e_m, n_m, station_guess_m, iterations: int = 4):
        """Foot stations and signed perpendicular distances (left positive) [m] of absolute points.

        station_guess_m: a station near each point's foot (within a few centimetres on curves);
        Newton steps on the osculating circle do the rest."""
        x = np.asarray(e_m, dtype=float) - self.origin_e_m
        y = np.asarray(n_m, dtype=float) - self.origin_n_m
        return foot_points(self.geometry, x, y, np.asarray(station_guess_m, dtype=float), self.closed,
                           iterations)


def foot_points(geo: PieceGeometry, x, y, s, closed: bool, iterations: int):
    """Newton steps of the stations s towards the feet of the points (x, y) on the pieces (local
    frame, vectorised); returns (stations, signed distances left positive) [m]."""
    s = np.array(s, dtype=float)
    for it in range(iterations + 1):
        cx, cy, th, k = geo.eval(np.mod(s, geo.length) if closed else s)
        dx, dy = x - cx, y - cy
        c, sn = np.cos(th), np.sin(th)
        d = dy * c - dx * sn
        if it == iterations:
            return s, d
        # Foot on the osculating circle: along-track offset over (1 - k d).
        s = s + (dx * c + dy * sn) / np.maximum(1.0 - k * d, 0.2)
    raise AssertionError("unreachable")


@dataclass(frozen=True)
class Design:
    """Where a trajectory's elements come from.

    alignment: the elements, with the fit's residuals when fitted (rms_m, max_m, worst_index).
    how: a phrase for `trajectory show` ("fitted to the file's points", "LandXML alignment 'A'").
    worst_line: the file line of the point farthest from a fitted alignment (None for LandXML).
    units: how the file's lengths were converted ("" when metres).
    sta_start_m: the design's own station of the alignment's start (LandXML staStart), None when
    the design has no stationing (a fitted point file).
    transform: how the design was brought onto the floor (a `transform.RoadTransform`, untyped
    here as transform builds on this module; None: as the file has it)."""

    alignment: Alignment
    how: str
    worst_line: int | None = None
    units: str = ""
    sta_start_m: float | None = None
    transform: object | None = None

    def station_m(self, s_m: float) -> float | None:
        """The design's own station [m] of the trajectory's station s_m (None without stationing):
        through the transform for a section brought onto the floor (section start + N s)."""
        if self.transform is not None:
            return float(self.transform.design_station(s_m))
        return None if self.sta_start_m is None else self.sta_start_m + s_m
