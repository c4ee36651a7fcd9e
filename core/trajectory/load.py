"""`load_trajectory`: a trajectory by name, a built-in shape or a point file."""

from __future__ import annotations

from pathlib import Path

from .geometry import TrajectoryError
from .path import Trajectory
from .pointfile import load_point_file
from .shapes import builtin, builtin_names


def load_trajectory(name_or_path: str) -> Trajectory:
    """A built-in by name (`oval`, `eight`, `kidney`, optionally `builtin:oval`) or a point file.

    Point files: one point per line, at least E N, separated by whitespace, commas or semicolons;
    `#` starts a comment. An optional first line of column names (e.g. `e_m,n_m`, `N E`, or the
    export header) lets the columns come in any order; other columns are ignored, a `segment` column
    gives the labels. The path is closed when the last point is within 1.5 median spacings of the
    first (a repeated first point is dropped). With s_m, heading_rad and curvature_1pm columns the
    values are taken as given at the points; otherwise they come from a cubic spline through the
    points (periodic when closed) and the labels from the curvature."""
    name = str(name_or_path).strip()
    key = name[len("builtin:"):] if name.startswith("builtin:") else name
    names = builtin_names()
    if key.lower() in names:
        return builtin(key.lower())
    if name.startswith("builtin:"):
        raise TrajectoryError(f"unknown built-in trajectory {key!r} (built-ins: {', '.join(names)})")
    path = Path(name).expanduser()
    if not path.exists():
        raise TrajectoryError(f"trajectory {name!r} is neither a built-in ({', '.join(names)}) "
                              f"nor an existing point file")
    return load_point_file(path)
