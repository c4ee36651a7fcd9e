"""Small numeric helpers shared across the project: angle wrapping and percentiles.

No project imports: anything in core/, drivers/ or dozer_tui/ may call these.
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_pi(a):
    """Angle [rad] wrapped into [-pi, pi). Floats give floats, numpy arrays give arrays."""
    return (a + math.pi) % TWO_PI - math.pi


def percentile_ms(values_s, q: float) -> float:
    """The q-th percentile (0-100, linear interpolation) of durations in seconds, in ms; nan if none."""
    if not len(values_s):
        return math.nan
    return float(np.percentile(np.asarray(values_s) * 1000.0, q))
