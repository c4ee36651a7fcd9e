"""The calibration drives run by the one control loop (`core.runner.loop.ControlLoop`).

`CalibrationRun` executes a plan of constant-p drives (`drives.plan_calibration`) as the lap run
executes its laps: the same read stage, loop guards (stop request and e-stop, lock lost, write
error, stale measurements, deadline), keepalive and safe stop (`_finish`), and the same session
format (its kind "calibration" in the manifest, samples.csv with the drive and p columns,
measurements.csv, an event per drive, raw logs with real instruments).

Each drive, in phases: the dozer put at its start pose by `reposition(pose)` (the simulator moves
the plant; on hardware the operator carries it and says so), **settle** (`SETTLE_S` stopped: the
last `REST_S` of positions at rest start the lag fit), **drive** (constant p until the planned
time, the prism near the floor edge, or the standard-error target reached: each a normal end of
the drive), **halt** (`HALT_S` stopped; after `HALT_GRACE_S` the dozer must stand still), then
the drive's fit. The guard stage of every cycle: the prism outside the calibration floor rectangle
(`[calibration] floor_*`), a frozen station, the dozer faster than its drive allows (`OverSpeed`,
a runaway track), the dozer moving while stopped (`StandingStill`):
each ends the calibration in the safety stop, status aborted, and no calibration is built.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from ..config import to_dict
from ..files import dumps_json
from ..interfaces import DozerError
from ..lab import Floor
from ..runner.guards import FloorRectangle, FrozenStation, OverSpeed, StandingStill
from ..runner.loop import ControlLoop
from ..runner.records import Stop
from ..session import (
    MEASUREMENT_COLUMN_INFO,
    MEASUREMENT_COLUMNS,
    MEASUREMENTS,
    SAMPLES,
    SUMMARY,
    SessionWriter,
    describe_columns,
    software_version,
)
from ..session.schema import CALIBRATION_SAMPLE_COLUMN_INFO, CALIBRATION_SAMPLE_COLUMNS, KIND_CALIBRATION
from ..trajectory.frame import LocalFrame
from ..vehicle import track_speeds_from_p
from .drives import FLOOR_MARGIN_M, REST_S, SETTLE_S, TargetCheck
from .fitting import build_calibration, process_drive
from .model import CalibrationError
from .store import calibration_to_dict

if TYPE_CHECKING:
    from pathlib import Path

    from ..config import Config
    from ..interfaces import Clock, Measurement, PositionSource, TrackCommandSink
    from .drives import PlannedDrive
    from .model import Calibration, DriveResult

HALT_S = 1.0  # stopped after each drive before its fit (the dozer coming to rest, watched)
HALT_GRACE_S = 0.5  # the actuator lag's share of it: from then on the dozer must stand still
STILL_TOLERANCE_M = 0.03  # how far a stopped dozer may seem to move (noise, the last of the lag)
SPEED_WINDOW_S = 1.0  # a driving dozer's speed measured over this long
SPEED_FACTOR, SPEED_MARGIN_MPS = 1.5, 0.02  # the fastest a drive may go: factor x planned + margin
REPORT_EVERY_S = 1.0  # a progress update with the drive's positions, this often while driving
POINTS_SHOWN = 600  # the drive's newest positions in each update

Progress = Callable[[dict], None]
Reposition = Callable[[tuple[float, float, float]], None]


class CalibrationRun(ControlLoop):
    """The calibration drives of `plan`, then their fit (`calibration`, None unless completed).

    reposition(prism_pose): puts the stopped dozer at a drive's start pose (E, N, heading);
    raising DozerError (the operator refused, or nobody can carry it) ends the run as stopped.
    progress(info): a dict per update (drive, drives, p, speed_mps, repeat, drive_fraction,
    total_fraction, message; xy and points while driving; result once fitted)."""

    def __init__(self, cfg: Config, plan: list[PlannedDrive], source: PositionSource,
                 sink: TrackCommandSink, clock: Clock, reposition: Reposition, name: str,
                 writer: SessionWriter | None = None, progress: Progress | None = None,
                 seed: int = 0) -> None:
        super().__init__(cfg, source, sink, clock, writer)
        self.plan = plan
        self.reposition = reposition
        self.name = name
        self.progress = progress or (lambda info: None)
        self._rng = np.random.default_rng(seed)
        self.lab = Floor.of(cfg)
        self.floor = FloorRectangle(self.lab.bounds, LocalFrame(), "the prism",
                                    "calibration floor rectangle",
                                    "[lab] floor_min_e_m .. floor_max_n_m")
        self.frozen = FrozenStation()
        self.still = StandingStill(STILL_TOLERANCE_M)
        self.speed = OverSpeed(SPEED_WINDOW_S)
        self._speed_limit_mps = 0.0
        self._deadline_reason = (f"the calibration drives took longer than "
                                 f"{cfg.run.max_duration_factor:.1f} x their planned time")
        self.results: list[DriveResult] = []
        self.calibration: Calibration | None = None
        self._total_s = sum(d.duration_s for d in plan) or 1.0
        self._done_s = 0.0
        self._index = -1  # the drive under way
        self._phase_name = ""  # settle / drive / halt
        self._times: list[float] = []  # the drive's positions for its fit
        self._pts: list[tuple[float, float]] = []
        self._t_moved = self._t_command = 0.0
        self._v = (0.0, 0.0)
        self._check: TargetCheck | None = None
        self._next_report = 0.0
        self._last_xy: tuple[float, float] | None = None
        self._drive_ends: list[str] = []  # why each drive ended
        self._rows_written = 0

    @property
    def drive(self) -> PlannedDrive:
        return self.plan[self._index]

    # ---- the run's frame ---------------------------------------------------------------------

    def _nominal_s(self) -> float:
        return sum(SETTLE_S + d.duration_s + HALT_S for d in self.plan)

    def _begin(self, t_start: float) -> None:
        if self.writer is not None:
            self.writer.update_manifest(late_limit_s=self._late_limit_s)
        self._event("run_start", t_start, run=KIND_CALIBRATION, drives=len(self.plan))

    def _start(self, t_start: float) -> Stop | None:
        self._stop_tracks(t_start)
        return self._next_drive(t_start)

    def _tally(self) -> dict:
        return {"drives_completed": self._done}

    def _summary(self) -> dict:
        return {"kind": KIND_CALIBRATION, "calibration": self.name,
                "drives_planned": len(self.plan), "drives_completed": self._done,
                "samples": self._rows_written,
                "drives": [{"drive": i + 1, "speed_mps": r.speed_mps, "p": r.p,
                            "repeat": r.repeat, "end": self._drive_ends[i], "kind": r.kind,
                            "kappa_1pm": r.kappa_1pm, "sigma_kappa_1pm": r.sigma_kappa,
                            "points": r.n_points}
                           for i, r in enumerate(self.results)]}

    # ---- the plan's timed steps ----------------------------------------------------------------

    def _step(self, now: float) -> Stop | None:
        if now < self._next_due_s:
            return None
        phase = self._phase_name
        if phase == "settle":
            self._begin_drive(now)
        elif phase == "drive":
            self._end_drive(now, "planned time")
        elif not self.still.watching and self._last_xy is not None:  # halt: now stand still
            self.still.watch(*self._last_xy)
            self._next_due_s = now + HALT_S - HALT_GRACE_S
        else:
            self.still.release()
            return self._fit(now) or self._next_drive(now)
        return None

    def _next_drive(self, now: float) -> Stop | None:
        """Put the dozer at the next drive's start pose and let it settle (or end the plan)."""
        if self._index + 1 >= len(self.plan):
            return self._complete(now)
        self._index += 1
        drive = self.drive
        t_asked = self.clock.now()
        try:
            self.reposition(drive.start_pose)
        except DozerError as exc:  # refused, or nobody there to carry the dozer
            return Stop("stopped", str(exc), "operator")
        t_moved = self.clock.now()
        self._deadline_s += t_moved - t_asked  # the operator's time is not the drives'
        self._last_arrival = t_moved  # positions from before the move do not count
        self._first = True
        self._t_moved = t_moved
        self._times, self._pts, self._last_xy = [], [], None
        self._phase_name = "settle"
        self._next_due_s = t_moved + SETTLE_S
        self._event("drive_start", t_moved, drive=drive.index + 1, p=drive.p,
                    speed_mps=drive.speed_mps, repeat=drive.repeat,
                    start_pose=list(drive.start_pose))
        return None

    def _begin_drive(self, now: float) -> None:
        drive = self.drive
        c = self.cfg.calibration
        v_l, v_r, _ = track_speeds_from_p(drive.speed_mps, drive.p,
                                          self.cfg.vehicle.max_track_speed_mps)
        self._v = (v_l, v_r)
        self._t_command = now
        earlier = [r for r in self.results if r.p == drive.p and r.speed_mps == drive.speed_mps]
        self._check = TargetCheck(self.cfg, drive, now, earlier) if c.stop_at_target else None
        self.still.release()
        self.speed.reset()
        self._speed_limit_mps = SPEED_FACTOR * drive.speed_mps + SPEED_MARGIN_MPS
        self._phase_name = "drive"
        self._next_due_s = now + drive.duration_s
        self._send(now, v_l, v_r)
        self._report(now)

    def _end_drive(self, now: float, why: str) -> None:
        """A normal end of the drive (planned time, floor edge, target): stop, then halt."""
        self._stop_tracks(now)
        self._drive_ends.append(why)
        self._done_s += self.drive.duration_s
        self._phase_name = "halt"
        self._next_due_s = now + HALT_GRACE_S
        self._event("drive_end", now, drive=self.drive.index + 1, end=why,
                    points=len(self._times), driven_s=now - self._t_command)

    def _fit(self, now: float) -> Stop | None:
        drive, c = self.drive, self.cfg.calibration
        try:
            result = process_drive(np.asarray(self._times), np.asarray(self._pts).reshape(-1, 2),
                                   drive.speed_mps, drive.p, self.cfg.vehicle.prism_offset_m,
                                   c.transient_length_m, rng=self._rng, repeat=drive.repeat,
                                   n_windows=c.windows, t_command_s=self._t_command)
        except CalibrationError as exc:
            return Stop("aborted", f"{exc}; tracks stopped", "fit")
        self.results.append(result)
        self._done += 1
        self._event("drive_fitted", now, drive=drive.index + 1, fit=result.kind,
                    kappa_1pm=result.kappa_1pm, sigma_kappa_1pm=result.sigma_kappa)
        self.progress({**self._info(1.0), "total_fraction": self._done_s / self._total_s,
                       "result": result,
                       "message": f"drive {drive.index + 1}/{len(self.plan)} fitted: "
                                  f"{result.kind}, kappa = {result.kappa_1pm:+.4f} 1/m"})
        return None

    def _complete(self, now: float) -> Stop:
        d = self.cfg.vehicle.prism_offset_m
        meta: dict = {"plan": [drive.__dict__ for drive in self.plan]}
        if self.writer is not None:  # the session this calibration came from
            meta["session"] = {"folder": self.writer.path.name, "id": self.writer.session_id}
        try:
            cal = build_calibration(self.name, self.results, instrument=self.source.identity(),
                                    vehicle={"track_gauge_m": self.cfg.vehicle.track_gauge_m,
                                             "prism_offset_m": d}, meta=meta)
        except CalibrationError as exc:
            return Stop("aborted", f"{exc}; tracks stopped", "fit")
        self.calibration = cal
        if self.writer is not None:
            self.writer.write_file("calibration.json",
                                   dumps_json(calibration_to_dict(cal), indent=2) + "\n")
        return Stop("completed", f"{self._done} calibration drives driven and fitted",
                    "plan done")

    # ---- one control cycle ---------------------------------------------------------------------

    def _cycle(self, now: float, meas: list[Measurement], late_s: float) -> Stop | None:
        """Stages: estimate (the fresh positions: after the move), guard (floor, frozen
        station, standing still), control and command (the drive's constant p; nothing while
        stopped), record (the sample row); then the drive's normal ends by position."""
        t_start = time.thread_time()
        io_s = 0.0
        if self.writer is not None:  # every position as received, before the move too
            t0 = time.thread_time()
            for m in meas:
                self.writer.measurement({
                    "t_meas_s": m.t_meas_s, "t_arrival_s": m.t_arrival_s, "e_m": m.e_m,
                    "n_m": m.n_m, "h_m": m.h_m, "instrument_time_ms": m.instrument_time_ms,
                    "rc": m.rc, "source": m.source})
            io_s += time.thread_time() - t0
        fresh = self._estimate(meas)
        if not fresh:  # the dozer was carried since: nothing to guard or record
            self._first = True
            return None
        m = fresh[-1]
        phase = self._phase_name
        stop = self._guard(m, phase == "drive")
        cmd = None
        if phase == "drive":  # also feeds the interface box's watchdog
            t0 = time.thread_time()
            cmd = self._send(now, *self._v)
            io_s += time.thread_time() - t0
        drive = self.drive
        row = {"t_s": now, "drive": drive.index + 1, "phase": phase, "p": drive.p,
               "speed_mps": drive.speed_mps, "meas_e_m": m.e_m, "meas_n_m": m.n_m,
               "v_left_mps": cmd.v_left_mps if cmd else 0.0,
               "v_right_mps": cmd.v_right_mps if cmd else 0.0,
               "u_left_v": cmd.u_left_v if cmd else None,
               "u_right_v": cmd.u_right_v if cmd else None,
               "meas_age_s": now - m.t_meas_s, "late_s": late_s}
        if late_s > self._late_limit_s:
            self._late["cycles"] += 1
        self._late["late_s"] = late_s
        self._compute.append(time.thread_time() - t_start - io_s)
        if self.writer is not None:
            self.writer.sample(row)
            self._rows_written += 1
        if stop is not None:
            return stop
        if phase == "drive":
            self._drive_progress(now)
        return None

    def _estimate(self, meas: list[Measurement]) -> list[Measurement]:
        """Stage estimate: the positions measured after the dozer was put at its start pose
        (a calibration fits the raw positions); those of the drive (and of its last REST_S at
        rest) kept for the fit."""
        fresh = [m for m in meas if m.t_meas_s > self._t_moved]
        if not fresh:
            return fresh
        if self._phase_name == "settle":
            since = max(self._t_moved, self._next_due_s - REST_S)
            kept = [m for m in fresh if m.t_meas_s > since]
            if not self.still.watching:
                self.still.watch(fresh[0].e_m, fresh[0].n_m)
        elif self._phase_name == "drive":
            kept = fresh
        else:
            kept = ()
        for m in kept:
            self._times.append(m.t_meas_s)
            self._pts.append((m.e_m, m.n_m))
        self._last_xy = (fresh[-1].e_m, fresh[-1].n_m)
        return fresh

    def _guard(self, m: Measurement, driving: bool) -> Stop | None:
        """Stage guard: each guard with its reason (the speed while driving, standing still
        while stopped)."""
        speed = (self.speed(m.t_meas_s, m.e_m, m.n_m, self._speed_limit_mps) if driving
                 else "")
        for guard, reason in ((self.floor, self.floor(m.e_m, m.n_m)),
                              (self.frozen, self.frozen(m.e_m, m.n_m, not self._tracks_stopped)),
                              (self.speed, speed), (self.still, self.still(m.e_m, m.n_m))):
            if reason:
                return Stop("aborted", reason + "; tracks stopped", guard.name)
        return None

    def _drive_progress(self, now: float) -> None:
        """The drive's normal ends by position (near the floor edge, the target reached), and
        its progress updates."""
        e, n = self._pts[-1] if self._pts else (None, None)
        if e is not None and not self.lab.contains(e, n, FLOOR_MARGIN_M / 2):
            self._end_drive(now, "floor edge")
        elif self._check is not None and self._check.reached(now, self._times, self._pts):
            self._end_drive(now, "target reached")
        elif now >= self._next_report:
            self._report(now)

    def _report(self, now: float) -> None:
        drive = self.drive
        frac = min(1.0, (now - self._t_command) / drive.duration_s) if drive.duration_s else 1.0
        self._next_report = now + REPORT_EVERY_S
        pts = list(self._pts[-POINTS_SHOWN:])
        self.progress({**self._info(frac),
                       "total_fraction": (self._done_s + frac * drive.duration_s) / self._total_s,
                       "points": len(pts), "xy": pts,
                       "message": f"drive {drive.index + 1}/{len(self.plan)}: p = {drive.p:g} "
                                  f"at {drive.speed_mps:.2f} m/s, repeat {drive.repeat}"})

    def _info(self, frac: float) -> dict:
        drive = self.drive
        return {"drive": drive.index + 1, "drives": len(self.plan), "p": drive.p,
                "speed_mps": drive.speed_mps, "repeat": drive.repeat, "drive_fraction": frac}


def open_calibration_session(sessions_dir: str | Path, cfg: Config, name: str,
                             plan: list[PlannedDrive], *, simulated: bool,
                             total_station: str = "sim", box_port: str | None = None,
                             label: str = "") -> SessionWriter:
    """The session folder of a calibration (kind "calibration"), before its instruments open
    (their raw logs go into it)."""
    manifest = {
        "kind": KIND_CALIBRATION,
        "label": label,
        "software": {"name": "dozer-tui", "version": software_version()},
        "host": socket.gethostname(),
        "mode": "simulator" if simulated else "hardware",
        "seed": cfg.run.seed,
        "sim_profile": cfg.run.sim_profile if simulated else None,
        "calibration": name,
        "drives_planned": len(plan),
        "plan": [drive.__dict__ for drive in plan],
        "total_station": total_station,
        "rc_port": box_port,
        "voltage_map": to_dict(cfg.voltage),
        "config": to_dict(cfg),
    }
    writer = SessionWriter(sessions_dir, label or f"calibration_{name}", manifest,
                           sample_columns=CALIBRATION_SAMPLE_COLUMNS)
    writer.update_manifest(
        files={SAMPLES: "loop samples, one row per control cycle of the drives",
               MEASUREMENTS: "raw total-station positions as received",
               "events.jsonl": "event log, one JSON object per line (a drive_start, drive_end "
                               "and drive_fitted per drive)",
               SUMMARY: "the drives: how each ended and its fitted curvature",
               "calibration.json": "the fitted calibration (once the drives are completed)"},
        columns={SAMPLES: describe_columns(CALIBRATION_SAMPLE_COLUMNS,
                                           CALIBRATION_SAMPLE_COLUMN_INFO),
                 MEASUREMENTS: describe_columns(MEASUREMENT_COLUMNS, MEASUREMENT_COLUMN_INFO)})
    return writer
