"""Step 3 of the fit: all lengths and curvatures of an element sequence refined jointly by least
squares on the perpendicular distances of the nodes; closed chains then closed exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from ..alignment import foot_points
from ..pieces import chained
from .segmentation import poly_fit
from .survey import Nodes

_FD_STEP = math.sqrt(np.finfo(float).eps)  # relative forward-difference step of the Jacobian


@dataclass(frozen=True)
class Model:
    """How a parameter vector maps to specs: [x0, y0, th0, lengths..., circle k..., joint k...]."""

    kinds: tuple[str, ...]
    closed: bool
    g2: bool
    k_index: tuple  # per element: (index of k0, index of k1) into the curvature part, or None = 0

    @staticmethod
    def make(kinds, closed: bool, g2: bool) -> Model:
        n = len(kinds)
        nvar = 0
        own = {}
        for i, kind in enumerate(kinds):  # one variable per circle
            if kind == "circle":
                own[i] = nvar
                nvar += 1
        k_index = []
        joints: dict[int, int] = {}  # joint j (between element j-1 and j) -> variable

        def joint(j: int) -> int | None:
            nonlocal nvar
            if closed:
                j %= n
            neighbour = []
            if 0 < j or closed:
                neighbour.append((j - 1) % n)
            if j < n or closed:
                neighbour.append(j % n)
            for e in neighbour:
                if kinds[e] == "straight":
                    return None
                if kinds[e] == "circle":
                    return own[e]
            if j not in joints:
                joints[j] = nvar
                nvar += 1
            return joints[j]

        for i, kind in enumerate(kinds):
            if kind == "straight":
                k_index.append((None, None))
            elif kind == "circle":
                k_index.append((own[i], own[i]))
            elif g2:
                k_index.append((joint(i), joint(i + 1)))
            else:
                k_index.append((nvar, nvar + 1))
                nvar += 2
        return Model(tuple(kinds), closed, g2, tuple(k_index)), nvar

    def specs(self, p):
        n = len(self.kinds)
        lengths = p[3:3 + n]
        kv = p[3 + n:]
        out = []
        for kind, length, (a, b) in zip(self.kinds, lengths, self.k_index):
            k0 = 0.0 if a is None else float(kv[a])
            k1 = 0.0 if b is None else float(kv[b])
            out.append((kind, float(length), k0, k1))
        return tuple(out)


def initial(nodes: Nodes, segs, kinds, model: Model, nvar: int, s_start: float, th_ext, s_ext):
    """Parameter vector from the segmentation: boundaries, heading fits, node positions."""
    bounds = [0.5 * (s_ext[i0 - 1] + s_ext[i0]) if i0 > 0 else 0.0 for i0, _, _ in segs]
    bounds[0] = s_start
    if model.closed:
        lengths = np.diff(np.append(bounds, bounds[0] + nodes.length))
    else:
        lengths = np.diff(np.append(bounds, nodes.s[-1]))
    fits = [poly_fit(s_ext[i0:i1], th_ext[i0:i1], kind) for i0, i1, kind in segs]

    def slope(i, at):
        coef, _, c = fits[i]
        return float(np.polyval(np.polyder(coef), at - c)) if len(coef) > 1 else 0.0

    kv = np.zeros(nvar)
    for i, (kind, (a, b)) in enumerate(zip(kinds, model.k_index)):
        if a is not None:
            kv[a] = slope(i, bounds[i]) if kind == "clothoid" else slope(i, bounds[i] + 0.5 * lengths[i])
        if b is not None and kind == "clothoid":
            kv[b] = slope(i, bounds[i] + lengths[i])
    for i, (kind, (a, _)) in enumerate(zip(kinds, model.k_index)):  # circles win over clothoid ends
        if kind == "circle":
            kv[a] = slope(i, bounds[i] + 0.5 * lengths[i])
    coef, _, c = fits[0]
    th0 = float(np.polyval(coef, bounds[0] - c))
    sp = np.mod(s_start, nodes.length) if model.closed else 0.0
    xs = np.interp(sp, np.append(nodes.s, nodes.length), np.append(nodes.x, nodes.x[0]))
    ys = np.interp(sp, np.append(nodes.s, nodes.length), np.append(nodes.y, nodes.y[0]))
    return np.concatenate([[xs, ys, th0], np.maximum(lengths, 1e-3), kv])


def params(model: Model, nvar: int, start, specs) -> np.ndarray:
    """The parameter vector of `model` that reproduces start and specs (as far as they agree)."""
    kv = np.zeros(nvar)
    for (kind, _, k0, k1), (a, b) in zip(specs, model.k_index):
        if kind == "clothoid":
            if a is not None:
                kv[a] = k0
            if b is not None:
                kv[b] = k1
    for (kind, _, k0, _), (a, _) in zip(specs, model.k_index):
        if kind == "circle":
            kv[a] = k0
    return np.concatenate([np.asarray(start, float), [sp[1] for sp in specs], kv])


def refine(model: Model, p0, px, py, ps, turns: int, min_len: float, k_max: float,
           tol: float = 1e-10, passes: int = 3):
    """Lengths and curvatures by least squares on the perpendicular distances, `passes` times
    with the stations refreshed between; closed chains then closed exactly."""
    n = len(model.kinds)
    lower = np.full(len(p0), -np.inf)
    lower[3:3 + n] = min_len
    upper = np.full(len(p0), np.inf)
    lower[3 + n:], upper[3 + n:] = -k_max, k_max
    p0 = np.clip(p0, lower + 1e-12, upper - 1e-12)
    w_close = math.sqrt(len(px))  # closure as heavy as all the data; _close makes it exact
    ps = ps.copy()

    def with_gap(geo, p, d):
        if not model.closed:
            return d
        ex, ey, eth, _ = geo.end_pose
        gap = np.array([ex - p[0], ey - p[1], eth - p[2] - 2.0 * math.pi * turns])
        return np.concatenate([d, w_close * gap])

    def residual(p):
        geo = chained(p[:3], model.specs(p))
        _, d = foot_points(geo, px, py, ps, model.closed, 3)
        return with_gap(geo, p, d)

    def jacobian(p):
        """Forward differences at the feet held fixed: a foot point is where the distance is
        stationary along the path, so moving it changes the distance only to second order and one
        evaluation per parameter replaces the Newton projection."""
        geo = chained(p[:3], model.specs(p))
        s, d = foot_points(geo, px, py, ps, model.closed, 3)
        base = with_gap(geo, p, d)
        if model.closed:
            s = np.mod(s, geo.length)
        jac = np.empty((len(base), len(p)))
        for j in range(len(p)):
            h = _FD_STEP * max(1.0, abs(p[j]))
            if p[j] + h > upper[j]:
                h = -h
            q = p.copy()
            q[j] += h
            t = chained(q[:3], model.specs(q))
            cx, cy, th, _ = t.eval(s)
            dq = (py - cy) * np.cos(th) - (px - cx) * np.sin(th)
            jac[:, j] = (with_gap(t, q, dq) - base) / h
        return jac

    p = p0
    for _ in range(passes):  # refresh the stations the Newton projection starts from
        sol = least_squares(residual, p, jac=jacobian, bounds=(lower, upper), x_scale="jac",
                            xtol=tol, ftol=tol, gtol=tol, max_nfev=50 * len(p))
        step = np.max(np.abs(sol.x - p))
        p = sol.x
        geo = chained(p[:3], model.specs(p))
        ps, _ = foot_points(geo, px, py, ps, model.closed, 4)
        if step < 1e-9:
            break
    return _close(model, p, turns) if model.closed else p


def _close(model: Model, p, turns: int):
    """Minimum-norm change of lengths and curvatures that closes the chain exactly (Gauss-Newton)."""
    q = p[3:].copy()

    def gap(q):
        end = chained((0.0, 0.0, 0.0), model.specs(np.concatenate([[0.0, 0.0, 0.0], q]))).end_pose
        return np.array([end[0], end[1], end[2] - 2.0 * math.pi * turns])

    for _ in range(8):
        g = gap(q)
        if np.max(np.abs(g)) < 1e-13:
            break
        J = np.empty((3, len(q)))
        for i in range(len(q)):
            h = 1e-7 * max(1.0, abs(q[i]))
            dq = q.copy()
            dq[i] += h
            J[:, i] = (gap(dq) - g) / h
        q = q - np.linalg.lstsq(J, g, rcond=None)[0]
    return np.concatenate([p[:3], q])

