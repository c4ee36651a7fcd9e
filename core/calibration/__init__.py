"""Steering calibration: constant-p drives -> fitted circles -> a p(kappa) table per speed, saved
as JSON and used by the pre-control (paper, sec. 4).

Rooms: `model` (DriveResult, CurvePoint, SpeedCurve, Calibration and its p <-> kappa maps), `drift`
(a drive's drift-tolerant curvature with its standard error, and its start lag), `circlefit`
(circle, line and arc fits of a drive's path), `fitting` (a drive's fit, repeats combined into
tables), `apply` (what a loaded calibration sets in a run's configuration: lag and gauge), `maps`
(the steering map a run uses, the table or eq. (9), chosen by cross-validation), `store`
(JSON files and the library in `<sessions_dir>/calibrations/`), `figure` (the PNG), `report` (the
text of `calibration show` and of a calibration session), `drives` (the plan of the drives and their
stop conditions), `procedure` (`CalibrationRun`: the drives run by the control loop, recorded as a
calibration session) and `job` (`CalibrationJob`, the headless job the app and the commands drive;
import these three from there). The names below are re-exported from the others.
"""

from .apply import apply_calibration
from .figure import plot_calibration
from .fitting import build_calibration, combine_repeats, curves_from_drives, process_drive
from .model import (
                    EXTRAPOLATIONS,
                    KIND_CIRCLE,
                    KIND_DEAD_ZONE,
                    KIND_LINE,
                    KINDS,
                    Calibration,
                    CalibrationError,
                    CurvePoint,
                    DriveResult,
                    MapChoice,
                    SpeedCurve,
)
from .report import format_calibration
from .store import (
                    SCHEMA,
                    SCHEMA_VERSION,
                    calibration_from_dict,
                    calibration_to_dict,
                    default_calibration_name,
                    library_dir,
                    list_library,
                    load_calibration,
                    resolve_calibration,
                    save_calibration,
                    save_to_library,
)

__all__ = [
    "EXTRAPOLATIONS", "KINDS", "KIND_CIRCLE", "KIND_DEAD_ZONE", "KIND_LINE", "SCHEMA",
    "SCHEMA_VERSION", "Calibration", "CalibrationError", "CurvePoint", "DriveResult", "MapChoice",
    "SpeedCurve",
    "apply_calibration", "build_calibration", "calibration_from_dict", "calibration_to_dict", "combine_repeats",
    "curves_from_drives", "default_calibration_name", "format_calibration", "library_dir",
    "list_library", "load_calibration", "plot_calibration", "process_drive", "resolve_calibration",
    "save_calibration", "save_to_library",
]
