"""`fit_alignment`: the line / clothoid / arc alignment through surveyed points, in four steps:

1. decimate the points to nodes a few centimetres apart (bin means), take chord headings
   (`survey`);
2. segment heading-vs-station into constant / linear / quadratic pieces (straight / circle /
   clothoid) by dynamic programming with a BIC-like penalty per element, the noise level
   estimated from the data (`segmentation`);
3. refine all lengths and curvatures jointly with `scipy.optimize.least_squares` on the nodes'
   perpendicular distances (closed paths: end pose = start pose + 2 pi turns, polished to exact;
   `refinement`), trying local changes of the element sequence (`search`);
4. compute the perpendicular distance of every input point, vectorised.
"""

from __future__ import annotations

import math

import numpy as np

from ...numeric import wrap_pi
from ..alignment import Alignment, AlignmentError, foot_points
from ..pieces import chained
from .refinement import Model, initial
from .search import Fitter
from .segmentation import best_kind, segment
from .survey import MIN_SAMPLES, make_nodes, noise_floor_m, noise_rad, refuse_spikes

MIN_POINTS = 2 * MIN_SAMPLES + 2  # fewer points than this cannot be fitted with elements


def _trim(start, specs, s_a: float, s_b: float):
    """The chain restricted to stations [s_a, s_b] (extends the end elements when outside)."""
    geo = chained(start, specs)
    x, y, th, _ = geo.eval(np.array([s_a]))
    specs = [list(sp) for sp in specs]
    slope = [(sp[3] - sp[2]) / sp[1] if sp[0] == "clothoid" else 0.0 for sp in specs]
    first, last = specs[0], specs[-1]
    first[2] += slope[0] * s_a
    first[1] -= s_a
    last[1] += s_b - geo.length
    if last[0] == "clothoid":
        last[3] = last[2] + slope[-1] * last[1]
    if first[0] == "clothoid" and len(specs) > 1:
        first[3] = first[2] + slope[0] * first[1]
    if min(sp[1] for sp in specs) <= 0.0:
        raise AlignmentError("the first or last element lies outside the points")
    return (float(x[0]), float(y[0]), float(th[0])), tuple(tuple(sp) for sp in specs)


def fit_alignment(e_m, n_m, *, closed: bool | None = None, max_residual_m: float = 0.005,
                  node_spacing_m: float | None = None, penalty: float = 1.0,
                  g2_transitions: bool = True) -> Alignment:
    """The line / clothoid / arc alignment through surveyed points given in order along the path.

    e_m, n_m: coordinates [m] (projected values are fine: the first point becomes the origin).
    closed: None decides from the gap between the last and the first point (<= 1.5 median spacings;
    a repeated first point is dropped). max_residual_m: the farthest point may be this far from the
    alignment, else AlignmentError names that point. node_spacing_m: bin size for the segmentation
    (default 2 cm, coarser on long paths). penalty: scales the per-element penalty (higher, fewer
    elements). g2_transitions: a clothoid's end curvatures are its neighbours' (0 next to a line),
    as in a road design; False leaves them free.
    Returns an Alignment (closed ones start at an element joint; `offsets` locates points on it).
    """
    e = np.asarray(e_m, dtype=float).ravel()
    n = np.asarray(n_m, dtype=float).ravel()
    if e.shape != n.shape:
        raise AlignmentError(f"{len(e)} eastings but {len(n)} northings")
    if len(e) < MIN_POINTS:
        raise AlignmentError(f"{len(e)} points are too few for an alignment")
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(n))):
        bad = int(np.flatnonzero(~(np.isfinite(e) & np.isfinite(n)))[0])
        raise AlignmentError(f"point {bad} is not a finite number", worst_index=bad)
    oe, on = float(e[0]), float(n[0])
    x, y = e - oe, n - on  # exact: subtraction of neighbouring doubles
    m_all = len(x)
    step = np.hypot(np.diff(x), np.diff(y))
    gap = math.hypot(x[-1], y[-1])
    spacing = float(np.median(step))
    if closed is None:
        closed = gap <= 1.5 * spacing
    if closed and gap <= 1e-6 * spacing:
        x, y = x[:-1], y[:-1]  # the last point repeats the first

    refuse_spikes(x, y, max_residual_m)
    nodes = make_nodes(x, y, closed, node_spacing_m)
    floor_m = noise_floor_m(x, y)
    sigma_th = noise_rad(nodes, floor_m)
    lam = penalty * math.log(len(nodes.ths))
    ths, s_mid = nodes.ths, nodes.s_mid
    w = np.full(len(ths), 1.0 / sigma_th ** 2)
    segs = segment(s_mid, ths, w, lam)

    turns = 0
    if closed:
        turns = int(round((ths[-1] - ths[0] + wrap_pi(ths[0] - ths[-1])) / (2.0 * math.pi)))
        th_ext = np.concatenate([ths, ths + 2.0 * math.pi * turns])
        s_ext = np.concatenate([s_mid, s_mid + nodes.length])
        if len(segs) > 1:  # the first point usually lies inside an element: join its two parts
            (i0, i1, _), (j0, j1, _) = segs[0], segs[-1]
            span = np.r_[j0:j1, len(ths) + i0:len(ths) + i1]
            w_ext = np.concatenate([w, w])
            kind, cu = best_kind(s_ext[span], th_ext[span], w_ext[span], lam)
            ca = best_kind(s_ext[i0:i1], th_ext[i0:i1], w[i0:i1], lam)[1]
            cb = best_kind(s_ext[j0:j1], th_ext[j0:j1], w[j0:j1], lam)[1]
            if cu <= ca + cb:
                segs = segs[1:-1] + [[j0, len(ths) + i1, kind]]
        # Start at the joint after the first point: shift the segment indices by one lap where needed.
        first = segs[0][0]
        s_start = 0.5 * (s_ext[first - 1] + s_ext[first]) if first > 0 else 0.0
    else:
        th_ext, s_ext, s_start = ths, s_mid, 0.0

    kinds = [k for _, _, k in segs]
    model, nvar = Model.make(kinds, closed, g2_transitions)
    p0 = initial(nodes, segs, kinds, model, nvar, s_start, th_ext, s_ext)
    fitter = Fitter(nodes, closed, s_start, turns, sigma_th, g2_transitions, floor_m)
    start, specs = fitter.improve((float(p0[0]), float(p0[1]), float(p0[2])), model.specs(p0))

    # Residuals of all points, from stations interpolated between the nodes' stations.
    guess = np.interp(np.arange(len(x), dtype=float), nodes.index, nodes.s) - s_start
    geo = chained(start, specs)
    s_pts, d = foot_points(geo, x, y, guess, closed, 4)
    if not closed:
        start, specs = _trim(start, specs, float(s_pts[0]), float(s_pts[-1]))
    ad = np.abs(d)
    worst = int(np.argmax(ad))
    rms, mx = float(math.sqrt(np.mean(d * d))), float(ad[worst])
    if mx > max_residual_m:
        raise AlignmentError(
            f"point {worst} (0-based) is {mx * 1e3:.1f} mm from the best alignment of {len(specs)} "
            f"elements (limit {max_residual_m * 1e3:g} mm, RMS {rms * 1e3:.2f} mm): an outlier, or the "
            f"path is not made of lines, clothoids and arcs", worst_index=worst, max_residual_m=mx)
    return Alignment(start, tuple(specs), bool(closed), oe, on, rms, mx, worst, m_all)

