"""The lap run's safety envelope: its limits as guards (see `core.runner.guards`), composed for
the guard stage of a lap cycle, and the measured-path heading used without a filter."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ..lab import Floor
from ..trajectory.frame import LocalFrame
from .guards import DeviationLimit, FloorRectangle, FrozenStation, HeadingLimit

if TYPE_CHECKING:
    from ..config import Config
    from ..trajectory.path import Trajectory


class Envelope:
    """The safety limits of one run and the per-cycle check (pure: the runner acts on the answer).

    The deviation is the controller's (`ctrl_lat_dev_mm`): the Kalman-filtered guided point's when
    the filter is on (less noisy than the measured one, so one outlier does not stop a run; a
    diverging filter is caught by the heading, floor and frozen checks), else the measured one.
    The heading is the filter's; without a filter, the chord of the measured path over the last
    `CHORD_M`. The floor check uses the measured guided point: it must stay within the path's
    extent grown by `[run] floor_margin_m` and, for a path in the lab's coordinates (local origin
    (0, 0)), on the lab floor (`[lab]`, core.lab), whichever is tighter: a wandering dozer stops
    near its path and never beyond the floor's edge. A path in a survey's frame has no known place
    on the lab floor (its size was checked at load).
    """

    CHORD_M = 0.05
    FROZEN_REPEATS = FrozenStation.REPEATS  # identical positions in a row while commanded to move

    def __init__(self, cfg: Config, trajectory: Trajectory, frame: LocalFrame = LocalFrame()) -> None:
        r = cfg.run
        self.frame = frame  # the floor message names the file's coordinates
        self.max_dev_m = r.max_lateral_deviation_m
        self.max_heading_rad = r.max_heading_error_rad
        pts = trajectory.points(0.05)
        m = r.floor_margin_m
        box = (float(pts["e_m"].min()) - m, float(pts["e_m"].max()) + m,
               float(pts["n_m"].min()) - m, float(pts["n_m"].max()) + m)
        if frame.identity:  # a path in the lab's coordinates: never off the lab floor either
            lab = Floor.of(cfg)
            box = (max(box[0], lab.min_e_m), min(box[1], lab.max_e_m),
                   max(box[2], lab.min_n_m), min(box[3], lab.max_n_m))
        self.floor = box
        self.deviation = DeviationLimit(self.max_dev_m)
        self.heading = HeadingLimit(self.max_heading_rad)
        self.on_floor = FloorRectangle(self.floor, frame, "the guided point", "floor rectangle",
                                       "the path's extent plus [run] floor_margin_m, on the [lab] floor")
        self.frozen_station = FrozenStation()
        self._chord_from: tuple[float, float] | None = None
        self._chord_heading: float | None = None

    def chord_heading(self, e_m: float, n_m: float) -> float | None:
        """Heading of the measured path over the last CHORD_M (None until that far)."""
        if self._chord_from is None:
            self._chord_from = (e_m, n_m)
        de, dn = e_m - self._chord_from[0], n_m - self._chord_from[1]
        if de * de + dn * dn >= self.CHORD_M ** 2:
            self._chord_heading = math.atan2(dn, de)
            self._chord_from = (e_m, n_m)
        return self._chord_heading

    def check(self, dev_m: float, heading_err_rad: float | None, e_m: float, n_m: float) -> str:
        """The reason for a safety stop by deviation, heading or floor, or "" inside them."""
        return self.deviation(dev_m) or self.heading(heading_err_rad) or self.on_floor(e_m, n_m)
