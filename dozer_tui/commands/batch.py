"""`dozer-tui --batch`: one lap session, headless, then the RMS table and the session path.

On the simulator the loop runs on a virtual clock, as fast as the CPU allows; with real instruments
(`--total-station geocom:PORT --rc PORT`) in real time. SIGINT, SIGTERM and SIGHUP end in the safe
stop. Never imports textual.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from core.config import build_config
from core.interfaces import ConfigError, RealClock, VirtualClock


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("lap session (TUI and --batch)")
    g.add_argument("--batch", action="store_true", help="run headless: drive the laps, print the RMS table")
    g.add_argument("--trajectory", metavar="NAME|FILE", help="oval (default), eight, kidney, or a point file")
    g.add_argument("--laps", type=int, help="laps to drive (default 4)")
    g.add_argument("--speed", type=float, metavar="M_PER_S", help="mean speed in m/s (default 0.10)")
    g.add_argument("--no-precontrol", action="store_true", help="PID only, no curvature pre-control")
    g.add_argument("--no-filter", action="store_true", help="use the raw positions, no Kalman filter")
    g.add_argument("--seed", type=int, help="simulator seed (default 1)")
    g.add_argument("--sim-profile", choices=("nominal", "stress"), help="simulator profile (default nominal)")
    g.add_argument("--config", metavar="FILE.toml", help="configuration file")
    g.add_argument("--sessions-dir", metavar="DIR", help="where sessions are saved (default ./sessions "
                   "or $DOZER_TUI_SESSIONS)")
    g.add_argument("--total-station", default="sim", metavar="sim|geocom:PORT|sps930:PORT",
                   help="position source (default: the simulator)")
    g.add_argument("--rc", metavar="PORT", help="interface box port (real instruments)")
    g.add_argument("--baud", type=int, help="total-station baud rate")
    g.add_argument("--calibration", metavar="NAME|PATH", help="use a saved steering calibration")
    g.add_argument("--calibrate", action="store_true",
                   help="run the calibration drives first, then the laps with the new calibration")
    g.add_argument("--label", default="", help="name part of the session folder")
    t = parser.add_argument_group("TUI")
    t.add_argument("--speed-factor", type=float, default=1.0, help="simulator time factor in the TUI (1-50)")
    t.add_argument("--no-mouse", action="store_true", help="no mouse reporting (keyboard only)")
    t.add_argument("--ascii", action="store_true", help="ASCII plots (no braille fonts needed)")


def config_from_args(args) -> object:
    run: dict = {}
    if args.trajectory is not None:
        run["trajectory"] = args.trajectory
    if args.laps is not None:
        run["laps"] = args.laps
    if args.speed is not None:
        run["speed_mps"] = args.speed
    if args.seed is not None:
        run["seed"] = args.seed
    overrides: dict = {"run": run} if run else {}
    if args.no_precontrol:
        overrides["controller"] = {"precontrol": False}
    if args.no_filter:
        overrides["filter"] = {"enabled": False}
    return build_config(profile=args.sim_profile, config_file=args.config, overrides=overrides)


def setup_from_args(args):
    from core.session import resolve_sessions_dir

    from ..compose import Setup, resolve_trajectory

    cfg = config_from_args(args)
    traj = resolve_trajectory(cfg.run.trajectory)
    sessions_dir = resolve_sessions_dir(args.sessions_dir)
    setup = Setup(cfg=cfg, trajectory=traj, sessions_dir=sessions_dir,
                  total_station=args.total_station, rc_port=args.rc, baud=args.baud, label=args.label)
    if args.calibration and args.calibrate:
        raise ConfigError("--calibrate and --calibration exclude each other")
    if args.calibration:
        from core.calibration import load_calibration, resolve_calibration

        path = resolve_calibration(args.calibration, sessions_dir)
        setup.calibration = load_calibration(path)
        setup.calibration_ref = str(path)
    return setup


class _SignalStop:
    """SIGINT, SIGTERM and SIGHUP all become a stop request to the runner, even if they arrive
    before the runner exists (the session folder is already there by then)."""

    def __init__(self) -> None:
        self.runner = None
        self.reason: str | None = None
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, self._handle)

    def _handle(self, signum, frame) -> None:
        self.reason = f"stopped by signal {signal.Signals(signum).name}"
        if self.runner is not None:
            self.runner.request_stop(self.reason)

    def attach(self, runner) -> None:
        self.runner = runner
        if self.reason is not None:
            runner.request_stop(self.reason)


def progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def run_batch(args) -> int:
    from core.analysis import format_rms_table

    from ..compose import prepare_run

    setup = setup_from_args(args)
    if args.calibrate:
        from .calibration import calibrate_for_setup

        calibrate_for_setup(setup, progress)
    clock = VirtualClock() if setup.simulated and setup.rc_port is None else RealClock()
    stopper = _SignalStop()
    runner, writer, inst = prepare_run(setup, clock, progress)
    stopper.attach(runner)
    progress(f"session {writer.path}: {setup.cfg.run.laps} laps on {setup.trajectory.name} at "
             f"{setup.cfg.run.speed_mps:.3f} m/s")
    try:
        result = runner.run()
    finally:
        inst.close()
    summary = json.loads((Path(writer.path) / "summary.json").read_text())
    c = setup.cfg
    title = (f"Dozer {'with' if c.controller.precontrol else 'without'} pre-control, "
             f"filter {'on' if c.filter.enabled else 'off'}: RMS of the lateral deviation [mm], "
             f"measured")
    print(format_rms_table(summary, title=title))
    if summary.get("true_rms_mm"):
        print()
        print(format_rms_table(summary, title="True prism path (simulation) [mm]", which="true_rms_mm"))
    print()
    if result.status != "completed":
        print(f"run {result.status}: {result.reason}", file=sys.stderr)
    print(f"session: {writer.path}", flush=True)
    return 0 if result.status == "completed" else 1


def run_tui(args) -> int:
    from ..app import run_app

    return run_app(args)
