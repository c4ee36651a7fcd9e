"""Writing a trajectory's point list as a CSV file: the text is `Trajectory.csv_text` (a fixed
spacing, the header EXPORT_HEADER, 9 decimals) with a comment line below the header that states
the point count, so that a file cut at a line end is refused on reading, not read as a shorter
path. The file reads back through `load_trajectory` to the same points.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ..files import atomic_write_text
from .geometry import TrajectoryError
from .pointfile import MAX_POINT_LINES, POINT_COUNT_COMMENT
from .transform import transform_of

if TYPE_CHECKING:
    from .path import Trajectory


def csv_text_with_design(traj: Trajectory, spacing_m: float = 0.1) -> str:
    """`traj.csv_text(spacing_m)`, with DESIGN_COLUMNS appended when the path has a transform;
    the reader of point files ignores the extra columns."""
    text = traj.csv_text(spacing_m)
    t = transform_of(traj)
    if t is None:
        return text
    pts = traj.points(spacing_m)
    ds = t.design_station(pts["s_m"])
    de, dn = t.to_design(pts["e_m"], pts["n_m"])
    lines = text.splitlines()
    out = [lines[0] + "," + ",".join(DESIGN_COLUMNS)]
    for i, line in enumerate(lines[1:]):
        out.append(f"{line},{ds[i]:.6f},{de[i]:.6f},{dn[i]:.6f}")
    return "\n".join(out) + "\n"


DESIGN_COLUMNS = ("design_s_m", "design_e_m", "design_n_m")


def export_csv(traj: Trajectory, path, spacing_m: float = 0.1) -> None:
    """Write the point list every spacing_m [m] as CSV with the header EXPORT_HEADER and the
    point_count comment (atomically: a reader sees the old file or the new one). Refused before
    anything is sampled when the list would hold more points than a point file may. A path brought
    from a road design onto the floor (`transform`) has DESIGN_COLUMNS too: each point's design
    station and coordinates [m]."""
    if spacing_m > 0.0 and math.isfinite(spacing_m):  # else csv_text says what is wrong
        count = math.floor(traj.length_m / spacing_m) + 2
        if count > MAX_POINT_LINES:
            raise TrajectoryError(f"{traj.length_m:.6g} m every {spacing_m:g} m is about {count} "
                                  f"points, more than the {MAX_POINT_LINES} a point file may hold "
                                  f"(reading it back): choose a larger spacing")
    header, body = csv_text_with_design(traj, spacing_m).split("\n", 1)
    rows = body.count("\n")
    text = f"{header}\n{POINT_COUNT_COMMENT.format(rows)}\n{body}"
    try:
        atomic_write_text(path, text)  # a full disk keeps the file it would have replaced
    except OSError as exc:
        raise TrajectoryError(f"cannot write {path}: {exc.strerror}") from None
