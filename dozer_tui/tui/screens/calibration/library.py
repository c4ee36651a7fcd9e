"""The saved calibrations as the Calibration screen lists and loads them, and the warning when
one does not cover the chosen trajectory."""

from __future__ import annotations

from pathlib import Path

from textual.widgets.option_list import Option

from core.calibration import Calibration, CalibrationError, list_library, load_calibration, resolve_calibration
from core.trajectory import load_trajectory
from core.trajectory.transform import for_run
from dozer_tui.options import RunOptions

NONE_ID = "__none__"  # the library entry "no calibration: the ideal eq. (9)"


def library_options(sessions_dir: Path) -> list[Option]:
    """"none" first, then the library's calibrations by name."""
    return [Option("none: ideal eq. (9)", id=NONE_ID)] + [Option(name, id=name)
                                                          for name in list_library(sessions_dir)]


def load_entry(name: str, sessions_dir: Path) -> tuple[Calibration, str]:
    """The library entry `name` and its path (CalibrationError if it cannot be read)."""
    path = resolve_calibration(name, sessions_dir)
    return load_calibration(path), str(path)


def coverage_warning(cal: Calibration | None, options: RunOptions) -> str:
    """Why `cal` does not cover the chosen trajectory at the chosen speed, or ""."""
    if cal is None:
        return ""
    try:
        traj = options.trajectory_obj if options.trajectory_obj is not None \
            else for_run(load_trajectory(options.trajectory), options.to_config())
        k = traj.points(0.05)["curvature_1pm"]
        cal.check_covers(float(k.min()), float(k.max()), options.speed_mps,
                         needed_by=f"trajectory '{traj.name}'")
    except CalibrationError as exc:
        return str(exc)
    except Exception:  # a bad trajectory choice is reported on its own screen
        return ""
    return ""
