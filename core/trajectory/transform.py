"""From road to model: a section of a design by its own stationing, the model's scale and the
placement on the lab floor (`[trajectory] stations`, `scale`, `place`; `--stations`, `--scale`,
`--place`), and the record of that transform, so a result maps back to the road.

The transform of a design point d (E, N in the file's frame) onto the floor is

    floor = floor_pivot + R(rotation) (d - design_pivot) / N

and a floor station s (from the section's start) is the design station from_station + N s:
lengths and radii are divided by N, curvature multiplied by N, headings turned by the rotation.
The elements are cut at the stations (a clothoid's curvature there by its linear law), so the
section is the design's own geometry, not a resampling.

Placement: by default (or `centre`) the section's bounding-box centre goes on the floor's centre
and its main direction (the principal axis of its points, pointing from its start towards its
end) along the floor's long side; `E,N,ROT_DEG` puts the centre at (E, N) [m] with the design
turned ROT_DEG counter-clockwise. With no section, scale 1:1 and no placement, a path is left
as the file has it.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from ..lab import EDGE_MARGIN_M, Floor
from .alignment import Alignment, Design
from .geometry import TrajectoryError
from .path import Trajectory
from .pieces import PieceGeometry, chained

if TYPE_CHECKING:
    from ..config import Config, TrajectoryConfig

_SLIVER_M = 1e-9  # a cut this close to an element's end leaves nothing of it
_STATION_TOL_M = 1e-6  # stations this far beyond the design's ends are its ends
_PCA_SAMPLES = 2001
_NUMBER = r"\s*([-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?)\s*"


@dataclass(frozen=True)
class Settings:
    """The three choices parsed: stations (from, to) [m] of the design's stationing or None (all),
    scale N of 1:N, place None (default), "centre" or (E [m], N [m], rotation [deg])."""

    stations: tuple[float, float] | None = None
    scale: float = 1.0
    place: str | tuple[float, float, float] | None = None

    @property
    def active(self) -> bool:
        return self.stations is not None or self.scale != 1.0 or self.place is not None


def parse_stations(text: str) -> tuple[float, float] | None:
    """"FROM:TO" [m] as (from, to); "" as None. TrajectoryError saying the form."""
    if not text.strip():
        return None
    m = re.fullmatch(_NUMBER + ":" + _NUMBER, text)
    if m is None:
        raise TrajectoryError(f"stations {text!r}: expected FROM:TO, two stations in metres of the "
                              f"design's own stationing (e.g. 1000:1060)")
    lo, hi = float(m.group(1)), float(m.group(2))
    if not hi > lo:
        raise TrajectoryError(f"stations {text!r}: the section must end after it starts (TO > FROM)")
    return lo, hi


def parse_scale(text: str) -> float:
    """"1:N" as N (at least 1, at most 1e6)."""
    m = re.fullmatch(r"\s*1\s*:" + _NUMBER, text)
    if m is None:
        raise TrajectoryError(f"scale {text!r}: expected 1:N, the model's scale (1:1, 1:14)")
    n = float(m.group(1))
    if not 1.0 <= n <= 1e6:
        raise TrajectoryError(f"scale {text!r}: N must be in [1, 1e6] (a model is smaller than "
                              f"its road)")
    return n


def parse_place(text: str) -> str | tuple[float, float, float] | None:
    """"" as None, "centre" (or "center"), or "E,N,ROT_DEG" as three numbers."""
    t = text.strip().lower()
    if not t:
        return None
    if t in ("centre", "center"):
        return "centre"
    m = re.fullmatch(_NUMBER + "," + _NUMBER + "," + _NUMBER, t)
    if m is None:
        raise TrajectoryError(f"place {text!r}: expected centre or E,N,ROT_DEG (the section's centre "
                              f"on the floor in metres, its rotation in degrees counter-clockwise)")
    e, n, rot = (float(m.group(i)) for i in (1, 2, 3))
    if not all(math.isfinite(v) for v in (e, n, rot)) or abs(e) > 1000.0 or abs(n) > 1000.0:
        raise TrajectoryError(f"place {text!r}: E and N must be on the floor (within 1000 m)")
    return e, n, rot


def settings_of(tc: TrajectoryConfig) -> Settings:
    return Settings(parse_stations(tc.stations), parse_scale(tc.scale), parse_place(tc.place))


@dataclass(frozen=True)
class RoadTransform:
    """How a design was brought onto the floor: the section's design stations [m], the scale N
    (1:N), the rotation [rad] counter-clockwise, and one point in both frames (the section's
    centre): design_pivot (E, N) [m] in the file's frame lies at floor_pivot (E, N) [m]."""

    from_station_m: float
    to_station_m: float
    scale: float
    rotation_rad: float
    design_pivot: tuple[float, float]
    floor_pivot: tuple[float, float]
    alignment: str = ""  # the design's name

    def design_station(self, s_m):
        """The design station [m] of floor station(s) s_m [m]."""
        return self.from_station_m + self.scale * np.asarray(s_m, dtype=float)

    def to_design(self, e_m, n_m):
        """Design (E, N) [m] of floor points (arrays or floats)."""
        de = np.asarray(e_m, dtype=float) - self.floor_pivot[0]
        dn = np.asarray(n_m, dtype=float) - self.floor_pivot[1]
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        return (self.design_pivot[0] + self.scale * (c * de + s * dn),
                self.design_pivot[1] + self.scale * (-s * de + c * dn))

    def to_floor(self, e_m, n_m):
        """Floor (E, N) [m] of design points (arrays or floats)."""
        de = np.asarray(e_m, dtype=float) - self.design_pivot[0]
        dn = np.asarray(n_m, dtype=float) - self.design_pivot[1]
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        return (self.floor_pivot[0] + (c * de - s * dn) / self.scale,
                self.floor_pivot[1] + (s * de + c * dn) / self.scale)

    def record(self) -> dict:
        """The manifest's `trajectory.transform`."""
        return {"alignment": self.alignment, "from_station_m": self.from_station_m,
                "to_station_m": self.to_station_m, "scale": f"1:{self.scale:g}",
                "scale_factor": 1.0 / self.scale, "rotation_deg": math.degrees(self.rotation_rad),
                "design_pivot_e_m": self.design_pivot[0], "design_pivot_n_m": self.design_pivot[1],
                "floor_pivot_e_m": self.floor_pivot[0], "floor_pivot_n_m": self.floor_pivot[1],
                "rule": "floor = floor_pivot + R(rotation) (design - design_pivot) / N; "
                        "design station = from_station_m + N * station"}

    @classmethod
    def from_record(cls, rec: dict) -> RoadTransform:
        """The transform a manifest recorded (`record`); TrajectoryError if a field is missing."""
        try:
            return cls(float(rec["from_station_m"]), float(rec["to_station_m"]),
                       parse_scale(str(rec["scale"])), math.radians(float(rec["rotation_deg"])),
                       (float(rec["design_pivot_e_m"]), float(rec["design_pivot_n_m"])),
                       (float(rec["floor_pivot_e_m"]), float(rec["floor_pivot_n_m"])),
                       str(rec.get("alignment", "")))
        except (KeyError, TypeError, ValueError) as exc:
            raise TrajectoryError(f"a recorded transform lacks or garbles {exc}") from None

    def describe(self) -> str:
        """One line: section, scale, rotation and the pivot in both frames."""
        return (f"design stations {self.from_station_m:.3f} .. {self.to_station_m:.3f} m at "
                f"1:{self.scale:g}, turned {math.degrees(self.rotation_rad):+.3f} deg; design "
                f"E {self.design_pivot[0]:.3f} N {self.design_pivot[1]:.3f} m is floor "
                f"E {self.floor_pivot[0]:.3f} N {self.floor_pivot[1]:.3f} m")


def transform_of(traj: Trajectory) -> RoadTransform | None:
    return traj.design.transform if traj.design is not None else None


def design_elements(traj: Trajectory) -> list[dict]:
    """Each element of a path brought from a design: kind, floor start station and length [m],
    design stations at its start and end and design E, N at its start [m] (the manifest keeps
    them, so a report maps each segment back to the road exactly); [] without a transform."""
    t = transform_of(traj)
    if t is None:
        return []
    out = []
    for row in traj.segment_table():
        s0, length = row["start_m"], row["length_m"]
        de, dn = t.to_design(*traj.pose_at(s0)[:2])
        out.append({"kind": row["kind"], "start_m": s0, "length_m": length,
                    "design_start_m": float(t.design_station(s0)),
                    "design_end_m": float(t.design_station(s0 + length)),
                    "design_e_m": float(de), "design_n_m": float(dn)})
    return out


def _section(specs, length_m: float, u0: float, u1: float):
    """The specs between design-local stations u0 < u1 [m], the elements cut there."""
    out, a = [], 0.0
    for kind, length, k0, k1 in specs:
        b = a + length
        lo, hi = max(a, u0), min(b, u1)
        if hi - lo > _SLIVER_M:
            ka = k0 + (k1 - k0) * (lo - a) / length
            kb = k0 + (k1 - k0) * (hi - a) / length
            out.append((kind, hi - lo, ka, kb if kind == "clothoid" else ka))
        a = b
    return out


def _main_direction(geo: PieceGeometry, closed: bool) -> float:
    """The principal axis [rad] of the points of geo, pointing from its start towards its end
    (closed: along its start heading)."""
    s = np.linspace(0.0, geo.length, _PCA_SAMPLES)
    x, y, th, _ = geo.eval(s)
    pts = np.column_stack([x - x.mean(), y - y.mean()])
    w, v = np.linalg.eigh(pts.T @ pts)
    axis = v[:, int(np.argmax(w))]
    towards = (math.cos(th[0]), math.sin(th[0])) if closed else (x[-1] - x[0], y[-1] - y[0])
    if axis[0] * towards[0] + axis[1] * towards[1] < 0.0:
        axis = -axis
    return math.atan2(axis[1], axis[0])


def to_model(traj: Trajectory, settings: Settings, floor: Floor) -> Trajectory:
    """The section of `traj` (a design of lines, clothoids and arcs) scaled and placed on the
    floor as `settings` say; `traj` itself when they ask for nothing. TrajectoryError naming the
    stations when the section is outside the design."""
    if not settings.active:
        return traj
    elements = traj.elements()
    if elements is None:
        raise TrajectoryError(f"{traj.source} is a list of points through given positions (our CSV "
                              f"export read back), not a design of lines, clothoids and arcs: "
                              f"--stations, --scale and --place need the design file")
    design = traj.design
    sta0 = (design.sta_start_m or 0.0) if design is not None else 0.0
    (e0, n0, th0), specs = elements
    length = traj.length_m
    lo, hi = settings.stations if settings.stations is not None else (sta0, sta0 + length)
    if lo < sta0 - _STATION_TOL_M or hi > sta0 + length + _STATION_TOL_M:
        raise TrajectoryError(f"{traj.source}: stations {lo:.3f} .. {hi:.3f} m are not all on the "
                              f"design, which runs from station {sta0:.3f} to {sta0 + length:.3f} m")
    u0, u1 = max(lo - sta0, 0.0), min(hi - sta0, length)
    whole = u0 <= _STATION_TOL_M and u1 >= length - _STATION_TOL_M
    closed = traj.closed and whole
    if whole:
        u0, u1 = 0.0, length
        start_e, start_n, start_th = e0, n0, th0
    else:
        specs = _section(specs, length, u0, u1)
        start_e, start_n, start_th = traj.pose_at(u0)
    n = settings.scale
    scaled = [(kind, ln / n, k0 * n, k1 * n) for kind, ln, k0, k1 in specs]
    place = settings.place if settings.place is not None else "centre"
    if place == "centre":
        shape = chained((0.0, 0.0, start_th), scaled)
        rotation = math.remainder(floor.long_axis_rad - _main_direction(shape, closed), 2.0 * math.pi)
        centre_floor = floor.centre
    else:
        centre_floor, rotation = (place[0], place[1]), math.radians(place[2])
    heading = start_th + rotation
    shape = chained((0.0, 0.0, heading), scaled)
    s = np.linspace(0.0, shape.length, _PCA_SAMPLES)
    x, y, _, _ = shape.eval(s)
    cx, cy = (x.min() + x.max()) / 2.0, (y.min() + y.max()) / 2.0
    start_floor = (centre_floor[0] - cx, centre_floor[1] - cy)
    c, sn = math.cos(rotation), math.sin(rotation)
    pivot = (start_e + n * (c * cx + sn * cy), start_n + n * (-sn * cx + c * cy))
    transform = RoadTransform(sta0 + u0, sta0 + u1, n, rotation, pivot, centre_floor, traj.name)
    old = design.alignment if design is not None else None
    alignment = Alignment(start=(*start_floor, heading), specs=tuple(scaled), closed=closed,
                          rms_m=old.rms_m if old else None, max_m=old.max_m if old else None,
                          worst_index=old.worst_index if old else None,
                          n_points=old.n_points if old else 0)
    how = design.how if design is not None else traj.source
    placed = (replace(design, alignment=alignment, how=how, transform=transform) if design is not None
              else Design(alignment, how=how, transform=transform))
    geo = PieceGeometry(chained((*start_floor, heading), scaled).pieces)
    return Trajectory(traj.name, geo, closed=closed, source=traj.source,
                      guided_point=traj.guided_point, design=placed,
                      closure=traj.closure if closed else None)  # how the design's loop was closed


def floor_misfit(traj: Trajectory, floor: Floor) -> str:
    """"" when the path fits on the floor, else its size against the floor's or where it sticks
    out. A path on the floor (local origin (0, 0), the lab's coordinates) must lie on it; one in
    a survey's frame (projected coordinates) must be small enough to."""
    return floor.misfit(traj.to_local().bounding_box(), anywhere=traj.local_origin != (0.0, 0.0))


def fit_refusal(traj: Trajectory, floor: Floor) -> str:
    """"" when the path fits on the floor (`floor_misfit`), else the refusal: its size against
    the floor's and the ways to make it fit."""
    why = floor_misfit(traj, floor)
    if not why:
        return ""
    e0, n0, e1, n1 = traj.to_local().bounding_box()
    long_side, short_side = max(e1 - e0, n1 - n0), min(e1 - e0, n1 - n0)
    width, depth = floor.extent_m
    room_long = max(width, depth) - 2.0 * EDGE_MARGIN_M
    room_short = min(width, depth) - 2.0 * EDGE_MARGIN_M
    scale = max(long_side / room_long, short_side / room_short)
    t = transform_of(traj)
    now = t.scale if t is not None else 1.0
    design = traj.design
    sta0 = (design.sta_start_m or 0.0) if design is not None else 0.0
    lo, hi = (t.from_station_m, t.to_station_m) if t is not None else (sta0, sta0 + traj.length_m)
    ways = []
    if scale > 1.0:
        ways.append(f"--scale 1:N with N at least {math.ceil(now * scale)} (the lab's model is 1:14)")
        ways.append(f"--stations FROM:TO, a shorter section (this one runs from station {lo:.3f} to "
                    f"{hi:.3f} m)")
    ways.append("--place (the section's centre on the floor's centre, along its long side; or E,N,ROT_DEG)")
    ways.append("a floor of the lab's own size in [lab] floor_min_e_m .. floor_max_n_m")
    return (f"{traj.source}: does not fit on the lab floor: {why}. To make it fit: "
            + "; ".join(ways) + " ([trajectory] stations, scale, place in a config file)")


def for_run(traj: Trajectory, cfg: Config) -> Trajectory:
    """The trajectory as a run drives it: brought onto the floor as cfg.trajectory says."""
    return to_model(traj, settings_of(cfg.trajectory), Floor.of(cfg))


def check_on_floor(traj: Trajectory, cfg: Config) -> None:
    """TrajectoryError with its size against the floor's and the ways to make it fit, when the
    path does not fit on the lab floor of cfg."""
    why = fit_refusal(traj, Floor.of(cfg))
    if why:
        raise TrajectoryError(why)
