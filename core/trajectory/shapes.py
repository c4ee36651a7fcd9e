"""The built-in shapes (oval, eight, kidney) as chains of straight / clothoid / circle pieces.

Each is closed, starts at the origin heading east (+x), and is continuous in curvature (G2).
"""

from __future__ import annotations

import math
from functools import cache

from scipy.optimize import least_squares

from .geometry import TrajectoryError
from .path import Trajectory
from .pieces import Piece, PieceGeometry, chain, chained


def _oval() -> list[Piece]:
    """11.000 m oval: straight, clothoid 0.5 m, arc R 0.75 m, clothoid, straight, mirrored turn.
    Closure is exact by symmetry."""
    R, Lc = 0.75, 0.50
    Ls = 5.5 - math.pi * R - Lc  # 2.6438 m: P = 2 Ls + 2 (pi R + Lc) = 11 m
    La = math.pi * R - Lc
    k = 1.0 / R
    turn = [("clothoid", Lc, 0.0, k), ("circle", La, k, k), ("clothoid", Lc, k, 0.0)]
    return chain((0.0, 0.0, 0.0), [("straight", Ls, 0.0, 0.0), *turn, ("straight", Ls, 0.0, 0.0), *turn])


def _eight() -> list[Piece]:
    """Figure eight: a left loop east of the crossing and a right loop west of it, joined through the
    crossing by S-transitions (clothoid +k -> 0, straight, clothoid 0 -> -k). Each loop turns by
    pi + 2 alpha and is symmetric about the horizontal through the crossing, which fixes the
    straight's length; the west half is the mirror image of the east half. Starts at the southern
    apex of the east loop, heading east."""
    R, Lc, alpha = 0.80, 0.50, math.radians(35.0)
    k = 1.0 / R
    La = R * (math.pi + 2.0 * alpha) - Lc
    # Height of the loop's midpoint above its entry point (entry heading -alpha at the origin).
    probe = chained((0.0, 0.0, -alpha), [("clothoid", Lc, 0.0, k), ("circle", La / 2.0, k, k)])
    rise = probe.end_pose[1]
    d = rise / math.sin(alpha)  # entry point to crossing along the straight
    u0 = R * alpha - Lc / 2.0  # arc length into the east arc where the heading is 0
    if u0 <= 0.0:
        raise TrajectoryError("eight: the start must lie in the arc (alpha > Lc / 2R)")
    specs = [("circle", La - u0, k, k), ("clothoid", Lc, k, 0.0), ("straight", 2.0 * d, 0.0, 0.0),
             ("clothoid", Lc, 0.0, -k), ("circle", La, -k, -k), ("clothoid", Lc, -k, 0.0),
             ("straight", 2.0 * d, 0.0, 0.0), ("clothoid", Lc, 0.0, k), ("circle", u0, k, k)]
    return chain((0.0, 0.0, 0.0), specs)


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


def _kidney() -> list[Piece]:
    """Kidney: three convex turns and one concave (negative-kappa) stretch on the north side; the
    closure (end pose = start pose + one turn) is solved by least squares over three lengths."""

    def residual(v):
        x, y, th, _ = chained((0.0, 0.0, 0.0), _kidney_specs(*v)).end_pose
        return [x, y, th - 2.0 * math.pi]

    sol = least_squares(residual, [2.0, 1.5, 2.0], method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    err = max(abs(r) for r in residual(sol.x))
    if err > 1e-10 or min(sol.x) <= 0.0:
        raise TrajectoryError(f"kidney: closure did not converge (end pose off by {err:.3g}, lengths {sol.x})")
    return chain((0.0, 0.0, 0.0), _kidney_specs(*sol.x))


_BUILTINS = {"oval": _oval, "eight": _eight, "kidney": _kidney}


def builtin_names() -> list[str]:
    return list(_BUILTINS)


@cache
def builtin(name: str) -> Trajectory:
    """The built-in `name` (one of builtin_names()), built once per process."""
    return Trajectory(name, PieceGeometry(_BUILTINS[name]()), closed=True, source=f"builtin:{name}")
