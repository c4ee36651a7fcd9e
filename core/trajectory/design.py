"""Trajectories made of design elements: the `Alignment` of a `Design` (lines, clothoids, arcs
fitted to a point file or read from LandXML) becomes a `Trajectory` over its pieces, so its
curvature is the elements' (no noise for the pre-control) and its segment labels are the elements'
kinds; and the size a designer gives an element.
"""

from __future__ import annotations

import math

import numpy as np

from .alignment import Alignment, Design
from .closure import Closure
from .path import Trajectory
from .pieces import PieceGeometry, chain

_JOINT_TOL_M = 1e-3  # a start station this close to a joint starts there (no sliver element)


def from_design(name: str, design: Design, source: str, start_e_n: tuple[float, float] | None = None,
                closure: Closure | None = None) -> Trajectory:
    """The trajectory over the design's elements, in the file's absolute frame (E, N).

    start_e_n: a closed path starts at the foot of this point (a survey's first point) rather than
    at the alignment's first joint; the element there is split in two. closure: how the loop was
    closed when not by changing the elements (a point file's repeated point)."""
    a = design.alignment
    start, specs = a.start, a.specs
    if a.closed and start_e_n is not None:
        start, specs = _rotated(a, _station_of(a, *start_e_n))
    x, y, th = start
    pieces = chain((a.origin_e_m + x, a.origin_n_m + y, th), specs)
    return Trajectory(name, PieceGeometry(pieces), closed=a.closed, source=source, design=design,
                      closure=closure or a.closure)


def _station_of(a: Alignment, e_m: float, n_m: float) -> float:
    """Station [m] of the foot of (e, n) on the alignment: the nearest of 1 cm samples, refined."""
    s = np.arange(0.0, a.length_m, 0.01)
    x, y, _, _ = a.evaluate(s)
    i = int(np.argmin((a.origin_e_m + x - e_m) ** 2 + (a.origin_n_m + y - n_m) ** 2))
    foot, _ = a.offsets(np.array([e_m]), np.array([n_m]), np.array([s[i]]))
    return float(np.mod(foot[0], a.length_m))


def _rotated(a: Alignment, s0_m: float):
    """Start pose and specs of the closed alignment `a` begun at station s0_m."""
    bounds = a.element_starts_m()
    i = min(int(np.searchsorted(bounds, s0_m, side="right")) - 1, len(a.specs) - 1)
    kind, length, k0, k1 = a.specs[i]
    u = s0_m - bounds[i]
    specs = list(a.specs[i + 1:]) + list(a.specs[:i])
    if len(a.specs) == 1:  # a circle: one element from anywhere on it
        specs = list(a.specs)
    elif u <= _JOINT_TOL_M:
        specs = [a.specs[i]] + specs
    elif length - u <= _JOINT_TOL_M:
        specs = specs + [a.specs[i]]
    else:
        k = k0 + (k1 - k0) * u / length
        specs = [(kind, length - u, k, k1)] + specs + [(kind, u, k0, k)]
    x, y, th, _ = a.evaluate(np.array([bounds[i] + u if u > _JOINT_TOL_M else bounds[i]]))
    return (float(x[0]), float(y[0]), math.remainder(float(th[0]), 2.0 * math.pi)), tuple(specs)


def element_size(kind: str, length_m: float, k0_1pm: float, k1_1pm: float) -> str:
    """The size a designer gives an element: "R 0.750 L" for an arc (L / R: turning left or
    right), "A 0.612" for a clothoid (A^2 = length / |curvature change|), "" for a line."""
    if kind == "circle" and k0_1pm != 0.0:
        return f"R {1.0 / abs(k0_1pm):.3f} {'L' if k0_1pm > 0.0 else 'R'}"
    if kind == "clothoid" and k1_1pm != k0_1pm:
        return f"A {math.sqrt(length_m / abs(k1_1pm - k0_1pm)):.3f}"
    return ""
