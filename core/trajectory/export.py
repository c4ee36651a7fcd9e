"""CSV export of a trajectory: its point list at a fixed spacing, with the header EXPORT_HEADER.

The file reads back through `load_trajectory` to the same points (9 decimals, the file's own
values at the points).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..files import atomic_write_text
from .geometry import TrajectoryError

if TYPE_CHECKING:
    from .path import Trajectory

EXPORT_HEADER = "s_m,e_m,n_m,heading_rad,curvature_1pm,segment"


def _fmt(v: float) -> str:
    return f"{round(float(v), 9) + 0.0:.9f}"  # + 0.0 turns -0.0 into 0.0


def csv_text(traj: Trajectory, spacing_m: float = 0.1) -> str:
    """The point list every spacing_m [m] as CSV text with the header EXPORT_HEADER."""
    pts = traj.points(spacing_m)
    lines = [EXPORT_HEADER]
    for i in range(len(pts["s_m"])):
        nums = (pts["s_m"][i], pts["e_m"][i], pts["n_m"][i], pts["heading_rad"][i], pts["curvature_1pm"][i])
        lines.append(",".join(_fmt(v) for v in nums) + "," + pts["segment"][i])
    return "\n".join(lines) + "\n"


def export_csv(traj: Trajectory, path, spacing_m: float = 0.1) -> None:
    """Write the point list every spacing_m as CSV with the header EXPORT_HEADER."""
    text = csv_text(traj, spacing_m)
    try:
        atomic_write_text(path, text)  # a full disk keeps the file it would have replaced
    except OSError as exc:
        raise TrajectoryError(f"cannot write {path}: {exc.strerror}") from None
