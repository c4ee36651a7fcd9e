"""Geometry from analytic pieces (the built-in shapes): straights, clothoids and circular arcs
joined end to start, evaluated in closed form (Gauss-Legendre quadrature for the clothoids).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, replace

import numpy as np

from .geometry import GL_T, GL_W, KAPPA_ZERO_1PM, TrajectoryError


@dataclass(frozen=True)
class Piece:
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
        if self.dk == 0.0 and abs(self.k0) < KAPPA_ZERO_1PM:
            x = self.x0 + u * math.cos(self.th0)
            y = self.y0 + u * math.sin(self.th0)
        elif self.dk == 0.0:
            x = self.x0 + (np.sin(th) - math.sin(self.th0)) / self.k0
            y = self.y0 - (np.cos(th) - math.cos(self.th0)) / self.k0
        else:
            # x = x0 + int_0^u cos(theta(v)) dv by 24-point Gauss-Legendre: exact to 1e-15 m for
            # the heading changes of a clothoid (< 2 rad); cross-checked against Fresnel in the tests.
            v = u[..., None] * GL_T
            ph = self.th0 + v * (self.k0 + 0.5 * self.dk * v)
            x = self.x0 + u * (np.cos(ph) @ GL_W)
            y = self.y0 + u * (np.sin(ph) @ GL_W)
        return x, y, th, k

    def end(self) -> tuple[float, float, float, float]:
        x, y, th, k = self.eval(np.array([self.length]))
        return float(x[0]), float(y[0]), float(th[0]), float(k[0])


def chain(start: tuple[float, float, float], specs) -> list[Piece]:
    """Pieces joined end to start from `start` = (x, y, heading); specs are (kind, length, k0, k1)."""
    x, y, th = start
    s = 0.0
    pieces = []
    for kind, length, k0, k1 in specs:
        length, k0, k1 = float(length), float(k0), float(k1)
        if length <= 0.0:
            raise TrajectoryError(f"piece {kind} has non-positive length {length} m")
        dk = 0.0 if kind != "clothoid" else (k1 - k0) / length
        piece = Piece(kind, s, length, x, y, th, k0, dk)
        pieces.append(piece)
        x, y, th, _ = piece.end()
        s += length
    return pieces


class PieceGeometry:
    """A `Geometry` made of consecutive pieces; the labels are the pieces' kinds."""

    def __init__(self, pieces: list[Piece]) -> None:
        self.pieces = pieces
        self.length = pieces[-1].s0 + pieces[-1].length
        self._starts = [piece.s0 for piece in pieces]
        self.end_pose = pieces[-1].end()
        self._hint = self._span(0)

    def _span(self, i: int) -> tuple[float, float, Piece]:
        """The stations piece i answers for (those `_index` maps to i) and the piece itself."""
        starts = self._starts
        lo = starts[i] if i > 0 else -math.inf
        hi = starts[i + 1] if i + 1 < len(starts) else math.inf
        return lo, hi, self.pieces[i]

    def _index(self, s: float) -> int:
        return max(0, min(len(self.pieces) - 1, bisect.bisect_right(self._starts, s) - 1))

    def _indices(self, s: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self._starts, s, side="right") - 1, 0, len(self.pieces) - 1)

    def eval(self, s: np.ndarray):
        s = np.asarray(s, dtype=float)
        idx = self._indices(s)
        x = np.empty_like(s)
        y = np.empty_like(s)
        th = np.empty_like(s)
        k = np.empty_like(s)
        for i in np.unique(idx):
            m = idx == i
            piece = self.pieces[i]
            x[m], y[m], th[m], k[m] = piece.eval(s[m] - piece.s0)
        return x, y, th, k

    def dkappa(self, s: np.ndarray) -> np.ndarray:
        return np.array([piece.dk for piece in self.pieces])[self._indices(s)]

    def labels(self, s: np.ndarray) -> np.ndarray:
        return np.array([piece.kind for piece in self.pieces], dtype=object)[self._indices(s)]

    def kappa_label(self, s: float) -> tuple[float, str]:
        # a moving vehicle asks about the piece it asked about last: check that first
        lo, hi, piece = self._hint
        if not lo <= s < hi:
            self._hint = lo, hi, piece = self._span(self._index(s))
        return piece.k0 + piece.dk * (s - piece.s0), piece.kind

    def segment_table(self) -> list[dict]:
        return [{"kind": piece.kind, "start_m": piece.s0, "length_m": piece.length,
                 "kappa_start": piece.k0, "kappa_end": piece.k1} for piece in self.pieces]

    def max_abs_kappa(self) -> float:
        return max(max(abs(piece.k0), abs(piece.k1)) for piece in self.pieces)

    def translated(self, de_m: float, dn_m: float) -> PieceGeometry:
        return PieceGeometry([replace(piece, x0=piece.x0 + de_m, y0=piece.y0 + dn_m)
                              for piece in self.pieces])
