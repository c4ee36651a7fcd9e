"""The foot point followed from control cycle to control cycle (`Projector`): each update searches
only a window around the last station, so the figure eight's crossing cannot make it jump to the
other branch, and the laps of a closed path are counted as it passes the start.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .projection import Projection

if TYPE_CHECKING:
    from .path import Trajectory


class Projector:
    """Monotone station tracker for the control loop: each update searches only +-window_m around
    the last station, so it cannot jump to the other branch where the figure eight crosses itself."""

    def __init__(self, traj: Trajectory, start_station_m: float = 0.0, window_m: float = 0.6) -> None:
        self.traj = traj
        self._table = traj.samples
        self._offsets = self._table.offsets(window_m)
        self._first_off, self._last_off = int(self._offsets[0]), int(self._offsets[-1])
        self._s = traj.wrap_station(start_station_m)
        self._wraps = 0

    @property
    def station_m(self) -> float:
        return self._s

    @property
    def laps_completed(self) -> int:
        """Net count of forward passes over the end of a closed path (never below 0)."""
        return max(self._wraps, 0)

    def reset(self, station_m: float = 0.0) -> None:
        self._s = self.traj.wrap_station(station_m)
        self._wraps = 0

    def update(self, e_m: float, n_m: float) -> Projection:
        table = self._table
        # Between two control cycles the foot point moves a few samples: walk to it from the last
        # station (osculating-circle steps, bounded by the window) instead of scanning the whole
        # window. A walk that does not settle falls back to the nearest sample in the window.
        i = round(self._s / table.h)
        lo, hi = i + self._first_off, i + self._last_off
        foot = table.walk(e_m, n_m, i, lo, hi)
        if foot is None:
            foot = table.project_near(e_m, n_m, self._s, self._offsets)
        if table.closed:
            ds = foot.station_m - self._s
            if ds < -0.5 * table.length_m:
                self._wraps += 1
            elif ds > 0.5 * table.length_m:
                self._wraps -= 1
        self._s = foot.station_m
        return foot
