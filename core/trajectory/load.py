"""`load_trajectory`: a trajectory by name, a built-in shape, a point file or a LandXML alignment;
`load_for_run`: the same from a config, checked for drivability."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from .alignment import Design
from .closure import DEFAULT_TOLERANCE, ClosureTolerance, closure_tolerance
from .design import from_design
from .drivability import check_drivable
from .geometry import TrajectoryError
from .landxml import read_landxml
from .path import Trajectory
from .pointfile import DEFAULT_MAX_RESIDUAL_M, load_point_file
from .shapes import builtin, builtin_names
from .transform import for_run

if TYPE_CHECKING:
    from ..config import Config

_UNIT_NOTES = {"USSurveyFoot": "US survey feet (1 ft = 1200/3937 m)",
               "foot": "international feet (1 ft = 0.3048 m)"}


def load_trajectory(name_or_path: str, alignment: str = "",
                    max_residual_m: float = DEFAULT_MAX_RESIDUAL_M,
                    closure_tol: ClosureTolerance = DEFAULT_TOLERANCE) -> Trajectory:
    """A built-in by name (`oval`, `eight`, `kidney`, optionally `builtin:oval`), a LandXML file
    (`.xml`; `alignment` names one when it holds several) or a point file.

    Point files: one point per line, at least E N, separated by whitespace or commas, or by
    semicolons or tabs (then a comma in a value is a decimal comma); `#` starts a comment; a UTF-8
    byte-order mark and Windows line ends are fine. An optional first line of column names (e.g.
    `e_m,n_m`, `N E`, or the export header) lets the columns come in any order; other columns are
    ignored. The path is closed when the last point is within 1.5 median spacings of the first (a
    repeated first point is dropped). With s_m, heading_rad and curvature_1pm columns (our export)
    the values are taken as given at the points, labels from a `segment` column; otherwise the
    points are fitted with lines, clothoids and arcs, refused when a point lies more than
    max_residual_m [m] from them. A LandXML alignment or point list whose end meets its start
    within closure_tol is a closed loop (see `closure`)."""
    name = str(name_or_path).strip()
    key = name[len("builtin:"):] if name.startswith("builtin:") else name
    names = builtin_names()
    path = Path(name).expanduser()
    is_xml = path.suffix.lower() == ".xml"
    if alignment and not is_xml:
        raise TrajectoryError(f"an alignment name ({alignment!r}) only applies to a LandXML file (.xml), "
                              f"not to {name!r}")
    if key.lower() in names:
        return builtin(key.lower())
    if name.startswith("builtin:"):
        raise TrajectoryError(f"unknown built-in trajectory {key!r} (built-ins: {', '.join(names)})")
    if not path.exists():
        raise TrajectoryError(f"trajectory {name!r} is neither a built-in ({', '.join(names)}) "
                              f"nor an existing point file")
    if is_xml:
        return _landxml(path, alignment or None, closure_tol)
    return load_point_file(path, max_residual_m, closure_tol)


def _landxml(path: Path, alignment: str | None, closure_tol: ClosureTolerance) -> Trajectory:
    got = read_landxml(path, alignment, closure_tol)
    units = "" if got.metres_per_unit == 1.0 else _UNIT_NOTES.get(
        got.linear_unit, f"{got.linear_unit} (1 unit = {got.metres_per_unit:g} m)")
    design = Design(got.alignment, how=f"LandXML alignment {got.name!r}", units=units,
                    sta_start_m=got.sta_start_m)
    return from_design(got.name or path.stem, design, source=str(path))


def load_for_run(cfg: Config) -> Trajectory:
    """The trajectory of a lap session (cfg.run.trajectory, .alignment, .max_fit_residual_m,
    .closure_tol_m, .closure_tol_rad), its section scaled and placed on the lab floor as
    cfg.trajectory says (`transform`); refused with its size against the floor's when it does not
    fit on it, and with the station, reason and remedy when the configured dozer cannot drive it."""
    traj = load_trajectory(cfg.run.trajectory, cfg.run.alignment, cfg.run.max_fit_residual_m,
                           closure_tolerance(cfg))
    traj = for_run(traj, cfg)
    check_drivable(traj, cfg)
    return traj
