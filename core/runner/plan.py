"""What a lap run is given, resolved once from its configuration, trajectory and calibration: the
one place the guided point is chosen, the calibration applied and checked against the path, and
the samples.csv columns fixed. `dozer_tui.assembly.prepare_run` (every entry point of the program)
and the engine's tests build their runs from it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from ..calibration.apply import apply_calibration
from ..calibration.maps import steering_maps
from ..controllers import guided_point_for, term_columns
from ..session import SAMPLE_COLUMNS

if TYPE_CHECKING:
    from ..calibration import Calibration
    from ..config import Config
    from ..trajectory import Trajectory
    from ..vehicle import KappaOfP, POfKappa


@dataclass(frozen=True)
class LapRunPlan:
    """cfg: with the calibration's lag and gauge; trajectory: with the guided point the run
    regulates; the steering maps (`calibration.maps.steering_maps`: the calibration's chosen or
    configured map, or the ideal eq. (9) of cfg's effective gauge) and the manifest's record of
    which map and why."""

    cfg: Config
    trajectory: Trajectory
    p_of_kappa: POfKappa
    kappa_of_p: KappaOfP
    sample_columns: list[str]
    steering_map: dict


def plan_lap_run(cfg: Config, trajectory: Trajectory,
                 calibration: Calibration | None = None) -> LapRunPlan:
    """The run's settings resolved. CalibrationError if the calibration does not cover the
    path's curvature at the run's speed."""
    guided = guided_point_for(cfg, trajectory.guided_point)
    if guided != trajectory.guided_point:
        trajectory = trajectory.with_guided_point(guided)
    if calibration is not None:  # its lag and gauge replace the configured defaults
        cfg = apply_calibration(cfg, calibration)
        kappa = trajectory.points(0.05)["curvature_1pm"]
        calibration.check_covers(float(kappa.min()), float(kappa.max()), cfg.run.speed_mps)
    p_of_kappa, kappa_of_p, record = steering_maps(cfg, calibration)
    columns = SAMPLE_COLUMNS + [c for c in term_columns(cfg) if c not in SAMPLE_COLUMNS]
    return LapRunPlan(cfg, trajectory, p_of_kappa, kappa_of_p, columns, record)
