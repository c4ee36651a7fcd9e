"""The lab floor: the one rectangle, in the local frame, that every part which puts the dozer
somewhere checks against: trajectory loading (a path must fit), drivability, the calibration
plan (its circles and arcs) and the run's floor guard. Configured as `[lab]` (`LabConfig`).

Pure: no I/O; the configuration's numbers in, answers out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# The dozer's body around its guided point (half its length, a little more): a path, a
# calibration circle or a run must keep this far inside the floor's edge.
EDGE_MARGIN_M = 0.25
MIN_SIDE_M = 1.0  # a floor smaller than this on either side holds no calibration drive


@dataclass(frozen=True)
class Floor:
    """The rectangle E min_e_m .. max_e_m, N min_n_m .. max_n_m [m] of the local frame."""

    min_e_m: float
    max_e_m: float
    min_n_m: float
    max_n_m: float

    @classmethod
    def of(cls, lab) -> Floor:
        """The floor of a `[lab]` table (`core.config.LabConfig`), or of the whole configuration
        holding it (untyped here: config imports this module for MIN_SIDE_M)."""
        lab = getattr(lab, "lab", lab)
        return cls(lab.floor_min_e_m, lab.floor_max_e_m, lab.floor_min_n_m, lab.floor_max_n_m)

    @property
    def extent_m(self) -> tuple[float, float]:
        """Width along E and depth along N [m]."""
        return self.max_e_m - self.min_e_m, self.max_n_m - self.min_n_m

    @property
    def centre(self) -> tuple[float, float]:
        """(E, N) [m] of the middle of the floor."""
        return (self.min_e_m + self.max_e_m) / 2.0, (self.min_n_m + self.max_n_m) / 2.0

    @property
    def long_axis_rad(self) -> float:
        """Direction of the floor's long side, counter-clockwise from +E: 0 or pi / 2."""
        width, depth = self.extent_m
        return 0.0 if width >= depth else math.pi / 2.0

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(E min, E max, N min, N max) [m], the order the guards take."""
        return self.min_e_m, self.max_e_m, self.min_n_m, self.max_n_m

    def describe(self) -> str:
        width, depth = self.extent_m
        return (f"E {self.min_e_m:g} .. {self.max_e_m:g} m, N {self.min_n_m:g} .. {self.max_n_m:g} m "
                f"({width:g} x {depth:g} m)")

    def contains(self, e_m: float, n_m: float, margin_m: float = 0.0) -> bool:
        """Whether (e, n) [m] lies on the floor at least margin_m [m] inside its edge."""
        return (self.min_e_m + margin_m <= e_m <= self.max_e_m - margin_m
                and self.min_n_m + margin_m <= n_m <= self.max_n_m - margin_m)

    def fits(self, bbox: tuple[float, float, float, float], margin_m: float = EDGE_MARGIN_M) -> bool:
        """Whether the box (e_min, n_min, e_max, n_max) [m] (a trajectory's `bounding_box`)
        lies on the floor at least margin_m inside its edge."""
        e0, n0, e1, n1 = bbox
        return self.contains(e0, n0, margin_m) and self.contains(e1, n1, margin_m)

    def misfit(self, bbox: tuple[float, float, float, float], margin_m: float = EDGE_MARGIN_M,
               anywhere: bool = False) -> str:
        """"" when the box fits, else what is wrong: its size against the floor's, or where it
        sticks out. anywhere: only its size counts (a box whose place on the floor is not
        known, in a survey's frame), along either side."""
        e0, n0, e1, n1 = bbox
        if anywhere:
            e0, n0, e1, n1 = 0.0, 0.0, e1 - e0, n1 - n0
            width, depth = self.extent_m
            room = sorted((width - 2.0 * margin_m, depth - 2.0 * margin_m))
            if sorted((e1, n1))[0] <= room[0] and sorted((e1, n1))[1] <= room[1]:
                return ""
        elif self.fits(bbox, margin_m):
            return ""
        width, depth = self.extent_m
        room_e, room_n = width - 2.0 * margin_m, depth - 2.0 * margin_m
        size = f"{e1 - e0:.3f} x {n1 - n0:.3f} m"
        long_side, short_side = max(e1 - e0, n1 - n0), min(e1 - e0, n1 - n0)
        if long_side > max(room_e, room_n) or short_side > min(room_e, room_n):
            times = max(long_side / max(room_e, room_n), short_side / min(room_e, room_n))
            return (f"it is {size}, {times:.1f} times too large for the lab floor "
                    f"{self.describe()} ({margin_m:g} m kept from its edge)")
        return (f"it lies at E {e0:.3f} .. {e1:.3f} m, N {n0:.3f} .. {n1:.3f} m ({size}), off the "
                f"lab floor {self.describe()} ({margin_m:g} m kept from its edge)")
