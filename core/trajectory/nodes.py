"""Geometry through given points (point files): a quintic Hermite curve in the station that
matches position, heading and curvature at each point.
"""

from __future__ import annotations

import math

import numpy as np

from ..numeric import wrap_pi

NODE_TOL_M = 5e-9  # a station this close to a file point is that point (the CSV has 9 decimals)


class NodeGeometry:
    """A `Geometry`: a quintic Hermite curve in the station s through nodes with pose and curvature.

    Between nodes i and i+1 each coordinate is the quintic that matches position, first derivative
    (cos th, sin th) and second derivative kappa (-sin th, cos th) at both ends, so heading and
    curvature are continuous and exactly the given values at the nodes. The labels are the nodes'
    labels, each holding from its node to the next (`interval_labels`), except where a clothoid
    starts or ends between two nodes.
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
        self.interval_labels = _interval_labels(self.node_labels, K)

    def _coeffs(self, pos, vel, acc):
        """Quintic coefficients per interval in t = (s - s_i) / h_i, from the end values of a
        coordinate and its first and second derivatives in s."""
        h = self._h
        p0, p1 = pos[:-1], pos[1:]
        v0, v1, a0, a1 = vel[:-1] * h, vel[1:] * h, acc[:-1] * h * h, acc[1:] * h * h
        dp = p1 - p0
        return np.stack([p0, v0, a0 / 2.0,
                         10.0 * dp - 6.0 * v0 - 4.0 * v1 - (3.0 * a0 - a1) / 2.0,
                         -15.0 * dp + 8.0 * v0 + 7.0 * v1 + (3.0 * a0 - 2.0 * a1) / 2.0,
                         6.0 * dp - 3.0 * (v0 + v1) - (a0 - a1) / 2.0], axis=1)

    def eval(self, s: np.ndarray):
        s = np.asarray(s, dtype=float)
        jn = np.clip(np.searchsorted(self._S, s + NODE_TOL_M, side="right") - 1, 0, len(self._S) - 1)
        j = np.minimum(jn, len(self._h) - 1)  # interval
        t = (s - self._S[j]) / self._h[j]

        def horner(C):
            c = C[j]
            value = c[:, 0] + t * (c[:, 1] + t * (c[:, 2] + t * (c[:, 3] + t * (c[:, 4] + t * c[:, 5]))))
            d1 = c[:, 1] + t * (2.0 * c[:, 2] + t * (3.0 * c[:, 3] + t * (4.0 * c[:, 4] + t * 5.0 * c[:, 5])))
            d2 = 2.0 * c[:, 2] + t * (6.0 * c[:, 3] + t * (12.0 * c[:, 4] + t * 20.0 * c[:, 5]))
            return value, d1, d2

        x, xd, xdd = horner(self._cx)
        y, yd, ydd = horner(self._cy)
        th0 = self._TH[j]
        th = th0 + wrap_pi(np.arctan2(yd, xd) - th0)
        k = (xd * ydd - yd * xdd) / np.power(xd * xd + yd * yd, 1.5)
        # On a point the file's own values, bit for bit (the export round trip relies on it).
        node = (np.abs(s - self._S[jn]) <= NODE_TOL_M) & (jn < len(self.s))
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
        i = np.searchsorted(self.s, np.asarray(s, float) + NODE_TOL_M, side="right") - 1
        return np.clip(i, 0, len(self.s) - 1)

    def labels(self, s: np.ndarray) -> np.ndarray:
        """On a point its own label (the file's, as read), between points the interval's."""
        s = np.asarray(s, float)
        i = self._label_index(s)
        on_node = np.abs(s - self.s[i]) <= NODE_TOL_M
        return np.where(on_node, np.array(self.node_labels, dtype=object)[i],
                        np.array(self.interval_labels, dtype=object)[i])

    def kappa_label(self, s: float) -> tuple[float, str]:
        k = float(self.eval(np.array([s]))[3][0])
        return k, str(self.labels(np.array([s]))[0])

    def segment_table(self) -> list[dict]:
        labels = self.interval_labels
        rows = []
        starts = [0] + [i for i in range(1, len(self.s)) if labels[i] != labels[i - 1]]
        for r, i in enumerate(starts):
            s0 = float(self.s[i])
            s1 = float(self.s[starts[r + 1]]) if r + 1 < len(starts) else self.length
            k_end = float(self.eval(np.array([min(s1, self.length)]))[3][0])
            rows.append({"kind": labels[i], "start_m": s0, "length_m": s1 - s0,
                         "kappa_start": float(self.k[i]), "kappa_end": k_end})
        return rows

    def max_abs_kappa(self) -> float:
        return float(np.max(np.abs(self.k)))

    def translated(self, de_m: float, dn_m: float) -> NodeGeometry:
        return NodeGeometry(self.s, self.x + de_m, self.y + dn_m, self.th, self.k, self.node_labels,
                            self.closed, self.length)


KAPPA_CHANGE_TOL_1PM = 1e-9  # equal curvatures at two nodes (the export writes 9 decimals)


def _interval_labels(node_labels: list[str], k_ends: np.ndarray) -> list[str]:
    """The label of each interval from node i to the next: the node's, except where it and the
    next node's differ, one of them a clothoid, and the curvature changes between them. Then a
    clothoid starts or ends inside the interval (a file's labels are its points' segments, and a
    straight or arc ends between two points), and the interval is the clothoid's: a straight or
    an arc never ends at another curvature than it started with. `k_ends`: the curvature at each
    interval's ends (one more value than intervals; a closed path's last is the first node's)."""
    out = list(node_labels)
    n_next = len(k_ends) - 1  # intervals with a node after them
    for i in range(min(len(out), n_next)):
        here, after = node_labels[i], node_labels[(i + 1) % len(node_labels)]
        if (here != after and "clothoid" in (here, after)
                and abs(float(k_ends[i + 1]) - float(k_ends[i])) > KAPPA_CHANGE_TOL_1PM):
            out[i] = "clothoid"
    return out
