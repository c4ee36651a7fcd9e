"""The element sequence searched: a chain refined on the nodes, then local changes of its
sequence tried and kept while they lower the information criterion.
"""

from __future__ import annotations

import math

import numpy as np

from ..alignment import foot_points
from ..pieces import chained
from .refinement import Model, params, refine
from .survey import Nodes

_REFINE_MAX_POINTS = 3000  # nodes the refinement fits at most (evenly by index)
_MOVE_POINTS = 400  # refinement points for scoring a change of the element sequence
_BENT_LINE_RAD = 0.2  # an arc turning less than this is also tried as a line
_SCORING_TOL = 1e-6  # least-squares tolerance when only scoring a move (the kept one is refined fully)


def _refine_points(nodes: Nodes, closed: bool, s_start: float):
    """Nodes (at most _REFINE_MAX_POINTS, evenly by index) and their stations from the start."""
    r = max(1, math.ceil(len(nodes.x) / _REFINE_MAX_POINTS))
    sel = np.arange(0, len(nodes.x), r)
    s = nodes.s[sel] - s_start
    if closed:
        s = np.mod(s, nodes.length)
    return nodes.x[sel], nodes.y[sel], s


class Fitter:
    """Refines a chain on the nodes and tries local changes of the element sequence.

    Moves (each refitted, kept when SSE / sigma^2 + ln(n) per parameter drops; an arc whose
    curvature lies between its neighbours' counts one parameter more, see `_staircase_arcs`): a
    circle whose curvature lies between its neighbours' becomes a clothoid (noise hides a short
    clothoid's slope from the segmentation); a circle curving more than both neighbours gets a
    clothoid at either end (a whole turn taken for one arc); a clothoid through zero curvature
    gets a line at the zero; two clothoids meeting at a curvature extremum get an arc between
    them; an element the refinement shrank to nothing goes."""

    def __init__(self, nodes: Nodes, closed: bool, s_start: float, turns: int, sigma_th: float, g2: bool,
                 floor_m: float):
        self.closed, self.turns, self.g2 = closed, turns, g2
        self.px, self.py, self.ps = _refine_points(nodes, closed, s_start)
        self.min_len = 0.25 * nodes.spacing
        self.k_max = 2.0 / nodes.spacing
        self.sigma = max(sigma_th * nodes.spacing / math.sqrt(7.0), floor_m)
        self.lam = math.log(len(self.px))

    def fit(self, start, specs, step: int = 1, scoring: bool = False):
        """Refined (start, specs, SSE [m^2], parameter count) on every step-th refinement point;
        scoring: a candidate move only, refined to a looser tolerance in one pass."""
        px, py, ps = self.px[::step], self.py[::step], self.ps[::step]
        kinds = [sp[0] for sp in specs]
        model, nvar = Model.make(kinds, self.closed, self.g2)
        p = refine(model, params(model, nvar, start, specs), px, py, ps, self.turns,
                   self.min_len, self.k_max, *((_SCORING_TOL, 1) if scoring else ()))
        start, specs = (float(p[0]), float(p[1]), float(p[2])), model.specs(p)
        _, d = foot_points(chained(start, specs), px, py, ps, self.closed, 4)
        return start, specs, float(np.sum(d * d)), len(p)

    def improve(self, start, specs):
        start, specs, sse, npar = self.fit(start, specs)
        step = max(1, math.ceil(len(self.px) / _MOVE_POINTS))  # moves are scored on fewer points
        n_small = len(self.px[::step])
        lam = math.log(n_small)
        for _ in range(4 * len(specs)):
            # The noise level from the current fit's residuals, so both sides share one scale.
            sigma2 = max(sse / max(len(self.px) - npar, 1), self.sigma ** 2)
            if step > 1:
                _, d = foot_points(chained(start, specs), self.px[::step], self.py[::step],
                                   self.ps[::step], self.closed, 4)
                sse_small = float(np.sum(d * d))
            else:
                sse_small = sse
            cost = sse_small / sigma2 + lam * (npar + self._staircase_arcs(specs))
            tiny = any(sp[1] <= 2.0 * self.min_len for sp in specs)
            best = None
            for new in self._moves(specs):  # the best move, not the first that helps
                st2, sp2, sse2, npar2 = self.fit(start, new, step, scoring=True)
                c2 = sse2 / sigma2 + lam * (npar2 + self._staircase_arcs(sp2))
                if (tiny or c2 < cost) and (best is None or c2 < best[0]):
                    best = (c2, (st2, sp2, sse2, npar2))
            if best is None:
                return start, specs
            start, specs, sse, npar = self.fit(*best[1][:2])
        return start, specs

    def _staircase_arcs(self, specs) -> int:
        """Arcs whose curvature lies strictly between their neighbours' (two curvature jumps the
        same way in a row). Each counts as one parameter more in the cost: a design puts a
        transition there, and rounding noise at some rotations of the survey frame fits a short
        arc beside a clothoid-less joint slightly better than the clothoid that is there."""
        n = len(specs)
        count = 0
        for i, (kind, _, k, _) in enumerate(specs):
            if kind != "circle" or n < 3 or (not self.closed and i in (0, n - 1)):
                continue
            kp, kn = specs[i - 1][3], specs[(i + 1) % n][2]
            count += min(kp, kn) < k < max(kp, kn)
        return count

    def _moves(self, specs):
        n = len(specs)
        closed = self.closed
        for i, (_kind, length, _k0, _k1) in enumerate(specs):  # drop a vanished element first
            if length <= 2.0 * self.min_len and n > 1:
                out = [list(sp) for sp in specs]
                j = i - 1 if i > 0 else 1
                out[j][1] += length
                del out[i]
                yield [tuple(sp) for sp in out]
                return
        for i, (kind, length, k0, k1) in enumerate(specs):
            has_prev, has_next = i > 0 or closed, i < n - 1 or closed
            prev, nxt = specs[i - 1], specs[(i + 1) % n]
            if kind == "circle" and has_prev and has_next and n > 2:
                kp, kn = prev[3], nxt[2]
                if min(kp, kn) < k0 < max(kp, kn):
                    out = list(specs)
                    out[i] = ("clothoid", length, kp, kn)
                    yield out
            if (kind == "circle" and has_prev and has_next and n > 2
                    and abs(k0) > max(abs(prev[3]), abs(nxt[2])) and prev[3] * k0 >= 0.0 <= nxt[2] * k0):
                # a turn taken for one arc: transitions at both ends, as a design has
                c = 0.25 * length
                out = list(specs)
                out[i: i + 1] = [("clothoid", c, prev[3], k0), (kind, length - 2.0 * c, k0, k0),
                                 ("clothoid", c, k0, nxt[2])]
                yield out
            if kind == "circle" and n > 1 and abs(k0) * length < _BENT_LINE_RAD:  # a line bent by the noise
                out = list(specs)
                out[i] = ("straight", length, 0.0, 0.0)
                yield out
            if i < n - 1 and nxt[0] == kind:  # one element split in two
                out = list(specs)
                total = length + nxt[1]
                k_mean = (k0 * length + nxt[2] * nxt[1]) / total
                out[i] = (kind, total, k0 if kind == "clothoid" else k_mean, nxt[3] if kind == "clothoid" else k_mean)
                del out[i + 1]
                yield out
            if kind == "clothoid" and n > 1:  # a short arc taken for a transition
                out = list(specs)
                out[i] = ("circle", length, 0.5 * (k0 + k1), 0.5 * (k0 + k1))
                yield out
            if kind == "clothoid" and k0 * k1 < 0.0:  # a reverse curve hiding a short line
                u0 = length * k0 / (k0 - k1)
                c = 0.1 * length
                u0 = min(max(u0, 2.0 * c), length - 2.0 * c)
                out = list(specs)
                out[i: i + 1] = [(kind, u0 - c, k0, 0.0), ("straight", 2.0 * c, 0.0, 0.0),
                                 (kind, length - u0 - c, 0.0, k1)]
                yield out
            if kind == "clothoid" and has_next and nxt[0] == "clothoid" and n > 1:
                if abs(k1) > max(abs(k0), abs(nxt[3])):
                    c = 0.25 * min(length, nxt[1])
                    out = list(specs)
                    out[i] = (kind, length - c, k0, k1)
                    out[(i + 1) % n] = (nxt[0], nxt[1] - c, nxt[2], nxt[3])
                    out.insert(i + 1, ("circle", 2.0 * c, k1, k1))
                    yield out

