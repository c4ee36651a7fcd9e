"""`dozer-tui calibration show|run`: print a saved calibration, or drive one on the simulator.

On the simulator the drives run on a virtual clock against a plant of their own (same profile and
seed family as the laps), the dozer being repositioned between drives as the operator would; the
drives themselves are `services.CalibrationJob`'s, as in the TUI and `--batch --calibrate`, recorded
as a calibration session in the sessions folder beside the library file.
"""

from __future__ import annotations

from core.calibration import (
    CalibrationError,
    default_calibration_name,
    format_calibration,
    load_calibration,
    resolve_calibration,
)
from core.calibration.drives import trajectory_kappa_range
from core.calibration.store import _check_name as check_name  # the library's one name rule
from core.config import build_config
from core.interfaces import ConfigError
from core.session import resolve_sessions_dir
from core.trajectory import builtin_names, load_trajectory

from ..services import (
    calibrate_simulated,
    calibration_progress_lines,
    calibration_session_path,
    save_with_figure,
    stderr_line,
)


def register(subparsers) -> None:
    parser = subparsers.add_parser("calibration", help="steering calibrations: show, run on the simulator")
    sub = parser.add_subparsers(dest="calibration_command", metavar="ACTION", required=True)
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
    try:  # a name or file that is not a calibration is bad input (exit 2)
        path = resolve_calibration(args.ref, resolve_sessions_dir(args.sessions_dir,
                                                                  writable=False))
        cal = load_calibration(path)
    except CalibrationError as exc:
        raise ConfigError(str(exc)) from None
    print(f"calibration {path}")
    print(format_calibration(cal))
    return 0


def _run(args) -> int:
    over = {"run": {"seed": args.seed}} if args.seed is not None else None
    cfg = build_config(profile=args.sim_profile, config_file=args.config, overrides=over)
    sessions_dir = resolve_sessions_dir(args.sessions_dir)
    kr = trajectory_kappa_range([load_trajectory(n) for n in builtin_names()])
    name = args.name or default_calibration_name(f"sim-{cfg.run.sim_profile}")
    try:  # before any drive runs: a name the library refuses would lose the calibration
        check_name(name)
    except CalibrationError as exc:
        raise ConfigError(f"--name: {exc}") from None
    cal = calibrate_simulated(cfg, name, kr, calibration_progress_lines(stderr_line),
                              sessions_dir=sessions_dir)
    path = save_with_figure(cal, sessions_dir)
    print(format_calibration(cal))
    print(f"calibration: {path}")
    print(f"session: {calibration_session_path(cal, sessions_dir)}")
    return 0
