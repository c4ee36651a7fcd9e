"""Writing a trajectory's point list as a CSV file (the text is `Trajectory.csv_text`: a fixed
spacing, the header EXPORT_HEADER, 9 decimals). The file reads back through `load_trajectory` to
the same points.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..files import atomic_write_text
from .geometry import TrajectoryError

if TYPE_CHECKING:
    from .path import Trajectory


def export_csv(traj: Trajectory, path, spacing_m: float = 0.1) -> None:
    """Write the point list every spacing_m [m] as CSV with the header EXPORT_HEADER (atomically:
    a reader sees the old file or the new one)."""
    text = traj.csv_text(spacing_m)
    try:
        atomic_write_text(path, text)  # a full disk keeps the file it would have replaced
    except OSError as exc:
        raise TrajectoryError(f"cannot write {path}: {exc.strerror}") from None
