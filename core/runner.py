"""The experiment runner: drives N laps on a trajectory, one control cycle per new measurement.

The loop is clock-agnostic (virtual time in batch runs, real time with hardware or a speed factor
in the TUI) and cannot tell a simulated instrument from a real one. Every way out (laps done,
the end of an open path, stop request, e-stop, stale measurements, lock lost, the safety envelope,
exceptions) goes through `_finish`, which commands the tracks to stop first and then closes the
session with its status and reason.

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

import gc
import math
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .analysis import summary_from_columns
from .controllers import ControlInput, build_controller, control_period_s
from .numeric import wrap_pi
from .interfaces import InstrumentError, LockState
from .kalman import DozerFilter
from .trajectory.frame import MEASUREMENT_COORDINATES, SAMPLE_COORDINATES, LocalFrame
from .trajectory.geometry import SEGMENT_TYPES
from .trajectory.projection import Projector
from .vehicle import cg_from_prism, ideal_kappa_of_p, ideal_p_of_kappa

if TYPE_CHECKING:
    from .config import Config
    from .interfaces import Clock, Measurement, PositionSource, TrackCommand, TrackCommandSink, TruthProvider
    from .session import SessionWriter
    from .trajectory.path import Trajectory
    from .vehicle import KappaOfP, POfKappa


@dataclass(frozen=True)
class RunnerSnapshot:
    """What the UI shows; an immutable copy taken under the runner's lock."""

    t_s: float
    phase: str  # idle / running / stopping / completed / aborted
    lap: int
    laps_total: int
    segment: str
    station_m: float
    lat_dev_mm: float
    p: float
    v_left_mps: float
    v_right_mps: float
    meas_rate_hz: float
    meas_age_s: float
    lock_state: str
    filter_enabled: bool
    precontrol: bool
    clipped: bool
    lap_rms_mm: dict
    warnings: tuple[str, ...]
    reason: str
    path_e: tuple[float, ...] = ()
    path_n: tuple[float, ...] = ()
    dev_t: tuple[float, ...] = ()
    dev_mm: tuple[float, ...] = ()
    dozer_pose: tuple[float, float, float] | None = None
    effective_factor: float | None = None  # paced simulation: virtual s per wall s, recent
    speed_factor: float | None = None  # paced simulation: the maximum
    late_s: float = 0.0  # lateness of the last cycle's wake-up (real time), control-clock s
    late_cycles: int = 0  # cycles that woke more than half a measurement period late


@dataclass
class RunResult:
    status: str  # completed / stopped / aborted
    reason: str
    laps_completed: int
    cycles: int
    sim_time_s: float
    cycle_compute_s: list[float] = field(default_factory=list)
    lateness_s: list[float] = field(default_factory=list)


class Envelope:
    """The safety limits of one run and the per-cycle check (pure: the runner acts on the answer).

    The deviation is the controller's (`ctrl_lat_dev_mm`): the Kalman-filtered guided point's when
    the filter is on (less noisy than the measured one, so one outlier does not stop a run; a
    diverging filter is caught by the heading, floor and frozen checks), else the measured one.
    The heading is the filter's; without a filter, the chord of the measured path over the last
    `CHORD_M`. The floor check uses the measured guided point.
    """

    CHORD_M = 0.05
    FROZEN_REPEATS = 5  # identical positions in a row while commanded to move

    def __init__(self, cfg: Config, trajectory: Trajectory, frame: LocalFrame = LocalFrame()) -> None:
        r = cfg.run
        self.frame = frame  # the floor message names the file's coordinates
        self.max_dev_m = r.max_lateral_deviation_m
        self.max_heading_rad = r.max_heading_error_rad
        pts = trajectory.points(0.05)
        m = r.floor_margin_m
        self.floor = (float(pts["e_m"].min()) - m, float(pts["e_m"].max()) + m,
                      float(pts["n_m"].min()) - m, float(pts["n_m"].max()) + m)
        self._chord_from: tuple[float, float] | None = None
        self._chord_heading: float | None = None
        self._last_pos: tuple[float, float] | None = None
        self._repeats = 0

    def chord_heading(self, e_m: float, n_m: float) -> float | None:
        """Heading of the measured path over the last CHORD_M (None until that far)."""
        if self._chord_from is None:
            self._chord_from = (e_m, n_m)
        de, dn = e_m - self._chord_from[0], n_m - self._chord_from[1]
        if de * de + dn * dn >= self.CHORD_M ** 2:
            self._chord_heading = math.atan2(dn, de)
            self._chord_from = (e_m, n_m)
        return self._chord_heading

    def frozen(self, e_m: float, n_m: float, moving: bool) -> bool:
        self._repeats = self._repeats + 1 if (e_m, n_m) == self._last_pos and moving else 0
        self._last_pos = (e_m, n_m)
        return self._repeats >= self.FROZEN_REPEATS - 1

    def check(self, dev_m: float, heading_err_rad: float | None, e_m: float, n_m: float) -> str:
        """The reason for a safety stop, or "" while inside the envelope."""
        if abs(dev_m) > self.max_dev_m:
            return (f"safety stop: lateral deviation {dev_m * 1000:+.1f} mm beyond the limit "
                    f"{self.max_dev_m * 1000:.1f} mm ([run] max_lateral_deviation_m)")
        if heading_err_rad is not None and abs(heading_err_rad) > self.max_heading_rad:
            return (f"safety stop: heading error {heading_err_rad:+.3f} rad beyond the limit "
                    f"{self.max_heading_rad:.3f} rad ([run] max_heading_error_rad)")
        e0, e1, n0, n1 = self.floor
        if not (e0 <= e_m <= e1 and n0 <= n_m <= n1):
            fe, fn = self.frame.e_m, self.frame.n_m
            return (f"safety stop: the guided point ({fe + e_m:.3f}, {fn + n_m:.3f}) m left the "
                    f"floor rectangle E {fe + e0:.2f}..{fe + e1:.2f}, N {fn + n0:.2f}..{fn + n1:.2f} m "
                    f"(the path's extent plus [run] floor_margin_m)")
        return ""



class StopRequested(Exception):
    pass


class Runner:
    """Owns the control loop. `run()` blocks (call it from the control thread).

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
        self.cfg = cfg
        self.frame = LocalFrame(*trajectory.local_origin)
        trajectory = trajectory.to_local()
        self.traj = trajectory
        self._instruments_to_local = not (instruments_local or self.frame.identity)
        self._rows_to_file = not self.frame.identity
        self.source = source
        self.sink = sink
        self.clock = clock
        self.writer = writer
        # a summary-only writer keeps no measurement rows: they are neither built nor timed
        self._measurement_rows = writer is not None and getattr(writer, "per_cycle_files", True)
        self.truth = truth
        self.progress = progress or (lambda msg: None)
        gauge = cfg.controller.effective_gauge_m
        self.p_of_kappa = p_of_kappa or ideal_p_of_kappa(gauge)
        self.kappa_of_p = kappa_of_p or ideal_kappa_of_p(gauge)
        self.guided_offset_m = cfg.vehicle.prism_offset_m if trajectory.guided_point == "prism" else 0.0
        self.controller = build_controller(cfg, self.p_of_kappa, self.kappa_of_p, self.guided_offset_m)
        self._period_s = control_period_s(cfg)
        station = (cfg.total_station.station_e_m, cfg.total_station.station_n_m)
        if self._instruments_to_local:  # the configured station is in the instruments' frame
            station = (station[0] - self.frame.e_m, station[1] - self.frame.n_m)
        self.filter = (DozerFilter(cfg.filter, cfg.vehicle.prism_offset_m, self.kappa_of_p, station)
                       if cfg.filter.enabled else None)
        self._kappa_lookup = CurvatureLookup(trajectory)
        self.meas_projector = Projector(trajectory)
        self.ctrl_projector = Projector(trajectory)
        self.truth_projector = Projector(trajectory)
        # reentrant: batch mode's signal handler calls request_stop() in this very thread,
        # possibly while the loop holds the lock (in _record); a plain Lock deadlocks there
        self._lock = threading.RLock()
        self._sink_lock = threading.Lock()
        self._stop_request: tuple[str, str] | None = None
        self._phase = "idle"
        self._reason = ""
        self._live: dict = {}
        # the columns the summary needs, as written (repr floats read back exactly: the
        # summary from these equals the one recomputed from samples.csv, which a test checks)
        self._rows: dict[str, list] = {"lap": [], "segment": [], "lat_dev_mm": [],
                                       "true_lat_dev_mm": [], "late_s": []}
        self._last_cmd = (0.0, 0.0)
        self._last_send_t = -math.inf
        self._age = (0.0, math.inf)
        self._path = deque(maxlen=self.PATH_BUFFER)
        self._dev = deque(maxlen=self.PATH_BUFFER)
        self._arrivals = deque(maxlen=50)
        self._lap_sq = {s: [0.0, 0] for s in SEGMENT_TYPES}
        self.envelope = Envelope(cfg, trajectory, self.frame)
        # one pass is the lap on an open path
        self.laps_total = cfg.run.laps if trajectory.closed else 1
        self._progress_m = 0.0  # net forward progress of the measured point along the path
        self._prev_station: tuple[float, float, float] | None = None  # (station, e, n)
        self._late = {"late_s": 0.0, "cycles": 0}
        self._late_limit_s = 0.5 / cfg.total_station.rate_hz
        self._finished = threading.Event()
        self.result: RunResult | None = None

    # ---- commands from other threads -------------------------------------------------------

    def request_stop(self, reason: str = "stopped by the operator", status: str = "stopped") -> None:
        """Ask the loop to stop at its next iteration (thread-safe, non-blocking)."""
        with self._lock:
            if self._stop_request is None:
                self._stop_request = (status, reason)

    def estop(self, reason: str = "emergency stop") -> None:
        """Stop the tracks now, from any thread, then end the run (status aborted)."""
        self.request_stop(reason, status="aborted")
        with self._sink_lock:
            try:
                self.sink.stop_tracks(self.clock.now())
            except Exception:  # the loop's safe stop tries again
                pass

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

    def wait(self, timeout: float | None = None) -> bool:
        return self._finished.wait(timeout)

    def start_thread(self) -> threading.Thread:
        th = threading.Thread(target=self._run_quietly, name="control-loop", daemon=True)
        th.start()
        return th

    def _run_quietly(self) -> None:
        try:
            self.run()
        except Exception:
            pass  # recorded in the session and in self.result

    # ---- the loop --------------------------------------------------------------------------

    def _initial_snapshot(self) -> RunnerSnapshot:
        c = self.cfg
        return RunnerSnapshot(0.0, "idle", 0, self.laps_total, "", 0.0, math.nan, 100.0, 0.0, 0.0, 0.0,
                              math.inf, LockState.UNKNOWN, c.filter.enabled, c.controller.precontrol,
                              False, {}, (), "")

    def run(self) -> RunResult:
        # A full garbage collection scans every object of the process (numpy, scipy, a UI) with
        # the GIL held: tens of ms in the middle of a lap (measured 38 ms in batch, 50-150 ms
        # beside the TUI). Freezing what exists now takes it out of every collection during the
        # run; _finish unfreezes. No collection first: that would be the same full scan, at the
        # start (measured 40-120 ms, up to a tenth of a 4-lap batch run's CPU time); garbage
        # frozen with the rest is freed by the first full collection after the run.
        gc.freeze()
        cfg = self.cfg
        speed = cfg.run.speed_mps
        laps_total = self.laps_total
        t_start = self.clock.now()
        nominal_s = laps_total * self.traj.length_m / speed
        deadline_s = t_start + cfg.run.max_duration_factor * nominal_s + 10.0
        max_age_s = cfg.run.max_measurement_age_s
        grace_s = max_age_s + 2.0  # the first fix takes lock + latency
        keepalive_s, poll_s = cfg.run.command_keepalive_s, cfg.run.poll_period_s
        compute: list[float] = []
        lateness: list[float] = []
        state = {"laps_done": 0, "cycles": 0}
        last_arrival = t_start
        first = True

        def stop(status: str, reason: str, now: float) -> RunResult:
            return self._finish(status, reason, state["laps_done"], state["cycles"], now, compute,
                                lateness)

        self._phase = "running"
        if self.writer is not None:
            self.writer.update_manifest(late_limit_s=self._late_limit_s,
                                        local_origin_e_m=self.frame.e_m,
                                        local_origin_n_m=self.frame.n_m)
        self._event("run_start", t_start, laps=laps_total, speed_mps=speed)
        try:
            self.source.start(t_start)
            out = self.controller.straight_ahead(speed, self.traj.curvature_at(0.0))
            self._send(t_start, out.v_left_mps, out.v_right_mps, cause="run start")
            wake = t_start
            while True:
                now = self.clock.now()
                late_s = max(0.0, now - wake)
                lateness.append(late_s)
                with self._lock:
                    req = self._stop_request
                if req is not None:
                    return stop(req[0], req[1], now)
                meas = self.source.poll(now)
                if meas and self._instruments_to_local:
                    meas = [self.frame.measurement_to_local(m) for m in meas]
                if meas:
                    last_arrival = meas[-1].t_arrival_s
                    self._arrivals.append(now)
                    cycle = self._cycle(now, meas, speed, first, late_s)
                    compute.append(cycle["compute_s"])
                    first = False
                    state["cycles"] += 1
                    if cycle["laps_done"] > state["laps_done"]:
                        for done in range(state["laps_done"] + 1, cycle["laps_done"] + 1):
                            self._lap_end(done, now)
                        state["laps_done"] = cycle["laps_done"]
                        if state["laps_done"] >= laps_total:
                            if not self.traj.closed:
                                return stop("completed", "the end of the open path reached "
                                            "(one pass is the lap)", now)
                            return stop("completed", f"{laps_total} laps driven", now)
                        self.progress(f"lap {state['laps_done']} of {laps_total} done at "
                                      f"t = {now:.1f} s")
                    if cycle["envelope"]:
                        self.progress(cycle["envelope"])
                        return stop("aborted", cycle["envelope"] + "; tracks stopped", now)
                age = now - last_arrival
                limit = max_age_s + (grace_s if first else 0.0)
                if not first and self.source.lock_state() == LockState.LOST:
                    return stop("aborted", "the total station lost the prism; tracks stopped. "
                                "Check the line of sight to the prism, then start again", now)
                if self.writer is not None and self.writer.error:
                    return stop("aborted", f"the session files cannot be written "
                                f"({self.writer.error}); tracks stopped. "
                                f"{self.writer.error_advice}", now)
                if age > limit:
                    return stop("aborted", f"stale measurements: no position arrived for "
                                f"{age:.2f} s (limit {max_age_s:.2f} s); tracks "
                                "stopped. Check the prism's line of sight and the instrument "
                                "link, then start again", now)
                if now > deadline_s:
                    return stop("aborted", f"the laps took longer than "
                                f"{cfg.run.max_duration_factor:.1f} x their nominal time", now)
                self._age = (now, age)
                keepalive_at = self._last_send_t + keepalive_s
                if now >= keepalive_at:
                    # no position for a while: keep the interface box's watchdog fed with the
                    # last command (the stale check above stops the tracks if it goes on)
                    self._send(now, *self._last_cmd, cause="keep-alive")
                    keepalive_at = now + keepalive_s
                hint = self.source.next_arrival_hint(now)
                wake = now + poll_s
                if hint is not None:
                    wake = max(now, min(hint, now + limit - age + 1e-6))
                wake = min(wake, max(now, keepalive_at))
                self.clock.sleep_until(wake)
        except Exception as exc:
            now = self.clock.now()
            if isinstance(exc, InstrumentError):  # a port gone, an instrument silent: its words
                stop("aborted", f"{exc}; tracks stopped", now)
            else:
                detail = "".join(traceback.format_exception_only(type(exc), exc)).strip()
                stop("aborted", f"error in the control loop: {detail}", now)
            raise

    def _cycle(self, now: float, meas: list[Measurement], speed: float, first: bool,
               late_s: float) -> dict:
        """One control cycle on the measurements that arrived. Returns the laps done, the
        envelope's stop reason ("" inside it) and the cycle's compute time `compute_s`: the CPU
        time of this thread (not how long it waited for the GIL while the session writer ran)
        less the sending of the command and the session rows. The sample row is handed to the
        writer last, after the clock is read: a clock read costs 1-4 us here."""
        t_start = time.thread_time()
        cfg = self.cfg
        io_s = 0.0
        flt = self.filter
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
                io_s += time.thread_time() - t0
        m = meas[-1]
        guided_prism = self.traj.guided_point == "prism"
        d = cfg.vehicle.prism_offset_m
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
        else:
            cp = mp
        kappa_ahead = self._kappa_lookup(cp.station_m + speed * cfg.controller.lookahead_s)
        if filt_pose is not None:
            cg_pose = filt_pose
            guided = (ce, cn)
        else:
            heading = cp.heading_rad  # no filter, no heading: the path's at the foot point
            guided = (me, mn)
            cg_pose = ((*cg_from_prism(me, mn, heading, d), heading) if guided_prism
                       else (me, mn, heading))
        out = self.controller.step(ControlInput.of(
            t_s=now, period_s=self._period_s, cg_pose=cg_pose, guided_e_m=guided[0],
            guided_n_m=guided[1], guided_offset_m=self.guided_offset_m, station_m=cp.station_m,
            lat_dev_m=cp.lat_dev_m, heading_err_rad=wrap_pi(cg_pose[2] - cp.heading_rad),
            kappa_1pm=self._kappa_lookup(cp.station_m), kappa_ahead_1pm=kappa_ahead,
            to_end_m=math.inf if self.traj.closed else self.traj.length_m - cp.station_m,
            speed_mps=speed, p_of_kappa=self.p_of_kappa, kappa_of_p=self.kappa_of_p,
            curvature_at=self._kappa_lookup, path_pose_at=self.traj.pose_at))
        t0 = time.thread_time()
        cmd = self._send(now, out.v_left_mps, out.v_right_mps)
        io_s += time.thread_time() - t0
        lap = laps_now + 1
        lat_dev_mm = mp.lat_dev_m * 1000.0
        row = {
            "t_s": now, "lap": lap, "segment": mp.segment, "station_m": mp.station_m,
            "meas_e_m": m.e_m, "meas_n_m": m.n_m, "lat_dev_mm": lat_dev_mm, "p": out.p,
            "p_ff": out.p_ff, "p_fb": out.p_fb, "v_left_mps": cmd.v_left_mps,
            "v_right_mps": cmd.v_right_mps, "u_left_v": cmd.u_left_v, "u_right_v": cmd.u_right_v,
            "ctrl_lat_dev_mm": cp.lat_dev_m * 1000.0, "meas_age_s": now - m.t_meas_s,
            "clipped": int(out.clipped), "late_s": late_s, **out.terms,
        }
        if filt_pose is not None:
            row.update(pred_cg_e_m=filt_pose[0], pred_cg_n_m=filt_pose[1],
                       pred_heading_rad=filt_pose[2], gate_accepted=int(bool(used)))
        if self.truth is not None:
            tr = self.truth.truth(m.t_meas_s)
            if self._instruments_to_local:
                tr = self.frame.truth_to_local(tr)
            tp = (self.truth_projector.update(tr.prism_e_m, tr.prism_n_m) if guided_prism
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
        if recorded and late_s > self._late_limit_s:
            self._late["cycles"] += 1
        self._late["late_s"] = late_s
        self._record(now, m, mp, out, row, lap, filt_pose)
        env = self.envelope
        if filt_pose is not None:
            heading = filt_pose[2]
        else:
            heading = env.chord_heading(m.e_m, m.n_m)
        heading_err = None if heading is None else wrap_pi(heading - cp.heading_rad)
        reason = env.check(cp.lat_dev_m, heading_err, me, mn)
        if not reason and env.frozen(m.e_m, m.n_m, moving=abs(sum(self._last_cmd)) > 1e-6):
            reason = (f"safety stop: the total station repeated one position "
                      f"{env.FROZEN_REPEATS} times while the dozer was commanded to move")
        compute_s = time.thread_time() - t_start - io_s
        if self.writer is not None and recorded:  # even summary-only: a writer may tally rows
            self.writer.sample(self.frame.row_to_file(row, SAMPLE_COORDINATES)
                               if self._rows_to_file else row)
        return {"laps_done": laps_now, "compute_s": compute_s, "envelope": reason}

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

    def _send(self, now: float, v_left: float, v_right: float, cause: str = "") -> TrackCommand:
        """Send a command (and give it to the filter). `cause`: a command no samples.csv row
        records (the run's first, a keep-alive), recorded as a `command` event instead, so that
        a replay of the filter (core.estimation) has every command the filter had."""
        with self._sink_lock:
            cmd = self.sink.send(now, v_left, v_right)
        self._last_cmd = (v_left, v_right)
        self._last_send_t = now
        if self.filter is not None:
            self.filter.command(now, cmd.v_left_mps, cmd.v_right_mps)
        if cause:
            self._event("command", now, cause=cause, v_left_mps=cmd.v_left_mps,
                        v_right_mps=cmd.v_right_mps)
        return cmd

    def _record(self, now, m, mp, out, row, lap, filt_pose) -> None:
        """Keep what the UI shows; the snapshot dataclass is only built when someone asks."""
        seg = mp.segment
        if lap != self._live.get("lap"):
            self._lap_sq = {s: [0.0, 0] for s in SEGMENT_TYPES}
        acc = self._lap_sq.setdefault(seg, [0.0, 0])
        acc[0] += row["lat_dev_mm"] ** 2
        acc[1] += 1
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
            late_cycles=self._late["cycles"])

    def _summary(self) -> dict:
        cols = {k: np.asarray(v) for k, v in self._rows.items()}
        if self.truth is None:
            del cols["true_lat_dev_mm"]
        return summary_from_columns(cols, self.cfg.run.excluded_laps, self._late_limit_s)

    def _lap_end(self, lap: int, now: float) -> None:
        # the writer records the lap_end event itself (and fsyncs): one event per lap
        if self.writer is not None:
            self.writer.lap_end(lap, now)

    def _event(self, kind: str, t_s: float, **fields) -> None:
        if self.writer is not None:
            self.writer.event(kind, t_s, **fields)

    def _finish(self, status: str, reason: str, laps_done: int, cycles: int, now: float,
                compute: list[float], lateness: list[float]) -> RunResult:
        """The one safe stop: tracks first, then the instrument, then the record."""
        self._phase = "stopping"
        errors = []
        with self._sink_lock:
            try:
                self.sink.stop_tracks(now)
                failure = getattr(self.sink, "stop_failure", None)  # a box that never raises
            except Exception as exc:
                failure = f"stopping the tracks failed: {exc}"
        if failure:  # then no reason may claim they were stopped
            reason = reason.replace("; tracks stopped", "")
            errors.append(failure)
        try:
            self.source.stop()
        except Exception as exc:
            errors.append(f"stopping the total station failed: {exc}")
        if errors:
            reason = reason + "; " + "; ".join(errors)
        self._event("run_end", now, status=status, reason=reason, laps_completed=laps_done)
        if self.writer is not None:
            try:
                self.writer.update_manifest(laps_completed=laps_done, cycles=cycles,
                                            late_cycles=self._late["cycles"])
                self.writer.close(status, reason, self._summary())
            except Exception as exc:  # the tracks are already stopped; say what was lost
                reason = reason + f"; closing the session failed: {exc}"
        with self._lock:
            self._phase = status
            self._reason = reason
        self.result = RunResult(status, reason, laps_done, cycles, now, compute, lateness)
        gc.unfreeze()
        self._finished.set()
        return self.result


class CurvatureLookup:
    """Curvature at a station from a 1 cm table: the control loop's fast path (scalar, O(1))."""

    STEP_M = 0.01

    def __init__(self, traj: Trajectory) -> None:
        pts = traj.points(self.STEP_M)
        self.s = pts["s_m"].tolist()
        self.k = pts["curvature_1pm"].tolist()
        self.length = traj.length_m
        self.closed = traj.closed
        self.step = self.s[1] - self.s[0] if len(self.s) > 1 else 1.0

    def __call__(self, s_m: float) -> float:
        if self.closed:
            s_m %= self.length
        i = int(s_m / self.step)
        if i < 0:
            return self.k[0]
        if i >= len(self.k) - 1:
            if not self.closed or i >= len(self.k):
                return self.k[-1]
            f = (s_m - self.s[-1]) / (self.length - self.s[-1])
            return self.k[-1] + f * (self.k[0] - self.k[-1])
        f = (s_m - self.s[i]) / (self.s[i + 1] - self.s[i])
        return self.k[i] + f * (self.k[i + 1] - self.k[i])

