"""The curvature of a trajectory at a station, from a table: the control loop's fast path."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..trajectory.path import Trajectory


class CurvatureLookup:
    """Curvature at a station from a 1 cm table: the control loop's fast path (scalar, O(1))."""

    STEP_M = 0.01

    def __init__(self, traj: Trajectory) -> None:
        pts = traj.points(self.STEP_M)
        self.s = pts["s_m"].tolist()
        self.k = pts["curvature_1pm"].tolist()
        self.length = traj.length_m
        self.closed = traj.closed
        self.step = self.s[1] - self.s[0] if len(self.s) > 1 else 1.0

    def __call__(self, s_m: float) -> float:
        if self.closed:
            s_m %= self.length
        i = int(s_m / self.step)
        if i < 0:
            return self.k[0]
        if i >= len(self.k) - 1:
            if not self.closed or i >= len(self.k):
                return self.k[-1]
            f = (s_m - self.s[-1]) / (self.length - self.s[-1])
            return self.k[-1] + f * (self.k[0] - self.k[-1])
        f = (s_m - self.s[i]) / (self.s[i + 1] - self.s[i])
        return self.k[i] + f * (self.k[i + 1] - self.k[i])

