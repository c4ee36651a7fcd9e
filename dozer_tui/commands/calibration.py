"""`dozer-tui calibration show|run` and the calibration step of `--batch --calibrate`.

On the simulator the drives run on a virtual clock against a plant of their own (same profile and
seed family as the laps), the dozer being repositioned between drives as the operator would.
"""

from __future__ import annotations

import sys
from pathlib import Path

from core.config import Config
from core.interfaces import VirtualClock


def register(subparsers) -> None:
    p = subparsers.add_parser("calibration", help="steering calibrations: show, run on the simulator")
    sub = p.add_subparsers(dest="calibration_command", metavar="ACTION", required=True)
    show = sub.add_parser("show", help="print a calibration's table and fit quality")
    show.add_argument("ref", metavar="NAME|PATH")
    show.add_argument("--sessions-dir", metavar="DIR")
    show.set_defaults(func=_show)
    run = sub.add_parser("run", help="run the calibration drives on the simulator and save the result")
    run.add_argument("--name", default="", help="library name (default: sim-<profile>-<date>)")
    run.add_argument("--sim-profile", choices=("nominal", "stress"))
    run.add_argument("--seed", type=int)
    run.add_argument("--config", metavar="FILE.toml")
    run.add_argument("--sessions-dir", metavar="DIR")
    run.set_defaults(func=_run)


def _show(args) -> int:
    from core.calibration import format_calibration, load_calibration, resolve_calibration
    from core.session import resolve_sessions_dir

    path = resolve_calibration(args.ref, resolve_sessions_dir(args.sessions_dir))
    print(f"calibration {path}")
    print(format_calibration(load_calibration(path)))
    return 0


def _stderr_progress(info: dict) -> None:
    if "result" in info or info.get("drive_fraction", 0) == 0:
        print(f"[{info['total_fraction'] * 100:5.1f} %] {info['message']}", file=sys.stderr, flush=True)


def simulated_instruments(cfg: Config):
    """A fresh plant with its simulated total station and track box for the calibration drives.

    Returns (source, sink, reposition, seed); reposition(prism_pose) moves the stopped plant there,
    as the operator would carry the dozer."""
    from core.plant import Plant
    from drivers.simulated import SimulatedRemoteControl, SimulatedTotalStation

    seed = cfg.run.seed + 1000  # a different stretch of noise than the laps
    plant = Plant(cfg.plant, (0.0, 0.0, 0.0), seed=seed)
    source = SimulatedTotalStation(plant, cfg.total_station, seed=seed)
    sink = SimulatedRemoteControl(plant, cfg.voltage, cfg.vehicle.max_track_speed_mps)
    d = cfg.plant.prism_offset_m

    def reposition(prism_pose):
        e, n, heading = prism_pose
        plant.reposition(Plant.start_pose_for_prism(e, n, heading, d))

    return source, sink, reposition, seed


def calibrate_simulated(cfg: Config, name: str, kappa_range=None, progress=_stderr_progress):
    """Calibration drives on a fresh simulated plant; returns the fitted Calibration."""
    from core.calibration_run import run_calibration

    source, sink, reposition, seed = simulated_instruments(cfg)
    return run_calibration(cfg, source, sink, VirtualClock(), reposition, name,
                           kappa_range=kappa_range, progress=progress, seed=seed)


def save_with_figure(cal, sessions_dir: Path, session_path: Path | None = None) -> Path:
    from core.calibration import plot_calibration, save_calibration, save_to_library

    path = save_to_library(cal, sessions_dir)
    plot_calibration(cal, path.with_suffix(".png"))
    if session_path is not None:
        save_calibration(cal, session_path / "calibration.json")
        plot_calibration(cal, session_path / "calibration.png")
    return path


def _default_name(cfg: Config) -> str:
    from datetime import datetime, timezone

    return f"sim-{cfg.run.sim_profile}-{datetime.now(timezone.utc).strftime('%Y%m%dT%H%M%SZ')}"


def _run(args) -> int:
    from core.calibration import format_calibration
    from core.calibration_run import trajectory_kappa_range
    from core.config import build_config
    from core.session import resolve_sessions_dir
    from core.trajectory import builtin_names, load_trajectory

    over = {"run": {"seed": args.seed}} if args.seed is not None else None
    cfg = build_config(profile=args.sim_profile, config_file=args.config, overrides=over)
    sessions_dir = resolve_sessions_dir(args.sessions_dir)
    kr = trajectory_kappa_range([load_trajectory(n) for n in builtin_names()])
    cal = calibrate_simulated(cfg, args.name or _default_name(cfg), kr)
    path = save_with_figure(cal, sessions_dir)
    print(format_calibration(cal))
    print(f"calibration: {path}")
    return 0


def calibrate_for_setup(setup, progress) -> None:
    """`--batch --calibrate`: drive and fit, save to the library, use it for the laps."""
    from core.calibration_run import trajectory_kappa_range
    from core.interfaces import DozerError

    if not setup.simulated:
        raise DozerError("--calibrate drives the calibration on the simulator only in this version; "
                         "on hardware use the TUI's calibration screen")
    progress(f"calibrating on the simulator ({setup.cfg.run.sim_profile} profile) ...")
    cal = calibrate_simulated(setup.cfg, _default_name(setup.cfg),
                              trajectory_kappa_range([setup.trajectory]))
    path = save_with_figure(cal, setup.sessions_dir)
    progress(f"calibration saved: {path}")
    setup.calibration = cal
    setup.calibration_ref = str(path)
