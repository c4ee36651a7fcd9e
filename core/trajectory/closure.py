"""Closure as a surveyor means it: a chain of elements whose end meets its start within a tolerance
a design file can express (`ClosureTolerance`, [run] closure_tol_m and closure_tol_rad, default
1 mm and 1 mrad) is a closed loop, closed exactly by the smallest change of its elements.

How (`close_chain`, `Alignment.closed_within`): the misclosure (end position and heading against
the start, beyond whole turns) is spread over the element lengths weighted by their lengths, as the
compass rule weights a traverse's legs: the change of least sum of dL^2 / L that closes the chain,
by Gauss-Newton steps on the end pose. The radii stay as designed. Only when the lengths cannot
close the chain (two arcs of slightly different radii, say) are the curvatures changed as well,
each distinct curvature of the design as one (so joints that met in curvature still meet). The
result meets the exact test (EXACT_CLOSURE_M, EXACT_CLOSURE_RAD: the end is the start); a chain
that meets it already is left as it is, one outside the tolerance stays open. The change is kept
as a `Closure` record for `trajectory show` and the session's manifest.

A point list closes as before (its last point within 1.5 spacings of the first); a last point
within the tolerance of the first is the first repeated (`repeated_point`), dropped and recorded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..numeric import TWO_PI, wrap_pi
from .pieces import chained

if TYPE_CHECKING:
    from ..config import Config

EXACT_CLOSURE_M = 1e-6  # an end this close to the start, in position and heading, is the start
EXACT_CLOSURE_RAD = 1e-6
CLOSURE_TOL_M = 1e-3  # the defaults of [run] closure_tol_m and closure_tol_rad
CLOSURE_TOL_RAD = 1e-3
_SOLVED = 1e-10  # the adjusted chain's end pose is the start to this [m, rad]: well inside the exact test
_ITERATIONS = 10
# A change this many times the misclosure (end distance plus heading times the loop's length) is
# no adjustment but a different design: the lengths are the wrong lever there.
_MAX_CHANGE_FACTOR = 20.0


@dataclass(frozen=True)
class ClosureTolerance:
    """How far a chain's end may lie from its start and still close: m [m], rad [rad]."""

    m: float = CLOSURE_TOL_M
    rad: float = CLOSURE_TOL_RAD

    def text(self) -> str:
        return f"{self.m * 1e3:g} mm / {self.rad * 1e3:g} mrad"


DEFAULT_TOLERANCE = ClosureTolerance()


def closure_tolerance(cfg: Config) -> ClosureTolerance:
    """The closure tolerance of a config ([run] closure_tol_m, closure_tol_rad)."""
    return ClosureTolerance(cfg.run.closure_tol_m, cfg.run.closure_tol_rad)


@dataclass(frozen=True)
class Closure:
    """How a loop that met its start within the tolerance was closed exactly.

    gap_m, gap_rad: the end's distance and heading from the start before [m, rad] (gap_rad None
    for points without headings); how: "lengths" (the misclosure distributed over the element
    lengths), "lengths and curvatures", or "repeated point" (a point file's last point was its
    first again, within the tolerance, and was dropped); changes: (element number from 1, kind,
    length change [m], largest curvature change [1/m]) of each changed element; line: the
    file line of the dropped point; tolerance: the one it met."""

    gap_m: float
    gap_rad: float | None
    how: str
    tolerance: ClosureTolerance
    changes: tuple[tuple[int, str, float, float], ...] = ()
    line: int | None = None

    def largest(self) -> tuple[int, str, float, float] | None:
        """The change of the element whose length changed most (None for a repeated point)."""
        return max(self.changes, key=lambda c: abs(c[2])) if self.changes else None

    def describe(self) -> str:
        """The misclosure: 'within 1 mm / 1 mrad: the end was ... from the start'."""
        gap = f"{self.gap_m * 1e3:.3g} mm"
        if self.gap_rad is not None:
            gap += f" and {abs(self.gap_rad) * 1e3:.3g} mrad"
        if self.how == "repeated point":
            at = f" (line {self.line})" if self.line is not None else ""
            return f"within {self.tolerance.text()}: the last point{at} is {gap} from the first"
        return f"within {self.tolerance.text()}: the end was {gap} from the start"

    def short(self) -> str:
        """A line for the TUI's narrow info box (at most 44 columns)."""
        if self.how == "repeated point":
            return f"loop: last point {self.gap_m * 1e3:.3g} mm off, dropped"
        return f"loop closed: gap {self.gap_m * 1e3:.3g} mm {abs(self.gap_rad) * 1e3:.3g} mrad"

    def adjustment(self) -> str:
        """What closed it: the elements changed, by how much at most, and which."""
        if self.how == "repeated point":
            return "the last point taken as the first repeated, and dropped"
        n, kind, dl, _ = self.largest()
        text = (f"element {self.how} adjusted, the misclosure spread over them weighted by "
                f"length: at most {dl * 1e3:+.3g} mm (element {n}, {kind})")
        m, kind_k, _, dk = max(self.changes, key=lambda c: abs(c[3]))
        if dk != 0.0:
            text += f", curvature at most {dk:+.3g} 1/m (element {m}, {kind_k})"
        return text

    def record(self) -> dict:
        """The closure for a session's manifest (SI units)."""
        out = {"how": self.how, "gap_m": self.gap_m, "gap_rad": self.gap_rad,
               "tolerance_m": self.tolerance.m, "tolerance_rad": self.tolerance.rad}
        if self.line is not None:
            out["line"] = self.line
        if self.changes:
            out["changes"] = [{"element": n, "kind": kind, "length_change_m": dl, "curvature_change_1pm": dk}
                              for n, kind, dl, dk in self.changes]
        return out


def misclosure(start, specs) -> tuple[float, float, int]:
    """(distance [m], heading [rad] beyond whole turns, whole turns) of the chain's end from its start."""
    x, y, th, _ = chained(start, specs).end_pose
    turns = round((th - start[2]) / TWO_PI)
    return math.hypot(x - start[0], y - start[1]), float(wrap_pi(th - start[2])), int(turns)


def closes_exactly(gap_m: float, gap_rad: float) -> bool:
    return gap_m < EXACT_CLOSURE_M and abs(gap_rad) < EXACT_CLOSURE_RAD


def close_chain(start, specs, tol: ClosureTolerance):
    """(specs, Closure | None, closed): the chain as it is when it closes exactly (None) or does not
    close within tol (closed False); else its specs changed by the smallest adjustment that closes
    it exactly, with the record of the change."""
    gap_m, gap_rad, turns = misclosure(start, specs)
    if closes_exactly(gap_m, gap_rad):
        return tuple(specs), None, True
    if gap_m > tol.m or abs(gap_rad) > tol.rad:
        return tuple(specs), None, False
    length = sum(spec[1] for spec in specs)
    limit = _MAX_CHANGE_FACTOR * (gap_m + abs(gap_rad) * length)
    for how, variables in (("lengths", _length_variables), ("lengths and curvatures", _all_variables)):
        q0, scale, step, make = variables(specs)
        q = _solve(start, make, q0, scale, step, turns)
        if q is None:
            continue
        new = make(q)
        dl = [b[1] - a[1] for a, b in zip(specs, new)]
        if min(spec[1] for spec in new) > 0.0 and max(map(abs, dl)) <= limit:
            changes = tuple((i + 1, a[0], b[1] - a[1], max(b[2] - a[2], b[3] - a[3], key=abs))
                            for i, (a, b) in enumerate(zip(specs, new)) if b[1:] != a[1:])
            return new, Closure(gap_m, gap_rad, how, tol, changes), True
    return tuple(specs), None, False


def _length_variables(specs):
    """The lengths, weighted by their square roots (least sum of dL^2 / L)."""
    q0 = np.array([spec[1] for spec in specs], dtype=float)

    def make(q):
        return tuple((kind, float(L), k0, k1) for (kind, _, k0, k1), L in zip(specs, q))
    return q0, np.sqrt(q0), 1e-7 * q0, make


def _all_variables(specs):
    """The lengths, and each distinct non-zero curvature of the chain as a relative change."""
    levels: list[float] = []

    def level(k: float) -> int | None:
        if k == 0.0:
            return None
        for j, v in enumerate(levels):
            if abs(v - k) <= 1e-9 * abs(k):
                return j
        levels.append(k)
        return len(levels) - 1

    index = [(level(k0), level(k1) if kind == "clothoid" else None) for kind, _, k0, k1 in specs]
    lengths = np.array([spec[1] for spec in specs], dtype=float)
    total = float(lengths.sum())

    def make(q):
        out = []
        for (kind, _, k0, k1), L, (j0, j1) in zip(specs, q, index):
            k0 = k0 if j0 is None else k0 * (1.0 + q[len(specs) + j0])
            k1 = (k0 if kind == "circle" else k1) if j1 is None else k1 * (1.0 + q[len(specs) + j1])
            out.append((kind, float(L), float(k0), float(k1)))
        return tuple(out)
    # a relative curvature change r moves the end by about r times the loop's length
    scale = np.concatenate([np.sqrt(lengths), np.full(len(levels), 1.0 / total)])
    step = np.concatenate([1e-7 * lengths, np.full(len(levels), 1e-7)])
    return np.concatenate([lengths, np.zeros(len(levels))]), scale, step, make


def _solve(start, make, q0, scale, step, turns: int):
    """The parameters nearest q0 (in units of `scale`) that close the chain; None if they do not.
    step: the forward-difference step of each parameter."""
    def gap(q):
        x, y, th, _ = chained(start, make(q)).end_pose
        return np.array([x - start[0], y - start[1], th - start[2] - TWO_PI * turns])

    q = q0.copy()
    for _ in range(_ITERATIONS):
        g = gap(q)
        if math.hypot(g[0], g[1]) < _SOLVED and abs(g[2]) < _SOLVED:
            return q
        J = np.empty((3, len(q)))
        for i in range(len(q)):
            dq = q.copy()
            dq[i] += step[i]
            J[:, i] = (gap(dq) - g) / step[i]
        q = q - scale * np.linalg.lstsq(J * scale, g, rcond=None)[0]
        if not np.all(np.isfinite(q)):
            return None
    g = gap(q)
    return q if math.hypot(g[0], g[1]) < _SOLVED and abs(g[2]) < _SOLVED else None


def repeated_point(gap_m: float, spacing_m: float, tol: ClosureTolerance) -> bool:
    """A point list's last point, gap_m [m] from its first, is the first repeated: within the
    tolerance, and nearer than half the spacing of the points."""
    return gap_m <= min(tol.m, 0.5 * spacing_m)
