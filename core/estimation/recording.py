"""A session folder read back as its Kalman filter saw it (`load_recording`).

What the run gave the filter, and when (core/runner.py):
- `command(t, v_left, v_right)` for every command sent: the run's first (straight ahead, at the
  run start) and the keep-alive re-sends are `command` events in events.jsonl; every control
  cycle's is its samples.csv row (`v_left_mps`, `v_right_mps` at `t_s`), given to the filter
  after the cycle's prediction;
- in each control cycle (one samples.csv row at `t_s`), for each position that arrived since the
  last cycle (measurements.csv, in arrival order): `initialise` with the first position ever and
  the path's heading at the start, else `update`; then `predict_to(t_s)`, the `pred_cg_*` columns.
The cycle that ends the last lap writes no samples.csv row; its positions are still fused.

A calibration session (its drives: circles and lines at a constant command) is a run without a
filter in which the dozer is carried to each drive's start: each drive is a segment of its own
(`segment`), the filter started afresh at its first position measured after the `drive_start`
event, with that event's start heading, up to its `drive_end`; the positions before the first
drive and in each halt are left out.

Frames: the filter runs in the trajectory's local frame, the files are in the file's frame (see
core/trajectory/frame.py); a real instrument's position moves between them exactly, so does the
simulator's on the lab floor (the local frame is the file's), not in projected coordinates.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..calibration import apply_calibration, load_calibration
from ..calibration.maps import steering_maps
from ..config import MOVED_KEYS, Config, apply_overrides, check_bounds, load_toml
from ..interfaces import DozerError, Measurement
from ..session import load_session
from ..session.schema import KIND_CALIBRATION, session_kind
from ..trajectory import Projector, TrajectoryError, load_trajectory
from ..trajectory.closure import closure_tolerance
from ..trajectory.frame import LocalFrame
from ..trajectory.transform import for_run

if TYPE_CHECKING:
    from ..calibration import Calibration
    from ..session import Session
    from ..trajectory import Trajectory
    from ..vehicle import KappaOfP

COMMAND = 0  # an op: (COMMAND, t_s, v_left_mps, v_right_mps)
CYCLE = 1  # an op: (CYCLE, t_s, first measurement, end measurement, samples row or -1)
KAPPA_CACHE = 1 << 18  # steering-map answers kept per recording (a few per position)


class ReplayError(DozerError):
    """A session cannot be replayed (no measurements, no filter, ...); the message says why."""


@dataclass
class Recording:
    """One session ready to replay.

    cfg: the settings the replay runs with (the session's own unless replaced); kappa_of_p: the
    steering map of the filter's motion model; station_en_m: the total station in the local frame;
    measurements: the positions in the local frame, in arrival order; ops: the filter's calls in
    order (COMMAND and CYCLE tuples, see above); samples, measured: the recorded columns; exact:
    whether everything the filter had was recorded (else `notes` say what is missing);
    segment: per measurement, the stretch of driving it belongs to (a lap session is one, a
    calibration session one per drive; -1: left out), segment_heading_rad: each one's start
    heading."""

    path: Path
    cfg: Config
    kappa_of_p: KappaOfP
    station_en_m: tuple[float, float]
    frame: LocalFrame
    start_heading_rad: float
    trajectory: Trajectory  # local frame
    measurements: list[Measurement]
    ops: list[tuple]
    samples: dict[str, np.ndarray]
    measured: dict[str, np.ndarray]
    simulated: bool
    own_settings: bool  # the run's own config and calibration
    had_filter: bool
    excluded_laps: tuple[int, ...]
    exact: bool = True
    notes: list[str] = field(default_factory=list)
    segment: np.ndarray | None = None
    segment_heading_rad: tuple[float, ...] = ()
    # a lap session through a calibration whose drives identified the lag (its model's lag)
    lag_identified: bool = False

    @property
    def name(self) -> str:
        return self.path.name

    def with_filter(self, **changes) -> Recording:
        """The same recording replayed with these `[filter]` values changed."""
        cfg = dataclasses.replace(self.cfg, filter=dataclasses.replace(self.cfg.filter, **changes))
        return dataclasses.replace(self, cfg=cfg, own_settings=False)


def load_recording(path: str | Path, config_file: str | Path | None = None,
                   calibration: Calibration | None = None, require_filter: bool = True
                   ) -> Recording:
    """Session folder `path` ready to replay. `calibration` replaces the session's steering map
    (and sets the filter's lag and the gauge, as a run does); `config_file` is applied last, over
    the session's settings (a `[filter]` table from `filter fit`). A session driven without the
    filter is refused unless `require_filter` is False (the filter is then switched on).
    ReplayError or SessionError name what is wrong."""
    session = load_session(path)
    path = session.path
    m = session.manifest
    if not session.measurements.get("t_meas_s", np.zeros(0)).size:
        raise ReplayError(f"session {path.name} has no measurements (measurements.csv is "
                          f"missing or empty): nothing to replay")
    if not session.samples.get("t_s", np.zeros(0)).size:
        raise ReplayError(f"session {path.name} has no control cycles (samples.csv is missing "
                          f"or empty): nothing to replay")
    notes: list[str] = []
    cfg = _session_config(m, path, notes)
    had_filter = bool(cfg.filter.enabled)
    if not had_filter and require_filter:
        raise ReplayError(f"session {path.name} was driven without the Kalman filter "
                          f"(--no-filter): there is no filtered state to replay")
    cal_file = path / "calibration.json"
    session_cal = load_calibration(cal_file) if cal_file.exists() else None
    cal = calibration if calibration is not None else session_cal
    if calibration is not None:
        cfg = apply_calibration(cfg, calibration)
    if config_file is not None:
        cfg = apply_overrides(cfg, load_toml(config_file), str(config_file))
        check_bounds(cfg, str(config_file))
    if not cfg.filter.enabled:
        cfg = dataclasses.replace(cfg, filter=dataclasses.replace(cfg.filter, enabled=True))
    _, kappa_of_p, _ = steering_maps(cfg, cal)  # the run's map: as plan_lap_run chose it
    # the model's lagged speeds, so the map's arguments, depend on the commands and the lag
    # only: a fit replaying the session hundreds of times asks the same questions (a
    # calibration's map is most of a replay's time); the answers are the map's own floats
    kappa_of_p = functools.lru_cache(maxsize=KAPPA_CACHE)(kappa_of_p)
    frame = LocalFrame(float(m.get("local_origin_e_m") or 0.0),
                       float(m.get("local_origin_n_m") or 0.0))
    simulated = m.get("mode") == "simulator"
    # as Runner.__init__: the configured station is in the instruments' frame, the local one
    # for the simulator, the file's for real instruments
    station = (cfg.total_station.station_e_m, cfg.total_station.station_n_m)
    if not (simulated or frame.identity):
        station = (station[0] - frame.e_m, station[1] - frame.n_m)
    traj = _trajectory(m, path, cfg, notes)
    # as Runner._cycle: the path's heading at the measuring projector's station, before its
    # first update
    local = traj.to_local()
    heading = local.pose_at(Projector(local).station_m)[2]
    measurements = _measurements(session, frame)
    ops, exact_cycles = _ops(session, notes)
    exact = exact_cycles and not notes
    if session_kind(m) == KIND_CALIBRATION:
        segment, headings = _drives(session)
        exact = False  # no filter ran: there is nothing to reproduce
    else:
        segment, headings = np.zeros(len(measurements), dtype=int), (heading,)
    lag_identified = (session_kind(m) != KIND_CALIBRATION and cal is not None
                      and cal.actuator_lag_s is not None and math.isfinite(cal.actuator_lag_s))
    return Recording(path=path, cfg=cfg, kappa_of_p=kappa_of_p, station_en_m=station, frame=frame,
                     start_heading_rad=heading, trajectory=local, measurements=measurements,
                     ops=ops, samples=session.samples, measured=session.measurements,
                     simulated=simulated, own_settings=calibration is None and config_file is None,
                     had_filter=had_filter, excluded_laps=tuple(m.get("excluded_laps") or (1,)),
                     exact=exact, notes=notes, segment=segment, segment_heading_rad=headings,
                     lag_identified=lag_identified)


def _drives(session: Session) -> tuple[np.ndarray, tuple[float, ...]]:
    """A calibration session's drives: per measurement the drive it was measured in (from its
    `drive_start` event on; before the first one -1), and each drive's start heading."""
    starts = [(float(ev["t_s"]), float(ev["start_pose"][2])) for ev in session.events
              if ev.get("type") == "drive_start" and ev.get("start_pose")]
    if not starts:
        raise ReplayError(f"session {session.path.name}: a calibration session without "
                          f"drive_start events: its drives cannot be told apart")
    ends = [float(ev["t_s"]) for ev in session.events if ev.get("type") == "drive_end"]
    t_meas = session.measurements["t_meas_s"]
    segment = np.searchsorted(np.array([t for t, _ in starts]), t_meas, side="right") - 1
    # the halt after a drive's end is left out: standing still it holds nothing to learn, and
    # the move to the next start may come before its last positions were taken
    for k, t_end in enumerate(ends[:len(starts)]):
        segment[(segment == k) & (t_meas > t_end)] = -1
    return segment.astype(int), tuple(h for _, h in starts)


def _session_config(manifest: dict, path: Path, notes: list[str]) -> Config:
    """The run's configuration from its manifest (after its calibration was applied); keys this
    version does not know are left out and named in `notes`."""
    data = manifest.get("config")
    if not isinstance(data, dict):
        raise ReplayError(f"session {path.name}: its manifest holds no configuration")
    known = _known_only(Config(), data, "", notes)
    return apply_overrides(Config(), known, f"{path.name}/manifest.json config")


def _known_only(obj, data: dict, prefix: str, notes: list[str]) -> dict:
    names = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
    out = {}
    for key, value in data.items():
        if f"{prefix}{key}" in MOVED_KEYS:  # the old calibration floor: no part of a replay
            continue
        if key not in names:
            notes.append(f"setting {prefix}{key} is not known to this version; left out")
        elif dataclasses.is_dataclass(names[key]) and isinstance(value, dict):
            out[key] = _known_only(names[key], value, f"{prefix}{key}.", notes)
        else:
            out[key] = value
    return out


def _trajectory(manifest: dict, path: Path, cfg: Config, notes: list[str]) -> Trajectory:
    """The run's trajectory: as configured, if it is still the one the manifest names (its
    digest); else the session's own trajectory.csv (9 decimals: the start heading may differ
    in its last digits, so the replay is then close, not exact)."""
    digest = (manifest.get("trajectory") or {}).get("digest")
    try:
        traj = for_run(load_trajectory(cfg.run.trajectory, cfg.run.alignment, cfg.run.max_fit_residual_m,
                                       closure_tolerance(cfg)),
                       cfg)  # a road section as the run brought it onto the floor
        if digest is None or traj.digest() == digest:
            return traj
    except TrajectoryError:
        pass
    csv_file = path / "trajectory.csv"
    if not csv_file.exists():
        raise ReplayError(f"session {path.name}: its trajectory {cfg.run.trajectory!r} is not "
                          f"the one it drove any more, and trajectory.csv is missing")
    notes.append("the trajectory is read from trajectory.csv (the configured one changed): the "
                 "start heading is rounded to 9 decimals")
    return load_trajectory(str(csv_file))


def _measurements(session: Session, frame: LocalFrame) -> list[Measurement]:
    cols = session.measurements
    e, n = cols["e_m"].tolist(), cols["n_m"].tolist()
    if not frame.identity:
        e = [v - frame.e_m for v in e]
        n = [v - frame.n_m for v in n]
    h = cols.get("h_m", np.zeros(len(e))).tolist()
    return [Measurement(t_meas_s=tm, t_arrival_s=ta, e_m=ee, n_m=nn, h_m=hh)
            for tm, ta, ee, nn, hh in zip(cols["t_meas_s"].tolist(),
                                          cols["t_arrival_s"].tolist(), e, n, h, strict=True)]


def _ops(session: Session, notes: list[str]) -> tuple[list[tuple], bool]:
    """The filter's calls in the run's order, and whether every cycle's positions were found."""
    s, mc = session.samples, session.measurements
    t_s = s["t_s"].tolist()
    vl, vr = s["v_left_mps"].tolist(), s["v_right_mps"].tolist()
    me, mn = s["meas_e_m"].tolist(), s["meas_n_m"].tolist()
    t_arr = mc["t_arrival_s"].tolist()
    e, n = mc["e_m"].tolist(), mc["n_m"].tolist()
    commands = [(float(ev["t_s"]), float(ev["v_left_mps"]), float(ev["v_right_mps"]))
                for ev in session.events if ev.get("type") == "command"]
    if not commands:
        start = next((ev["t_s"] for ev in session.events if ev.get("type") == "run_start"), 0.0)
        commands = [(float(start or 0.0), vl[0], vr[0])]
        notes.append("recorded before command events: the run's first command (taken as the "
                     "first cycle's) and the keep-alive re-sends are approximated or missing")
    ops: list[tuple] = []
    exact = True
    j = 0
    c = 0
    n_meas = len(t_arr)
    for k, t in enumerate(t_s):
        while c < len(commands) and commands[c][0] <= t:  # a keep-alive at t came first
            ops.append((COMMAND, *commands[c]))
            c += 1
        i0 = j
        while j < n_meas and t_arr[j] <= t:
            j += 1
        end = _block_end(i0, j, n_meas, e, n, me[k], mn[k])
        if end is None:
            exact = False
            end = max(j, min(i0 + 1, n_meas))
        j = end
        ops.append((CYCLE, t, i0, end, k))
        ops.append((COMMAND, t, vl[k], vr[k]))
    if j < n_meas:  # the cycle that ended the last lap: fused, no row
        ops.append((CYCLE, math.inf, j, n_meas, -1))
    if not exact:
        notes.append("some cycles' positions could not be matched to their samples.csv rows")
    return ops, exact


def _block_end(i0: int, greedy: int, n_meas: int, e, n, me: float, mn: float) -> int | None:
    """End of the cycle's positions: those arrived by its time (`greedy`), checked by its newest
    being the one its row names; a position stamped just before the cycle but polled in the next
    one (or just after, polled in this one) moves the end by one or two."""
    for end in (greedy, greedy - 1, greedy + 1, greedy - 2, greedy + 2):
        if i0 < end <= n_meas and e[end - 1] == me and n[end - 1] == mn:
            return end
    return None
