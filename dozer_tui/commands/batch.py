"""`dozer-tui --batch`: one lap session, headless, then the RMS table and the session path.

On the simulator the loop runs on a virtual clock, as fast as the CPU allows, or with
`--speed-factor F` on a paced one (the same virtual time, at most F times the wall clock: the same
bytes either way); with real instruments
(`--total-station geocom:PORT --box PORT`) in real time. SIGINT, SIGTERM and SIGHUP end in the safe
stop. Never imports textual.
"""

from __future__ import annotations

import signal
import sys
from typing import TYPE_CHECKING

from core.analysis import format_rms_table
from core.interfaces import ConfigError, PacedClock, RealClock, VirtualClock
from core.session import describe_left_out

from ..assembly import prepare_run
from ..options import RunOptions, setup_for
from ..services import calibrate_for_run, stderr_line

if TYPE_CHECKING:
    from core.runner import Runner


class SignalStop:
    """SIGINT, SIGTERM and SIGHUP all become a stop request to the runner, even if they arrive
    before the runner exists (the session folder is already there by then)."""

    def __init__(self) -> None:
        self.runner: Runner | None = None
        self.reason: str | None = None
        self.status = "aborted"
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        self.reason = f"stopped by signal {signal.Signals(signum).name}"
        # ctrl+c at the terminal is the operator's normal stop; SIGTERM and SIGHUP are not
        self.status = "stopped" if signum == signal.SIGINT else "aborted"
        if self.runner is not None:
            self.runner.request_stop(self.reason, status=self.status)

    def attach(self, runner: Runner) -> None:
        self.runner = runner
        if self.reason is not None:
            runner.request_stop(self.reason, status=self.status)


def run_batch(options: RunOptions) -> int:
    """Drive the laps, print the RMS tables and the session path. Exit status 0 if completed."""
    if options.calibration_ref and options.calibrate:
        raise ConfigError("--calibrate and --calibration exclude each other")
    setup = setup_for(options)
    if options.calibrate:
        setup = calibrate_for_run(setup, stderr_line)
    if setup.simulated and setup.box_port is None:
        clock = PacedClock(options.speed_factor) if options.paced_batch else VirtualClock()
    else:
        clock = RealClock()
    stopper = SignalStop()
    runner, writer, inst = prepare_run(setup, clock, stderr_line)
    stopper.attach(runner)
    stderr_line(f"session {writer.path}: {setup.cfg.run.laps} laps on {setup.trajectory.name} at "
                f"{setup.cfg.run.speed_mps:.3f} m/s")
    try:
        result = runner.run()
    finally:
        inst.close()
    # the runner's in-memory summary: the disk may have refused summary.json (full, vanished)
    summary = writer.summary or {}
    c = setup.cfg
    point = "prism" if runner.traj.guided_point == "prism" else "CG"  # as the run guided it
    title = (f"Dozer {'with' if c.controller.precontrol else 'without'} pre-control, "
             f"filter {'on' if c.filter.enabled else 'off'}: RMS of the lateral deviation [mm], "
             f"measured {point}")
    print(format_rms_table(summary, title=title))
    if summary.get("true_rms_mm"):
        print()
        print(format_rms_table(summary, title=f"True {point} path (simulation) [mm]",
                               which="true_rms_mm"))
    if summary:
        print(f"left out of All Laps: {describe_left_out(summary)}")
    print()
    if result.status != "completed":
        print(f"run {result.status}: {result.reason}", file=sys.stderr)
    gone = "" if writer.path.is_dir() else " (no longer exists: the summary above is from memory)"
    print(f"session: {writer.path}{gone}", flush=True)
    return 0 if result.status == "completed" else 1
