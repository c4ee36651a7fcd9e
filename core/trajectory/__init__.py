"""Reference trajectories: built-in G2 shapes, point files, LandXML alignments, CSV export, and
lateral-deviation projection.

Where things are:
  geometry    the `Geometry` protocol both backends implement, segment kinds, `TrajectoryError`
  pieces      the one evaluator of lines, clothoids and arcs, and the backend made of them
  nodes       backend through given points: a quintic Hermite curve (our CSV export read back)
  path        the `Trajectory` over either backend, its point list as CSV text
  projection  foot point and lateral deviation (`Projection`, `SampleTable`)
  tracking    the foot point followed from cycle to cycle (`Projector`)
  shapes      the built-in oval, eight and kidney
  alignment   design elements with their origin (`Alignment`, `Design`), foot points on them
  fitting/    `fit_alignment`: the lines, clothoids and arcs through surveyed points
  landxml     LandXML 1.2 alignments read and written
  design      the trajectory over an alignment (`from_design`), element sizes
  pointfile   reading and loading point files
  drivability `check_drivable`: radius, curvature rate and self-overlap against the dozer
  load        `load_trajectory`: a built-in by name, a point file or LandXML; `load_for_run`
  frame       the local frame a run computes in (`LocalFrame`, `local_origin_for`)
  export      writing the point list as CSV
"""

from .drivability import check_drivable
from .export import export_csv
from .geometry import SEGMENT_TYPES, Geometry, TrajectoryError
from .load import load_for_run, load_trajectory
from .path import EXPORT_HEADER, GUIDED_POINTS, Trajectory
from .projection import DENSE_SPACING_M, Projection
from .shapes import builtin_names
from .tracking import Projector

__all__ = ["DENSE_SPACING_M", "EXPORT_HEADER", "GUIDED_POINTS", "SEGMENT_TYPES", "Geometry", "Projection",
           "Projector", "Trajectory", "TrajectoryError", "builtin_names", "check_drivable", "export_csv",
           "load_for_run", "load_trajectory"]
