"""Step 2 of the fit: heading against station cut into constant / linear / quadratic pieces
(straight / circle / clothoid) by dynamic programming, with a BIC-like penalty per element.
"""

from __future__ import annotations

import numpy as np

from ..alignment import AlignmentError
from .survey import MIN_SAMPLES

_DP_FULL_MAX = 800  # exact DP over all segment lengths up to this many heading samples
_DP_WINDOW = 400  # otherwise the longest segment the DP considers (longer ones are merged after)
_N_PARAMS = {"straight": 1, "circle": 2, "clothoid": 3}  # heading polynomial degree + 1


def _rcum(a: np.ndarray) -> np.ndarray:
    return np.cumsum(a[::-1])[::-1]


def _segment_costs(s: np.ndarray, th: np.ndarray, w: np.ndarray, lo: int, j: int):
    """Weighted SSE of constant, linear and quadratic fits of th over s[i..j] for every i in lo..j."""
    sp = s[lo:j + 1] - s[j]
    tp = th[lo:j + 1] - th[j]
    ww = w[lo:j + 1]
    S0, S1, S2, S3, S4 = (_rcum(ww * sp ** p) for p in (0, 1, 2, 3, 4))
    T0, T1, T2, Q = _rcum(ww * tp), _rcum(ww * sp * tp), _rcum(ww * sp * sp * tp), _rcum(ww * tp * tp)
    count = np.arange(j + 1 - lo, 0, -1)
    sse0 = Q - T0 * T0 / S0
    with np.errstate(divide="ignore", invalid="ignore"):
        det = S0 * S2 - S1 * S1
        a = (S2 * T0 - S1 * T1) / det
        b = (S0 * T1 - S1 * T0) / det
        sse1 = Q - a * T0 - b * T1
        A = np.stack([np.stack([S0, S1, S2], -1), np.stack([S1, S2, S3], -1), np.stack([S2, S3, S4], -1)], -2)
        rhs = np.stack([T0, T1, T2], -1)
        ok = count >= 3
        sse2 = np.full_like(Q, np.inf)
        if ok.any():
            coef = np.linalg.solve(A[ok], rhs[ok][..., None])[..., 0]
            sse2[ok] = Q[ok] - np.einsum("ij,ij->i", coef, rhs[ok])
    sse1 = np.where(count >= 2, sse1, np.inf)
    return np.maximum(sse0, 0.0), np.maximum(sse1, 0.0), np.maximum(sse2, 0.0)


def poly_fit(s, th, kind, w=None):
    """Heading polynomial of the kind's degree fitted to (s, th) with weights w (1 / sigma^2);
    returns (coefficients, weighted SSE, centre)."""
    c = 0.5 * (s[0] + s[-1])
    w = np.ones_like(s) if w is None else w
    coef = np.polyfit(s - c, th, _N_PARAMS[kind] - 1, w=np.sqrt(w))
    return coef, float(np.sum(w * (np.polyval(coef, s - c) - th) ** 2)), c


def best_kind(s, th, w, lam):
    best = None
    for kind in ("straight", "circle", "clothoid"):
        if len(s) < _N_PARAMS[kind]:
            continue
        _, sse, _ = poly_fit(s, th, kind, w)
        cost = sse + lam * (1 + _N_PARAMS[kind])
        if best is None or cost < best[1]:
            best = (kind, cost)
    return best


def segment(s: np.ndarray, th: np.ndarray, w: np.ndarray, lam: float) -> list[list]:
    """[[i0, i1 (exclusive), kind], ...] covering all samples, minimising weighted SSE + penalties."""
    m = len(s)
    window = m if m <= _DP_FULL_MAX else _DP_WINDOW
    kinds = ("straight", "circle", "clothoid")
    pen = np.array([lam * (1 + _N_PARAMS[k]) for k in kinds])
    F = np.full(m + 1, np.inf)
    F[0] = 0.0
    arg = np.zeros(m + 1, dtype=int)
    kind_at = np.zeros(m + 1, dtype=int)
    for j in range(MIN_SAMPLES - 1, m):
        lo = max(0, j - window + 1)
        hi = j - MIN_SAMPLES + 1  # last admissible start
        if hi < lo:
            continue
        sse = _segment_costs(s, th, w, lo, j)
        cost = np.stack(sse, -1)[: hi - lo + 1] + pen
        kbest = np.argmin(cost, axis=1)
        total = F[lo:hi + 1] + cost[np.arange(hi - lo + 1), kbest]
        i = int(np.argmin(total))
        F[j + 1], arg[j + 1], kind_at[j + 1] = total[i], lo + i, kbest[i]
    if not np.isfinite(F[m]):
        raise AlignmentError("the points could not be segmented (too few points)")
    segs = []
    j = m
    while j > 0:
        i = arg[j]
        segs.append([i, j, kinds[kind_at[j]]])
        j = i
    segs.reverse()
    return _merge(s, th, w, segs, lam)


def _merge(s, th, w, segs, lam):
    """Join neighbours whose union is cheaper than the two (the windowed DP splits long elements)."""
    changed = True
    while changed and len(segs) > 1:
        changed = False
        for n in range(len(segs) - 1):
            (i0, i1, _), (_, i2, _) = segs[n], segs[n + 1]
            ca = best_kind(s[i0:i1], th[i0:i1], w[i0:i1], lam)[1]
            cb = best_kind(s[i1:i2], th[i1:i2], w[i1:i2], lam)[1]
            kind, cu = best_kind(s[i0:i2], th[i0:i2], w[i0:i2], lam)
            if cu <= ca + cb:
                segs[n: n + 2] = [[i0, i2, kind]]
                changed = True
                break
    return segs

