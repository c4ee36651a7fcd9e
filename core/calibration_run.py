"""Kept for the importers outside core: the calibration procedure is core.calibration.drives."""

from .calibration.drives import (FLOOR_MARGIN_M, PLANNING_GAUGE_FACTOR, SETTLE_S, PlannedDrive,
                                 Progress, inside_floor, p_set, plan_calibration, required_p_range,
                                 run_calibration, trajectory_kappa_range, true_curvature_response)

__all__ = ["FLOOR_MARGIN_M", "PLANNING_GAUGE_FACTOR", "SETTLE_S", "PlannedDrive", "Progress",
           "inside_floor", "p_set", "plan_calibration", "required_p_range", "run_calibration",
           "trajectory_kappa_range", "true_curvature_response"]
