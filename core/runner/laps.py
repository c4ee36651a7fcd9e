"""The lap run: drives N laps on a trajectory, one control cycle per new measurement.

`Runner` is the lap kind of the one control loop (`core.runner.loop.ControlLoop`: the read stage,
the loop guards, the keepalive and the safe stop `_finish`). Its cycle, in named stages:
`_estimate` (the Kalman filter, the measured and the controlled guided point on the path, the laps
covered), `_guard` (the safety envelope), `_control` (the control law), `_command` (the track
speeds sent), `_record` (the sample row, the run's summary columns, what the UI shows). A guard
that trips ends the run after the cycle's row is recorded (the row that shows why); the laps done
end it as completed.

The safety envelope, checked every control cycle (see `Envelope`): |lateral deviation| beyond
`[run] max_lateral_deviation_m`, heading error beyond `[run] max_heading_error_rad`, the guided point
outside the floor rectangle (the path's bounding box grown by `[run] floor_margin_m`), and a total
station that repeats one position while the dozer is commanded to move. A lap counts only once the
path's length has been covered forwards (net progress along the path, each cycle's step bounded by
how far the measured point really moved), not merely when the station wraps; on an open path one
pass is the lap and the run completes at its end.

Frames: the loop, the filter, the controller and the simulator compute in the trajectory's local
frame (`core.trajectory.frame`: origin (0, 0) on the lab floor, the start rounded to whole metres
in projected coordinates). Real instruments report in the file's frame and their positions are
moved to the local frame as they arrive; the rows of samples.csv and measurements.csv are moved
back as they are written, so the session files are in the file's frame.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from ..analysis import summary_from_columns
from ..controllers import ControlInput, build_controller, control_period_s
from ..interfaces import LockState
from ..kalman import DozerFilter
from ..numeric import wrap_pi
from ..trajectory.frame import MEASUREMENT_COORDINATES, SAMPLE_COORDINATES, LocalFrame
from ..trajectory.geometry import SEGMENT_TYPES
from ..trajectory.tracking import Projector
from ..vehicle import cg_from_prism, ideal_kappa_of_p, ideal_p_of_kappa
from .curvature import CurvatureLookup
from .envelope import Envelope
from .loop import ControlLoop
from .records import RunnerSnapshot, Stop

if TYPE_CHECKING:
    from ..config import Config
    from ..interfaces import Clock, Measurement, PositionSource, TrackCommand, TrackCommandSink, TruthProvider
    from ..session import SessionWriter
    from ..trajectory.path import Trajectory
    from ..vehicle import KappaOfP, POfKappa


class _Estimate:
    """What the estimate stage knows after a cycle's positions: the newest measurement `m`,
    whether the filter's gate accepted it (`used`), the measured guided point (`me`, `mn`) and its
    projection `mp`, the controlled one's projection `cp`, the filter's pose at the cycle time,
    the CG pose and guided point the controller gets, and the laps covered."""

    __slots__ = ("m", "used", "me", "mn", "mp", "cp", "filt_pose", "cg_pose", "guided", "laps")

    def __init__(self, m, used, me, mn, mp, cp, filt_pose, cg_pose, guided, laps) -> None:
        self.m, self.used, self.me, self.mn, self.mp, self.cp = m, used, me, mn, mp, cp
        self.filt_pose, self.cg_pose, self.guided, self.laps = filt_pose, cg_pose, guided, laps


class Runner(ControlLoop):
    """The lap run. `run()` blocks (call it from the control thread).

    trajectory: in the file's frame; `traj` is it in the local frame, `frame` the conversion.
    instruments_local: the source (and truth) report in the local frame, as the simulator built
    at the local start pose does; real instruments report in the file's frame (the default)."""

    PATH_BUFFER = 4000

    def __init__(self, cfg: Config, trajectory: Trajectory, source: PositionSource,
                 sink: TrackCommandSink, clock: Clock, writer: SessionWriter | None = None,
                 truth: TruthProvider | None = None,
                 p_of_kappa: POfKappa | None = None,
                 kappa_of_p: KappaOfP | None = None,
                 progress: Callable[[str], None] | None = None,
                 instruments_local: bool = False) -> None:
        super().__init__(cfg, source, sink, clock, writer)
        self.frame = LocalFrame(*trajectory.local_origin)
        trajectory = trajectory.to_local()
        self.traj = trajectory
        self._instruments_to_local = not (instruments_local or self.frame.identity)
        self._rows_to_file = not self.frame.identity
        # a summary-only writer keeps no measurement rows: they are neither built nor timed
        self._measurement_rows = writer is not None and getattr(writer, "per_cycle_files", True)
        self.truth = truth
        self.progress = progress or (lambda msg: None)
        gauge = cfg.controller.effective_gauge_m
        self.p_of_kappa = p_of_kappa or ideal_p_of_kappa(gauge)
        self.kappa_of_p = kappa_of_p or ideal_kappa_of_p(gauge)
        self._guided_prism = trajectory.guided_point == "prism"
        self.guided_offset_m = cfg.vehicle.prism_offset_m if self._guided_prism else 0.0
        self.controller = build_controller(cfg, self.p_of_kappa, self.kappa_of_p, self.guided_offset_m)
        self._period_s = control_period_s(cfg)
        self._speed = cfg.run.speed_mps
        station = (cfg.total_station.station_e_m, cfg.total_station.station_n_m)
        if self._instruments_to_local:  # the configured station is in the instruments' frame
            station = (station[0] - self.frame.e_m, station[1] - self.frame.n_m)
        self.filter = (DozerFilter(cfg.filter, cfg.vehicle.prism_offset_m, self.kappa_of_p, station)
                       if cfg.filter.enabled else None)
        self._kappa_lookup = CurvatureLookup(trajectory)
        self.meas_projector = Projector(trajectory)
        self.ctrl_projector = Projector(trajectory)
        self.truth_projector = Projector(trajectory)
        self._live: dict = {}
        # the columns the summary needs, as written (repr floats read back exactly: the
        # summary from these equals the one recomputed from samples.csv, which a test checks)
        self._rows: dict[str, list] = {"lap": [], "segment": [], "lat_dev_mm": [],
                                       "true_lat_dev_mm": [], "late_s": [], "station_m": []}
        self._path = deque(maxlen=self.PATH_BUFFER)
        self._dev = deque(maxlen=self.PATH_BUFFER)
        self._lap_sq = {s: [0.0, 0] for s in SEGMENT_TYPES}
        self._lap_panel = (0, False)  # (the lap the panel sums, whether it is finished)
        self.envelope = Envelope(cfg, trajectory, self.frame)
        # one pass is the lap on an open path
        self.laps_total = cfg.run.laps if trajectory.closed else 1
        self._progress_m = 0.0  # net forward progress of the measured point along the path
        self._prev_station: tuple[float, float, float] | None = None  # (station, e, n)
        self._deadline_reason = (f"the laps took longer than {cfg.run.max_duration_factor:.1f} x "
                                 f"their nominal time")
        self._io_s = 0.0  # a cycle's time in sending and handing rows to the writer

    # ---- what the UI reads -------------------------------------------------------------------

    def seconds_since_cycle(self) -> float | None:
        """Control-clock seconds since the last control cycle (None before the first). Cheap
        and lock-free: a UI uses it to put its redraws in the quiet time right after a cycle."""
        t_s = self._live.get("t_s")
        now = getattr(self.clock, "interpolated_now", self.clock.now)()
        return None if t_s is None else now - t_s

    def snapshot(self) -> RunnerSnapshot:
        with self._lock:
            snap = self._build_snapshot()
            path = tuple(self._path)
            dev = tuple(self._dev)
        if path:
            pe, pn = zip(*path)
        else:
            pe = pn = ()
        if dev:
            dt, dm = zip(*dev)
        else:
            dt = dm = ()
        return RunnerSnapshot(**{**snap.__dict__, "path_e": pe, "path_n": pn, "dev_t": dt, "dev_mm": dm})

    def _initial_snapshot(self) -> RunnerSnapshot:
        c = self.cfg
        return RunnerSnapshot(0.0, "idle", 0, self.laps_total, "", 0.0, math.nan, 100.0, 0.0, 0.0, 0.0,
                              math.inf, LockState.UNKNOWN, c.filter.enabled, c.controller.precontrol,
                              False, {}, (), "")


    # ---- the run's frame: start and end ------------------------------------------------------

    def _nominal_s(self) -> float:
        return self.laps_total * self.traj.length_m / self._speed

    def _begin(self, t_start: float) -> None:
        if self.writer is not None:
            self.writer.update_manifest(late_limit_s=self._late_limit_s,
                                        local_origin_e_m=self.frame.e_m,
                                        local_origin_n_m=self.frame.n_m)
        self._event("run_start", t_start, laps=self.laps_total, speed_mps=self._speed)

    def _start(self, t_start: float) -> None:
        out = self.controller.straight_ahead(self._speed, self.traj.curvature_at(0.0))
        self._send(t_start, out.v_left_mps, out.v_right_mps, cause="run start")

    # ---- one control cycle -------------------------------------------------------------------

    def _cycle(self, now: float, meas: list[Measurement], late_s: float) -> Stop | None:
        """One control cycle on the measurements that arrived: the laps done or a guard's stop,
        else None. Its compute time (appended to `_compute`) is the CPU time of this thread (not
        how long it waited for the GIL while the session writer ran) less the sending of the
        command and the session rows. The sample row is handed to the writer last, after the
        clock is read: a clock read costs 1-4 us here."""
        t_start = time.thread_time()
        self._io_s = 0.0
        est = self._estimate(now, meas)
        danger = self._guard(est)
        out = self._control(now, est)
        cmd = self._command(now, out)
        row = self._record(now, est, out, cmd, late_s)
        self._compute.append(time.thread_time() - t_start - self._io_s)
        if row is not None:  # even summary-only: a writer may tally rows
            self.writer.sample(self.frame.row_to_file(row, SAMPLE_COORDINATES)
                               if self._rows_to_file else row)
        done = self._laps_done(now, est.laps)
        if done is None and danger is not None:
            self.progress(danger.reason.removesuffix("; tracks stopped"))
            return danger
        return done

    def _estimate(self, now: float, meas: list[Measurement]) -> _Estimate:
        """Stage estimate: fuse the positions (and record them), then the measured guided point
        on the path (what the RMS tables report), the filtered one the controller acts on, and
        the laps covered."""
        flt = self.filter
        used = None
        for m in meas:
            used = None
            if flt is not None:
                if not flt.initialised:
                    flt.initialise(m, self.traj.pose_at(self.meas_projector.station_m)[2])
                    used = True
                else:
                    used = flt.update(m)
            if self._measurement_rows:
                t0 = time.thread_time()
                meas_row = {
                    "t_meas_s": m.t_meas_s, "t_arrival_s": m.t_arrival_s, "e_m": m.e_m,
                    "n_m": m.n_m, "h_m": m.h_m, "instrument_time_ms": m.instrument_time_ms,
                    "rc": m.rc, "source": m.source}
                if flt is not None:  # the filtered prism at this epoch, after fusing it
                    fe, fn = flt.prism_of(flt.predict_to(m.t_meas_s))
                    meas_row.update(filt_prism_e_m=fe, filt_prism_n_m=fn,
                                    gate_accepted=int(bool(used)))
                self.writer.measurement(self.frame.row_to_file(meas_row, MEASUREMENT_COORDINATES)
                                        if self._rows_to_file else meas_row)
                self._io_s += time.thread_time() - t0
        m = meas[-1]
        guided_prism = self._guided_prism
        d = self.cfg.vehicle.prism_offset_m
        filt_pose = flt.predict_to(now) if flt is not None else None
        if guided_prism:
            me, mn = m.e_m, m.n_m
        else:
            # the measured prism back to the CG along the heading: the filter's at the epoch of
            # the measurement, without a filter the path's at the last station
            heading = (flt.predict_to(m.t_meas_s)[2] if flt is not None
                       else self.traj.pose_at(self.meas_projector.station_m)[2])
            me, mn = cg_from_prism(m.e_m, m.n_m, heading, d)
        # mp: the measured guided point (what the RMS tables report); cp: what the PID acts on
        mp = self.meas_projector.update(me, mn)
        laps_now = self._laps_covered(mp.station_m, me, mn)
        if filt_pose is not None:
            ce, cn = flt.prism_of(filt_pose) if guided_prism else filt_pose[:2]
            cp = self.ctrl_projector.update(ce, cn)
            cg_pose = filt_pose
            guided = (ce, cn)
        else:
            cp = mp
            heading = cp.heading_rad  # no filter, no heading: the path's at the foot point
            guided = (me, mn)
            cg_pose = ((*cg_from_prism(me, mn, heading, d), heading) if guided_prism
                       else (me, mn, heading))
        return _Estimate(m, used, me, mn, mp, cp, filt_pose, cg_pose, guided, laps_now)

    def _guard(self, est: _Estimate) -> Stop | None:
        """Stage guard: the safety envelope on this estimate (deviation, heading, floor, frozen
        station), each guard with its reason. Acted on once the cycle is recorded."""
        env = self.envelope
        cp, m = est.cp, est.m
        reason = env.deviation(cp.lat_dev_m)
        if reason:
            return Stop("aborted", reason + "; tracks stopped", env.deviation.name)
        heading = est.filt_pose[2] if est.filt_pose is not None else env.chord_heading(m.e_m, m.n_m)
        reason = env.heading(None if heading is None else wrap_pi(heading - cp.heading_rad))
        if reason:
            return Stop("aborted", reason + "; tracks stopped", env.heading.name)
        reason = env.on_floor(est.me, est.mn)
        if reason:
            return Stop("aborted", reason + "; tracks stopped", env.on_floor.name)
        # the positions come from the last command's motion
        reason = env.frozen_station(m.e_m, m.n_m, abs(sum(self._last_cmd)) > 1e-6)
        if reason:
            return Stop("aborted", reason + "; tracks stopped", env.frozen_station.name)
        return None

    def _control(self, now: float, est: _Estimate):
        """Stage control: the control law's output for this estimate."""
        cp, cg_pose, guided = est.cp, est.cg_pose, est.guided
        speed = self._speed
        lookup = self._kappa_lookup
        return self.controller.step(ControlInput.of(
            t_s=now, period_s=self._period_s, cg_pose=cg_pose, guided_e_m=guided[0],
            guided_n_m=guided[1], guided_offset_m=self.guided_offset_m, station_m=cp.station_m,
            lat_dev_m=cp.lat_dev_m, heading_err_rad=wrap_pi(cg_pose[2] - cp.heading_rad),
            kappa_1pm=lookup(cp.station_m),
            kappa_ahead_1pm=lookup(cp.station_m + speed * self.cfg.controller.lookahead_s),
            to_end_m=math.inf if self.traj.closed else self.traj.length_m - cp.station_m,
            speed_mps=speed, p_of_kappa=self.p_of_kappa, kappa_of_p=self.kappa_of_p,
            curvature_at=lookup, path_pose_at=self.traj.pose_at))

    def _command(self, now: float, out) -> TrackCommand:
        """Stage command: the track speeds to the interface box (timed apart from the compute)."""
        t0 = time.thread_time()
        cmd = self._send(now, out.v_left_mps, out.v_right_mps)
        self._io_s += time.thread_time() - t0
        return cmd

    def _record(self, now: float, est: _Estimate, out, cmd: TrackCommand,
                late_s: float) -> dict | None:
        """Stage record: the sample row (None for the cycle that ends the last lap, which is not
        a row), the summary's columns, the late-cycle count and what the UI shows."""
        m, mp, filt_pose, laps_now = est.m, est.mp, est.filt_pose, est.laps
        lap = laps_now + 1
        lat_dev_mm = mp.lat_dev_m * 1000.0
        row = {
            "t_s": now, "lap": lap, "segment": mp.segment, "station_m": mp.station_m,
            "meas_e_m": m.e_m, "meas_n_m": m.n_m, "lat_dev_mm": lat_dev_mm, "p": out.p,
            "p_ff": out.p_ff, "p_fb": out.p_fb, "v_left_mps": cmd.v_left_mps,
            "v_right_mps": cmd.v_right_mps, "u_left_v": cmd.u_left_v, "u_right_v": cmd.u_right_v,
            "ctrl_lat_dev_mm": est.cp.lat_dev_m * 1000.0, "meas_age_s": now - m.t_meas_s,
            "clipped": int(out.clipped), "late_s": late_s, **out.terms,
        }
        if filt_pose is not None:
            row.update(pred_cg_e_m=filt_pose[0], pred_cg_n_m=filt_pose[1],
                       pred_heading_rad=filt_pose[2], gate_accepted=int(bool(est.used)))
        if self.truth is not None:
            tr = self.truth.truth(m.t_meas_s)
            if self._instruments_to_local:
                tr = self.frame.truth_to_local(tr)
            tp = (self.truth_projector.update(tr.prism_e_m, tr.prism_n_m) if self._guided_prism
                  else self.truth_projector.update(tr.cg_e_m, tr.cg_n_m))
            row.update(true_e_m=tr.prism_e_m, true_n_m=tr.prism_n_m,
                       true_lat_dev_mm=tp.lat_dev_m * 1000.0)
        recorded = laps_now < self.laps_total  # the cycle that ends the last lap is not a row
        if self.writer is not None and recorded:
            self._rows["lap"].append(lap)
            self._rows["segment"].append(mp.segment)
            self._rows["lat_dev_mm"].append(lat_dev_mm)
            self._rows["true_lat_dev_mm"].append(row.get("true_lat_dev_mm", math.nan))
            self._rows["late_s"].append(late_s)
            self._rows["station_m"].append(mp.station_m)
        if recorded and late_s > self._late_limit_s:
            self._late["cycles"] += 1
        self._late["late_s"] = late_s
        self._update_live(now, m, mp, out, row, lap, filt_pose, recorded)
        return row if self.writer is not None and recorded else None

    def _laps_done(self, now: float, laps_now: int) -> Stop | None:
        """A lap_end event per lap newly covered; the run's end once all are."""
        if laps_now <= self._done:
            return None
        for done in range(self._done + 1, laps_now + 1):
            self._lap_end(done, now)
        self._done = laps_now
        if laps_now >= self.laps_total:
            if not self.traj.closed:
                return Stop("completed", "the end of the open path reached (one pass is the lap)",
                            "end of the open path")
            return Stop("completed", f"{self.laps_total} laps driven", "laps done")
        self.progress(f"lap {laps_now} of {self.laps_total} done at t = {now:.1f} s")
        return None

    def _laps_covered(self, station_m: float, e_m: float, n_m: float) -> int:
        """Laps (passes, on an open path) whose length the measured point has covered forwards.

        Net progress along the path: each cycle's station step, unwrapped over the end of a closed
        path and bounded by how far the measured point moved (a projection that jumps to another
        branch, as on an out-and-back path, gains nothing)."""
        length = self.traj.length_m
        prev = self._prev_station
        self._prev_station = (station_m, e_m, n_m)
        if prev is not None:
            ds = station_m - prev[0]
            if self.traj.closed:
                if ds < -0.5 * length:
                    ds += length
                elif ds > 0.5 * length:
                    ds -= length
            bound = 1.5 * math.hypot(e_m - prev[1], n_m - prev[2]) + 0.005
            self._progress_m += max(-bound, min(bound, ds))
        covered = int((self._progress_m + 0.01 * length) // length)
        if self.traj.closed:
            return max(0, min(self.meas_projector.laps_completed, covered))
        return 1 if station_m >= length - 0.02 and covered >= 1 else 0

    def _update_live(self, now, m, mp, out, row, lap, filt_pose, recorded: bool) -> None:
        """Keep what the UI shows; the snapshot dataclass is only built when someone asks.

        The lap panel sums the rows of one lap as Table 2 does (core.analysis: the rows of that
        lap, NaN deviations left out): the cycle that ends the last lap is no row, so it neither
        starts a new lap's sums nor counts; the panel then shows the lap just finished."""
        seg = mp.segment
        dev = row["lat_dev_mm"]
        if recorded:
            if lap != self._lap_panel[0]:
                self._lap_sq = {s: [0.0, 0] for s in SEGMENT_TYPES}
                self._lap_panel = (lap, False)
            if math.isfinite(dev):
                acc = self._lap_sq.setdefault(seg, [0.0, 0])
                acc[0] += dev ** 2
                acc[1] += 1
        else:
            self._lap_panel = (self._lap_panel[0], True)
        with self._lock:
            self._path.append((m.e_m, m.n_m))
            self._dev.append((now, row["lat_dev_mm"]))
            self._live = {"t_s": now, "lap": lap, "segment": seg, "station_m": mp.station_m,
                          "lat_dev_mm": row["lat_dev_mm"], "p": out.p,
                          "v_left_mps": row["v_left_mps"], "v_right_mps": row["v_right_mps"],
                          "meas_age_s": now - m.t_meas_s, "clipped": out.clipped,
                          "dozer_pose": filt_pose}

    def _build_snapshot(self) -> RunnerSnapshot:
        """Called under self._lock."""
        live = self._live
        if not live:
            base = self._initial_snapshot()
            return RunnerSnapshot(**{**base.__dict__, "phase": self._phase, "reason": self._reason,
                                     "t_s": self._age[0], "meas_age_s": self._age[1]})
        lap_rms = {s: math.sqrt(v[0] / v[1]) if v[1] else None for s, v in self._lap_sq.items()}
        tot_n = sum(v[1] for v in self._lap_sq.values())
        lap_rms["total"] = (math.sqrt(sum(v[0] for v in self._lap_sq.values()) / tot_n)
                            if tot_n else None)
        rate = 0.0
        if len(self._arrivals) > 1:
            span = self._arrivals[-1] - self._arrivals[0]
            rate = (len(self._arrivals) - 1) / span if span > 0 else 0.0
        lock = self.source.lock_state()
        t_s, age = max(live["t_s"], self._age[0]), self._age[1]
        warnings = []
        if lock not in (LockState.LOCKED, LockState.UNKNOWN):
            warnings.append(f"LOCK {lock.upper()}")
        if age > self.cfg.run.max_measurement_age_s / 2:
            warnings.append(f"STALE position: {age:.1f} s old")
        if live["clipped"]:
            warnings.append("CLIPPING at the maximum track speed or the p limits")
        late_s = self._late["late_s"]
        if late_s > self._late_limit_s:
            warnings.append(f"LATE cycle: woke {late_s * 1000:.0f} ms late (over half a period)")
        return RunnerSnapshot(
            t_s, self._phase, live["lap"], self.laps_total, live["segment"], live["station_m"],
            live["lat_dev_mm"], live["p"], live["v_left_mps"], live["v_right_mps"], rate, age, lock,
            self.filter is not None, self.cfg.controller.precontrol, live["clipped"], lap_rms,
            tuple(warnings), self._reason, dozer_pose=live["dozer_pose"],
            effective_factor=getattr(self.clock, "effective_factor", None),
            speed_factor=getattr(self.clock, "speed_factor", None), late_s=late_s,
            late_cycles=self._late["cycles"], lap_rms_lap=self._lap_panel[0],
            lap_rms_finished=self._lap_panel[1])


    def _summary(self) -> dict:
        cols = {k: np.asarray(v) for k, v in self._rows.items()}
        if self.truth is None:
            del cols["true_lat_dev_mm"]
        # an open path leaves out its run-in instead of its only lap (core.analysis)
        run_in_m = None if self.traj.closed else self.cfg.run.run_in_m
        return summary_from_columns(cols, self.cfg.run.excluded_laps, self._late_limit_s,
                                    run_in_m=run_in_m)

    def _lap_end(self, lap: int, now: float) -> None:
        # the writer records the lap_end event itself (and fsyncs): one event per lap
        if self.writer is not None:
            self.writer.lap_end(lap, now)
