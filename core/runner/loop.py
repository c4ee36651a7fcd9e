"""The one control loop: every run, laps or calibration drives, goes round `ControlLoop.run`.

Each pass: the stop request (`guards.stop_request`), then the stage **read** (poll the total
station), and when positions arrived one control cycle (`_cycle`: the stages **estimate**,
**guard**, **control**, **command** and **record**, which a run kind supplies), then the loop
guards (`guards.LOOP_GUARDS`: lock lost, write error, stale measurements, deadline), the plan's
timed steps (`_step`: a calibration's settle and drive times), the keepalive command and the
sleep until the next position is due. Every way out (a guard, the plan's end, an exception) goes
through `_finish`, the one safe stop: the tracks first, then the instrument, then the record.

The loop is clock-agnostic (virtual time in batch runs, real time with hardware or a speed factor
in the TUI) and cannot tell a simulated instrument from a real one.
"""

from __future__ import annotations

import gc
import math
import threading
import traceback
from collections import deque
from typing import TYPE_CHECKING

from ..controllers import ControlLawError
from ..interfaces import InstrumentError
from .guards import LOOP_GUARDS, stop_request
from .records import RunResult, Stop

if TYPE_CHECKING:
    from ..config import Config
    from ..interfaces import Clock, Measurement, PositionSource, TrackCommand, TrackCommandSink
    from ..session import SessionWriter


class StopRequested(Exception):
    pass


class ControlLoop:
    """The loop, its guards and its safe stop; `run()` blocks (call it from the control thread).

    A run kind (`core.runner.Runner`: laps; `core.calibration.procedure.CalibrationRun`: constant-p
    drives) supplies `_nominal_s`, `_begin`, `_start`, `_cycle`, `_summary` and `_tally`, and may
    supply `_step` (timed steps of its plan; `_next_due_s` is when the next is due)."""

    guards = LOOP_GUARDS

    def __init__(self, cfg: Config, source: PositionSource, sink: TrackCommandSink, clock: Clock,
                 writer: SessionWriter | None = None) -> None:
        self.cfg = cfg
        self.source = source
        self.sink = sink
        self.clock = clock
        self.writer = writer
        self.filter = None  # a Kalman filter told every command (lap runs)
        self._instruments_to_local = False  # positions moved to a local frame as they arrive
        # reentrant: batch mode's signal handler calls request_stop() in this very thread,
        # possibly while the loop holds the lock (in _record); a plain Lock deadlocks there
        self._lock = threading.RLock()
        self._sink_lock = threading.Lock()
        self._stop_request: tuple[str, str] | None = None
        self._phase = "idle"
        self._reason = ""
        self._last_cmd = (0.0, 0.0)
        self._last_send_t = -math.inf
        self._tracks_stopped = False  # commanded to stop (a calibration between its drives)
        self._age = (0.0, math.inf)
        self._arrivals: deque = deque(maxlen=50)
        self._late = {"late_s": 0.0, "cycles": 0}
        self._late_limit_s = 0.5 / cfg.total_station.rate_hz
        self.max_age_s = cfg.run.max_measurement_age_s
        # what the loop guards read (set each pass)
        self._first = True  # no position yet (the first fix takes lock + latency)
        self._last_arrival = 0.0
        self.age_s = 0.0
        self.age_limit_s = math.inf
        self._deadline_s = math.inf
        self._deadline_reason = ""
        self._next_due_s = math.inf  # the plan's next timed step
        self._done = 0  # laps, or drives
        self._cycles = 0
        self._compute: list[float] = []
        self._lateness: list[float] = []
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

    def run(self) -> RunResult:
        # A full garbage collection scans every object of the process (numpy, scipy, a UI) with
        # the GIL held: tens of ms in the middle of a lap (measured 38 ms in batch, 50-150 ms
        # beside the TUI). Freezing what exists now takes it out of every collection during the
        # run; _finish unfreezes. No collection first: that would be the same full scan, at the
        # start (measured 40-120 ms, up to a tenth of a 4-lap batch run's CPU time); garbage
        # frozen with the rest is freed by the first full collection after the run.
        gc.freeze()
        run_cfg = self.cfg.run
        t_start = self.clock.now()
        self._deadline_s = t_start + run_cfg.max_duration_factor * self._nominal_s() + 10.0
        grace_s = self.max_age_s + 2.0  # the first fix takes lock + latency
        keepalive_s, poll_s = run_cfg.command_keepalive_s, run_cfg.poll_period_s
        guards = self.guards
        lateness = self._lateness
        self._last_arrival = t_start
        self._phase = "running"
        self._begin(t_start)
        now = t_start
        try:
            self.source.start(t_start)
            stop = self._start(t_start)
            wake = t_start
            while stop is None:
                now = self.clock.now()
                late_s = max(0.0, now - wake)
                lateness.append(late_s)
                stop = stop_request(self, now)
                if stop is not None:
                    break
                meas = self._read(now)
                if meas:
                    self._first = False  # a run kind may say its positions do not count yet
                    stop = self._cycle(now, meas, late_s)
                    self._cycles += 1
                    if stop is not None:
                        break
                self.age_s = age = now - self._last_arrival
                self.age_limit_s = limit = self.max_age_s + (grace_s if self._first else 0.0)
                for guard in guards:
                    stop = guard(self, now)
                    if stop is not None:
                        break
                else:
                    self._age = (now, age)
                    stop = self._step(now)
                if stop is not None:
                    break
                keepalive_at = self._last_send_t + keepalive_s
                if now >= keepalive_at:
                    # no position for a while: keep the interface box's watchdog fed with the
                    # last command (the stale guard stops the tracks if it goes on)
                    self._keep_alive(now)
                    keepalive_at = now + keepalive_s
                hint = self.source.next_arrival_hint(now)
                wake = now + poll_s
                if hint is not None:
                    wake = max(now, min(hint, now + limit - age + 1e-6))
                wake = min(wake, max(now, keepalive_at), max(now, self._next_due_s))
                self.clock.sleep_until(wake)
            return self._finish(stop, now)
        except ControlLawError as exc:  # a plug-in law's own failure: a stop, as a guard's is
            return self._finish(Stop("aborted", f"{exc}; tracks stopped", "control law"),
                                self.clock.now())
        except Exception as exc:
            now = self.clock.now()
            if isinstance(exc, InstrumentError):  # a port gone, an instrument silent: its words
                self._finish(Stop("aborted", f"{exc}; tracks stopped", "instrument error"), now)
            else:
                detail = "".join(traceback.format_exception_only(type(exc), exc)).strip()
                self._finish(Stop("aborted", f"error in the control loop: {detail}"), now)
            raise

    def _read(self, now: float) -> list[Measurement]:
        """Stage read: the positions that arrived, in the loop's frame."""
        meas = self.source.poll(now)
        if meas:
            if self._instruments_to_local:
                to_local = self.frame.measurement_to_local
                meas = [to_local(m) for m in meas]
            self._last_arrival = meas[-1].t_arrival_s
            self._arrivals.append(now)
        return meas

    def _step(self, now: float) -> Stop | None:
        """The plan's timed steps between positions (none for laps)."""
        return None

    # ---- the tracks --------------------------------------------------------------------------

    def _send(self, now: float, v_left: float, v_right: float, cause: str = "") -> TrackCommand:
        """Send a command (and give it to the filter). `cause`: a command no samples.csv row
        records (the run's first, a keep-alive), recorded as a `command` event instead, so that
        a replay of the filter (core.estimation) has every command the filter had."""
        with self._sink_lock:
            cmd = self.sink.send(now, v_left, v_right)
        self._last_cmd = (v_left, v_right)
        self._last_send_t = now
        self._tracks_stopped = False
        if self.filter is not None:
            self.filter.command(now, cmd.v_left_mps, cmd.v_right_mps)
        if cause:
            self._event("command", now, cause=cause, v_left_mps=cmd.v_left_mps,
                        v_right_mps=cmd.v_right_mps)
        return cmd

    def _stop_tracks(self, now: float) -> None:
        """Command the tracks to stop and hold them stopped (the keepalive repeats the stop)."""
        with self._sink_lock:
            self.sink.stop_tracks(now)
        self._last_cmd = (0.0, 0.0)
        self._last_send_t = now
        self._tracks_stopped = True

    def _keep_alive(self, now: float) -> None:
        if self._tracks_stopped:
            self._stop_tracks(now)
        else:
            self._send(now, *self._last_cmd, cause="keep-alive")

    # ---- the record --------------------------------------------------------------------------

    def _event(self, kind: str, t_s: float, **fields) -> None:
        if self.writer is not None:
            self.writer.event(kind, t_s, **fields)

    def _finish(self, stop: Stop, now: float) -> RunResult:
        """The one safe stop: tracks first, then the instrument, then the record."""
        status, reason = stop.status, stop.reason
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
        tally = self._tally()
        self._event("run_end", now, status=status, reason=reason, **tally)
        if self.writer is not None:
            try:
                self.writer.update_manifest(**tally, cycles=self._cycles,
                                            late_cycles=self._late["cycles"])
                # the close decides: "completed" only if every row reached the disk
                status, reason = (self.writer.close(status, reason, self._summary())
                                  or (status, reason))
            except Exception as exc:  # the tracks are already stopped; say what was lost
                reason = reason + f"; closing the session failed: {exc}"
        with self._lock:
            self._phase = status
            self._reason = reason
        self.result = RunResult(status, reason, self._done, self._cycles, now, self._compute,
                                self._lateness, stop.guard)
        gc.unfreeze()
        self._finished.set()
        return self.result

    # ---- what a run kind supplies --------------------------------------------------------------

    def _nominal_s(self) -> float:
        """The run's nominal duration [s] (the deadline guard allows a factor of it)."""
        raise NotImplementedError

    def _begin(self, t_start: float) -> None:
        """Before the instruments start: the manifest's run fields and the run_start event."""

    def _start(self, t_start: float) -> Stop | None:
        """The first command, once the total station is started."""
        return None

    def _cycle(self, now: float, meas: list[Measurement], late_s: float) -> Stop | None:
        raise NotImplementedError

    def _summary(self) -> dict | None:
        return None

    def _tally(self) -> dict:
        """What was done, for the run_end event and the manifest."""
        return {"laps_completed": self._done}
