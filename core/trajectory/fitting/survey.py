"""Step 1 of the fit: the surveyed points as nodes a few centimetres apart (bin means) with their
chord headings, the noise level of the survey, and the refusal of a point that sticks out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..alignment import AlignmentError

_NODE_SPACING_M = 0.02  # default segmentation node spacing (bin means of the input points)
_MAX_NODES = 1500  # coarser nodes beyond this: the segmentation stays fast and bin means beat rounding
MIN_SAMPLES = 3  # heading samples per segment at least (3 parameters for a clothoid)
_POS_NOISE_FLOOR_M = 5e-5  # the noise level is never taken below this (exact data)


@dataclass(frozen=True)
class Nodes:
    x: np.ndarray  # bin means, local frame
    y: np.ndarray
    index: np.ndarray  # mean input index of each bin
    s: np.ndarray  # station of each node along the node polyline
    length: float  # polyline length (closed: including the closing chord)
    ths: np.ndarray  # chord headings, unwrapped
    s_mid: np.ndarray  # station of each chord's midpoint
    spacing: float


def make_nodes(x: np.ndarray, y: np.ndarray, closed: bool, spacing_m: float | None) -> Nodes:
    # Mean spacing from a coarse polyline: dense rounded points repeat and zig-zag.
    r = max(1, len(x) // 10_000)
    approx_len = float(np.sum(np.hypot(np.diff(x[::r]), np.diff(y[::r]))))
    mean_step = approx_len / max(len(x[::r]) - 1, 1) / r
    target = spacing_m if spacing_m else max(_NODE_SPACING_M, approx_len / _MAX_NODES)
    b = max(1, int(round(target / mean_step))) if mean_step > 0.0 else 1
    b = max(1, min(b, len(x) // (4 * MIN_SAMPLES)))  # a short path keeps enough nodes
    m = len(x) // b
    if m < 2 * MIN_SAMPLES + 1:
        raise AlignmentError(f"{len(x)} points are too few for an alignment (nodes of {b} points)")
    # Bins of b consecutive points; the remainder goes into the last bin.
    edges = np.arange(m + 1) * b
    edges[-1] = len(x)
    counts = np.diff(edges)
    def sums(a):
        return np.add.reduceat(a, edges[:-1])

    nx, ny = sums(x) / counts, sums(y) / counts
    idx = sums(np.arange(len(x), dtype=float)) / counts
    cx, cy = np.diff(nx), np.diff(ny)
    if closed:
        cx, cy = np.append(cx, nx[0] - nx[-1]), np.append(cy, ny[0] - ny[-1])
    chord = np.hypot(cx, cy)
    if np.any(chord <= 0.0):
        i = int(np.argmin(chord))
        raise AlignmentError(f"repeated point near index {int(idx[i])}: consecutive points must differ",
                             worst_index=int(idx[i]))
    s = np.concatenate([[0.0], np.cumsum(chord)])
    ths = np.unwrap(np.arctan2(cy, cx))
    return Nodes(nx, ny, idx, s[:m], float(s[-1]), ths, s[:-1] + 0.5 * chord, float(np.median(chord)))


def rounding_m(x: np.ndarray, y: np.ndarray) -> float:
    """The coarsest decimal step (0.1 mm .. 1 cm) all coordinates are multiples of, 0 if none:
    the survey's rounding, whose error is not averaged away along an axis-parallel line."""
    for q in (1e-2, 1e-3, 1e-4):
        if all(np.max(np.abs(v / q - np.round(v / q))) < 1e-6 for v in (x, y)):
            return q
    return 0.0


def noise_floor_m(x: np.ndarray, y: np.ndarray) -> float:
    """Position noise [m] the fit never assumes below: the rounding's (q / sqrt 12) or a floor."""
    return max(rounding_m(x, y) / math.sqrt(12.0), _POS_NOISE_FLOOR_M)


def noise_rad(nodes: Nodes, floor_m: float) -> float:
    """Chord-heading noise [rad] from the median absolute third difference (robust to joints),
    at least that of position noise floor_m at the node spacing. Rounding along a nearly
    axis-parallel line is a slow sawtooth that the differences underestimate; the floor from the
    rounding step keeps such stretches from being over-segmented."""
    d3 = np.diff(nodes.ths, 3)
    floor = math.sqrt(2.0) * floor_m / nodes.spacing
    return max(1.4826 / math.sqrt(20.0) * float(np.median(np.abs(d3 - np.median(d3)))), floor)


def refuse_spikes(x: np.ndarray, y: np.ndarray, max_residual_m: float) -> None:
    """Refuse a point that sticks out of its neighbours before any fitting (an outlier would be
    segmented into elements of its own). A point d off a smooth path changes the second difference
    at it by 2 d against those two points further on either side; their own difference (a
    curvature jump between them) is allowed on top."""
    if len(x) < 7:
        return
    p = np.stack([x, y], -1)
    d2 = p[:-2] - 2.0 * p[1:-1] + p[2:]  # d2[j] is centred on point j + 1
    ref = 0.5 * (d2[:-4] + d2[4:])  # centred on points 3 .. n - 4, like d2[2:-2]
    dev = np.hypot(*(d2[2:-2] - ref).T)
    allow = 2.0 * max_residual_m + np.hypot(*(d2[4:] - d2[:-4]).T)
    bad = dev - allow
    j = int(np.argmax(bad))
    if bad[j] > 0.0:
        i = j + 3
        raise AlignmentError(f"point {i} (0-based) sticks out of its neighbours by about {dev[j] / 2 * 1e3:.1f} mm "
                             f"(limit {max_residual_m * 1e3:g} mm): an outlier, or a corner", worst_index=i,
                             max_residual_m=float(dev[j] / 2))

