"""Lines, clothoids and circular arcs: the one evaluator of design elements. The built-in shapes,
the alignments fitted to point files and the LandXML alignments are all chains of pieces
(`chain`, `chained`), and a `PieceGeometry` is such a chain as a trajectory's `Geometry`.

Lines and arcs are evaluated in closed form, clothoids by 24-point Gauss-Legendre quadrature of
the heading from their start (from anchors along a clothoid that turns a lot). A chain is built
and evaluated for all its pieces at once (a fit builds thousands of chains), with the numbers of
evaluating each piece on its own stations.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .geometry import GL_T, GL_W, KAPPA_ZERO_1PM, TrajectoryError

# An arc flatter than this is evaluated through its chord (2 sin(k u / 2) / k): the difference of
# sines over k loses eps / k [m] to cancellation (1e-14 m at R = 100 m, 1e-4 m at R = 1e12 m).
_CHORD_FORM_BELOW_1PM = 1e-2
# 24-point Gauss-Legendre from a clothoid's start stays within 4e-15 m of Fresnel's integrals
# while it turns up to 20 rad (2e-10 m at 30 rad, 0.3 mm at 50); a clothoid whose bound
# max |kappa| * length reaches this is integrated from anchors this far apart instead.
_GL_SPAN_RAD = 8.0
_GL_CHUNK = 200_000  # stations per quadrature (bounds the (n, 24) temporaries to 40 MB)
_LINE, _CHORD, _ARC, _SPIRAL, _LONG_SPIRAL = range(5)  # how a piece is evaluated


@dataclass(frozen=True)
class Piece:
    """Straight, clothoid or circle: kappa(u) = k0 + dk u for u in [0, length], from station s0
    at (x0, y0) [m] with heading th0 [rad]."""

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


def _trig(length: np.ndarray, th0: np.ndarray, k0: np.ndarray, dk: np.ndarray):
    """How each piece is evaluated (_LINE, _CHORD, _ARC, _SPIRAL or _LONG_SPIRAL), and cos and
    sin of its start heading (math's, as the piece alone has them)."""
    forms = []
    for L, k, d in zip(length.tolist(), k0.tolist(), dk.tolist()):
        if d != 0.0:
            forms.append(_SPIRAL if max(abs(k), abs(k + d * L)) * L < _GL_SPAN_RAD else _LONG_SPIRAL)
        elif abs(k) < KAPPA_ZERO_1PM:
            forms.append(_LINE)
        else:
            forms.append(_CHORD if abs(k) < _CHORD_FORM_BELOW_1PM else _ARC)
    th = th0.tolist()
    return np.array(forms), np.array([math.cos(t) for t in th]), np.array([math.sin(t) for t in th])


def _gl_offsets(th0: np.ndarray, k0: np.ndarray, dk: np.ndarray, u: np.ndarray, cuts=()):
    """int_0^u (cos, sin)(th0 + v (k0 + dk v / 2)) dv [m] by 24-point Gauss-Legendre, for 1-D
    arrays alike; one matrix product for the rows between two cuts (the rows of one piece: a
    product's last bit depends on the rows it is computed with)."""
    if len(u) > _GL_CHUNK:  # a long survey: bounded temporaries
        ends = sorted({*cuts, *range(_GL_CHUNK, len(u), _GL_CHUNK)})
        parts = [_gl_offsets(th0[a:b], k0[a:b], dk[a:b], u[a:b])
                 for a, b in zip([0, *ends], [*ends, len(u)])]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
    v = u[:, None] * GL_T
    ph = th0[:, None] + v * (k0[:, None] + 0.5 * dk[:, None] * v)
    c, s = np.cos(ph), np.sin(ph)
    wx, wy = np.empty_like(u), np.empty_like(u)
    for a, b in zip([0, *cuts], [*cuts, len(u)]):
        wx[a:b], wy[a:b] = c[a:b] @ GL_W, s[a:b] @ GL_W
    return u * wx, u * wy


def _long_spiral_offsets(th0: float, k0: float, dk: float, length: float, u: np.ndarray):
    """x, y [m] of a clothoid that turns a lot at local arc lengths u (1-D), relative to its
    start: from the nearest anchor below, the anchors at most _GL_SPAN_RAD apart in heading."""
    turn = max(abs(k0), abs(k0 + dk * length)) * length
    n = math.ceil(turn / _GL_SPAN_RAD)
    ua = np.arange(n) * (length / n)
    tha, ka, dka = th0 + ua * (k0 + 0.5 * dk * ua), k0 + dk * ua, np.full(n, dk)
    sx, sy = _gl_offsets(tha, ka, dka, np.diff(np.append(ua, length)), range(1, n))
    xa, ya = np.concatenate([[0.0], np.cumsum(sx)]), np.concatenate([[0.0], np.cumsum(sy)])
    j = np.clip(np.searchsorted(ua, u, side="right") - 1, 0, n - 1)
    order = np.argsort(j, kind="stable")
    dx, dy = np.empty_like(u), np.empty_like(u)
    dx[order], dy[order] = _gl_offsets(tha[j[order]], ka[j[order]], dka[j[order]], (u - ua[j])[order],
                                       np.flatnonzero(np.diff(j[order])) + 1)
    return xa[j] + dx, ya[j] + dy


def _offsets(form, th0, k0, dk, cos0, sin0, length, j, u, th, single: bool = False):
    """x, y [m] at local arc lengths u relative to the start of piece j[i] (arrays per station),
    for pieces with the given per-piece arrays; th: the headings at u. single: each station on
    its own (a chain's piece ends, each as the piece alone gives it)."""
    dx, dy = np.empty_like(u), np.empty_like(u)
    f = form[j]
    count = np.bincount(f, minlength=_LONG_SPIRAL + 1).tolist()
    if count[_LINE]:
        i = np.flatnonzero(f == _LINE)
        ji, ui = j[i], u[i]
        dx[i], dy[i] = ui * cos0[ji], ui * sin0[ji]
    if count[_CHORD]:
        i = np.flatnonzero(f == _CHORD)
        kk = k0[j[i]]
        half = 0.5 * kk * u[i]
        chord = 2.0 * np.sin(half) / kk
        dx[i], dy[i] = chord * np.cos(th0[j[i]] + half), chord * np.sin(th0[j[i]] + half)
    if count[_ARC]:
        i = np.flatnonzero(f == _ARC)
        ji, kk, ti = j[i], k0[j[i]], th[i]
        dx[i], dy[i] = (np.sin(ti) - sin0[ji]) / kk, -(np.cos(ti) - cos0[ji]) / kk
    if count[_SPIRAL]:  # the stations of each piece together, in the order given
        i = np.flatnonzero(f == _SPIRAL)
        i = i[np.argsort(j[i], kind="stable")]
        ji = j[i]
        cuts = range(1, len(i)) if single else np.flatnonzero(ji[1:] != ji[:-1]) + 1
        dx[i], dy[i] = _gl_offsets(th0[ji], k0[ji], dk[ji], u[i], cuts)
    if count[_LONG_SPIRAL]:
        for p in np.unique(j[f == _LONG_SPIRAL]).tolist():
            m = j == p
            dx[m], dy[m] = _long_spiral_offsets(th0[p], k0[p], dk[p], length[p], u[m])
    return dx, dy


class PieceGeometry:
    """A `Geometry` made of consecutive pieces; the labels are the pieces' kinds."""

    def __init__(self, pieces: list[Piece]) -> None:
        self._set([p.kind for p in pieces], *(np.array([getattr(p, f) for p in pieces], dtype=float)
                                              for f in ("s0", "length", "x0", "y0", "th0", "k0", "dk")))

    @classmethod
    def _of(cls, kinds, s0, length, x0, y0, th0, k0, dk, end_pose=None, trig=None) -> PieceGeometry:
        geo = cls.__new__(cls)
        geo._set(kinds, s0, length, x0, y0, th0, k0, dk, end_pose, trig)
        return geo

    def _set(self, kinds, s0, length, x0, y0, th0, k0, dk, end_pose=None, trig=None) -> None:
        """end_pose: at the end of the last piece when known; trig: (form, cos th0, sin th0)."""
        self.kinds = list(kinds)
        self._s0, self._len, self._x0, self._y0, self._th0, self._k0, self._dk = s0, length, x0, y0, th0, k0, dk
        self._form, self._cos0, self._sin0 = trig or _trig(length, th0, k0, dk)
        self._starts = s0.tolist()
        self.length = self._starts[-1] + float(length[-1])
        if end_pose is None:
            x, y, th, k = self._eval_local(np.array([len(s0) - 1]), length[-1:])
            end_pose = (float(x[0]), float(y[0]), float(th[0]), float(k[0]))
        self.end_pose = end_pose
        self._hint = self._span(0)

    @cached_property
    def pieces(self) -> list[Piece]:
        return [Piece(kind, *vals) for kind, *vals in zip(self.kinds, *(a.tolist() for a in (
            self._s0, self._len, self._x0, self._y0, self._th0, self._k0, self._dk)))]

    def _span(self, i: int) -> tuple[float, float, float, float, float, str]:
        """The stations piece i answers for (those `_index` maps to i), its start station,
        curvature there and curvature rate, and its kind."""
        starts = self._starts
        lo = starts[i] if i > 0 else -math.inf
        hi = starts[i + 1] if i + 1 < len(starts) else math.inf
        return lo, hi, starts[i], float(self._k0[i]), float(self._dk[i]), self.kinds[i]

    def _index(self, s: float) -> int:
        return max(0, min(len(self._starts) - 1, bisect.bisect_right(self._starts, s) - 1))

    def _indices(self, s: np.ndarray) -> np.ndarray:
        """The piece of each station: the last starting at or before it (the first before the
        start, the last after the end)."""
        return np.searchsorted(self._s0[1:], s, side="right")

    def _eval_local(self, j: np.ndarray, u: np.ndarray):
        """x, y, heading, curvature at local arc lengths u of the pieces j (arrays alike)."""
        th = self._th0[j] + u * (self._k0[j] + 0.5 * self._dk[j] * u)
        k = self._k0[j] + self._dk[j] * u
        dx, dy = _offsets(self._form, self._th0, self._k0, self._dk, self._cos0, self._sin0, self._len,
                          j, u, th)
        return self._x0[j] + dx, self._y0[j] + dy, th, k

    def eval(self, s: np.ndarray):
        s = np.asarray(s, dtype=float)
        flat = s.ravel()
        j = self._indices(flat)
        return tuple(a.reshape(s.shape) for a in self._eval_local(j, flat - self._s0[j]))

    def dkappa(self, s: np.ndarray) -> np.ndarray:
        return self._dk[self._indices(s)]

    def labels(self, s: np.ndarray) -> np.ndarray:
        return np.array(self.kinds, dtype=object)[self._indices(s)]

    def kappa_label(self, s: float) -> tuple[float, str]:
        # a moving vehicle asks about the piece it asked about last: check that first
        lo, hi, s0, k0, dk, kind = self._hint
        if not lo <= s < hi:
            self._hint = lo, hi, s0, k0, dk, kind = self._span(self._index(s))
        return k0 + dk * (s - s0), kind

    def segment_table(self) -> list[dict]:
        return [{"kind": piece.kind, "start_m": piece.s0, "length_m": piece.length,
                 "kappa_start": piece.k0, "kappa_end": piece.k1} for piece in self.pieces]

    def max_abs_kappa(self) -> float:
        return max(max(abs(piece.k0), abs(piece.k1)) for piece in self.pieces)

    def translated(self, de_m: float, dn_m: float) -> PieceGeometry:
        return PieceGeometry._of(self.kinds, self._s0, self._len, self._x0 + de_m, self._y0 + dn_m,
                                 self._th0, self._k0, self._dk)


def chained(start: tuple[float, float, float], specs) -> PieceGeometry:
    """Pieces joined end to start from `start` = (x, y, heading) [m, m, rad]; specs are
    (kind, length_m, k0_1pm, k1_1pm) with kind straight, clothoid or circle (a straight's
    curvatures and a circle's k1 are not read)."""
    kinds, lengths, k0s, dks = [], [], [], []
    for kind, length, k0, k1 in specs:
        length, k0, k1 = float(length), float(k0), float(k1)
        if length <= 0.0:
            raise TrajectoryError(f"piece {kind} has non-positive length {length} m")
        if kind == "straight":
            k0 = 0.0
        kinds.append(kind)
        lengths.append(length)
        k0s.append(k0)
        dks.append((k1 - k0) / length if kind == "clothoid" else 0.0)
    if not kinds:
        raise TrajectoryError("a chain needs at least one piece")
    x, y, th = (float(v) for v in start)
    L, k0, dk = np.array(lengths), np.array(k0s), np.array(dks)
    # Each piece starts where the one before ends: the same sums, one piece after the other, as
    # evaluating each piece at its length and starting the next there.
    th_all = np.cumsum(np.concatenate([[th], L * (k0 + 0.5 * dk * L)]))
    th0 = th_all[:-1]
    form, cos0, sin0 = trig = _trig(L, th0, k0, dk)
    dx, dy = _offsets(form, th0, k0, dk, cos0, sin0, L, np.arange(len(L)), L, th_all[1:], single=True)
    x_all = np.cumsum(np.concatenate([[x], dx]))
    y_all = np.cumsum(np.concatenate([[y], dy]))
    s0 = np.cumsum(np.concatenate([[0.0], L]))[:-1]
    end_pose = (float(x_all[-1]), float(y_all[-1]), float(th_all[-1]), float(k0[-1] + dk[-1] * L[-1]))
    return PieceGeometry._of(kinds, s0, L, x_all[:-1], y_all[:-1], th0, k0, dk, end_pose, trig)


def chain(start: tuple[float, float, float], specs) -> list[Piece]:
    """The pieces of `chained(start, specs)`."""
    return chained(start, specs).pieces
