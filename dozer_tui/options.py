"""The options of a lap session: the command line's run arguments, parsed once into `RunOptions`,
which the batch command and the TUI's screens read and edit (the screens through the app).

`RunOptions.to_config()` is the one way from these options to a `core.config.Config`, for
`--batch` and the TUI alike. Imports no textual.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from core.calibration import load_calibration, resolve_calibration
from core.config import Bound, Config, build_config
from core.controllers import CONTROLLERS
from core.interfaces import ConfigError
from core.session import resolve_sessions_dir

if TYPE_CHECKING:
    from core.calibration import Calibration
    from core.trajectory import Trajectory

SPEED_FACTORS = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0)

# The practical range of each command-line number that is not a config key (those are checked
# against core.config.BOUNDS by build_config); `bounded` makes an argparse type of one.
OPTION_BOUNDS: dict[str, Bound] = {
    "--speed-factor": Bound(0.0, 10000.0, lo_open=True),  # a pace: at most F x real time
    "--baud": Bound(300, 921600),
    "--seconds": Bound(0.0, 7 * 86400.0),
    "--watchdog-ms": Bound(10, 60000),
    "--reconnect-attempts": Bound(0, 100),
    "--rate": Bound(1.0, 50.0),
    "--time-label": Bound(0, 999),
    "--spacing": Bound(0.001, 100.0),
    "--max-residual": Bound(0.0, 1.0, lo_open=True),
}


def bounded(option: str, convert=float):
    """An argparse type: `convert` the text, then check it against OPTION_BOUNDS[option]; the
    error names the option, the value and the range (argparse exits 2)."""
    bound = OPTION_BOUNDS[option]

    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {'a whole number' if convert is int else 'a number'}, got {text!r}") from None
        if not bound.admits(value):
            raise argparse.ArgumentTypeError(f"{text} is out of range: it must be in "
                                             f"{bound.describe()}")
        return value

    parse.__name__ = convert.__name__  # argparse names the type in its messages
    return parse
SOURCES = ("sim", "geocom", "sps930")


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The lap-session arguments of `dozer-tui` (the TUI and --batch share them)."""
    g = parser.add_argument_group("lap session (TUI and --batch)")
    g.add_argument("--batch", action="store_true", help="run headless: drive the laps, print the RMS table")
    g.add_argument("--trajectory", metavar="NAME|FILE", help="oval (default), eight, kidney, a point file "
                   "or a LandXML file (.xml)")
    g.add_argument("--alignment", metavar="NAME", help="the alignment of a LandXML file that holds several")
    g.add_argument("--laps", type=int, help="laps to drive (default 4)")
    g.add_argument("--speed", type=float, metavar="M_PER_S", help="mean speed in m/s (default 0.10)")
    g.add_argument("--no-precontrol", action="store_true",
                   help="no pre-control: no curvature feed-forward and the CG guided, with the "
                        "feedback-only gains")
    g.add_argument("--no-feedforward", action="store_true", help="no curvature feed-forward")
    g.add_argument("--guided-point", choices=("cg", "prism"),
                   help="the point whose deviation is regulated (default: the trajectory's)")
    g.add_argument("--controller", metavar="NAME|MODULE:CLASS|FILE.py:CLASS",
                   help=f"lateral control law: {', '.join(CONTROLLERS)} (default pid; its gains "
                        "from its [controller.TABLE] config table), or a plug-in law of your own "
                        "as package.module:Class or path/to/file.py:Class (gains from "
                        "[controller.params]; see docs/controllers.md)")
    g.add_argument("--no-filter", action="store_true", help="use the raw positions, no Kalman filter")
    g.add_argument("--seed", type=int, help="simulator seed (default 1)")
    g.add_argument("--sim-profile", choices=("nominal", "stress"), help="simulator profile (default nominal)")
    g.add_argument("--config", metavar="FILE.toml", help="configuration file")
    g.add_argument("--sessions-dir", metavar="DIR", help="where sessions are saved (default ./sessions "
                   "or $DOZER_TUI_SESSIONS)")
    g.add_argument("--total-station", default="sim", metavar="sim|geocom:PORT|sps930:PORT",
                   help="position source (default: the simulator)")
    g.add_argument("--box", "--rc", dest="box", metavar="PORT",
                   help="interface box port (real instruments); --rc is the old name")
    g.add_argument("--baud", type=bounded("--baud", int), help="total-station baud rate")
    g.add_argument("--calibration", metavar="NAME|PATH", help="use a saved steering calibration")
    g.add_argument("--calibrate", action="store_true",
                   help="run the calibration drives first, then the laps with the new calibration")
    g.add_argument("--label", default="", help="name part of the session folder")
    t = parser.add_argument_group("TUI")
    g.add_argument("--speed-factor", type=bounded("--speed-factor"), metavar="F",
                   help="simulator: at most F simulated seconds per wall second, in lockstep with the "
                   "loop (TUI default 1; --batch default: as fast as possible); refused with real "
                   "instruments, which run in real time")
    t.add_argument("--no-mouse", action="store_true", help="no mouse reporting (keyboard only)")
    t.add_argument("--ascii", action="store_true", help="ASCII plots (no braille fonts needed)")


@dataclass
class RunOptions:
    """What the operator chose for the next lap session (the command line, then the screens)."""

    source: str = "sim"  # sim | geocom | sps930
    ts_port: str = ""
    box_port: str = ""  # the interface box
    baud: int | None = None
    sim_profile: str = "nominal"
    seed: int = 1
    speed_factor: float = 1.0
    paced_batch: bool = False  # --speed-factor given: --batch paces the simulation too
    trajectory: str = "oval"  # builtin name, a point-file or LandXML path
    alignment: str = ""  # the alignment of a LandXML file holding several
    laps: int = 4
    speed_mps: float = 0.10
    precontrol: bool = True
    feedforward: bool = True
    guided_point: str = ""  # "" = the trajectory's
    controller: str = "pid"
    filter: bool = True
    config_file: str | None = None
    sessions_dir: Path = Path("sessions")
    label: str = ""
    calibration: Calibration | None = None
    calibration_ref: str = ""
    calibrate: bool = False  # --batch --calibrate: calibration drives before the laps
    ascii: bool = False
    mouse: bool = True
    trajectory_obj: Trajectory | None = field(default=None, repr=False)  # loaded on its screen

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> RunOptions:
        """The options from parsed `add_run_arguments` arguments; values left out come from the
        config file (or the defaults). ConfigError / CalibrationError if one is bad."""
        opts = cls(config_file=args.config, label=args.label or "", baud=args.baud,
                   box_port=args.box or "",
                   speed_factor=1.0 if args.speed_factor is None else float(args.speed_factor),
                   paced_batch=args.speed_factor is not None,
                   ascii=bool(args.ascii), mouse=not args.no_mouse, calibrate=bool(args.calibrate))
        if args.total_station != "sim":
            if args.speed_factor is not None:  # time is not ours to pace with real instruments
                raise ConfigError(f"--speed-factor {args.speed_factor:g} paces the simulator only: "
                                  f"with real instruments (--total-station {args.total_station}) "
                                  f"the run goes in real time; leave --speed-factor out")
            opts.source, _, opts.ts_port = args.total_station.partition(":")
        run: dict = {}
        for key, value in (("trajectory", args.trajectory), ("alignment", args.alignment), ("laps", args.laps),
                           ("speed_mps", args.speed), ("seed", args.seed)):
            if value is not None:
                run[key] = value
        overrides: dict = {"run": run} if run else {}
        ctl: dict = {}
        if args.no_precontrol:
            ctl["precontrol"] = False
        if args.no_feedforward:
            ctl["feedforward"] = False
        if args.guided_point:
            ctl["guided_point"] = args.guided_point
        if args.controller is not None:
            ctl["name"] = args.controller
        if ctl:
            overrides["controller"] = ctl
        if args.no_filter:
            overrides["filter"] = {"enabled": False}
        cfg = build_config(profile=args.sim_profile, config_file=args.config, overrides=overrides)
        opts.trajectory, opts.laps = cfg.run.trajectory, cfg.run.laps
        opts.alignment = cfg.run.alignment
        opts.speed_mps, opts.seed, opts.sim_profile = cfg.run.speed_mps, cfg.run.seed, cfg.run.sim_profile
        opts.precontrol, opts.filter = cfg.controller.precontrol, cfg.filter.enabled
        opts.feedforward, opts.guided_point = cfg.controller.feedforward, cfg.controller.guided_point
        opts.controller = cfg.controller.name
        opts.sessions_dir = resolve_sessions_dir(args.sessions_dir)
        if args.calibration:
            path = resolve_calibration(args.calibration, opts.sessions_dir)
            opts.calibration, opts.calibration_ref = load_calibration(path), str(path)
        return opts

    def to_config(self) -> Config:
        """The configuration of a session with these options: defaults, profile, config file,
        then the choices made here; validated (ConfigError)."""
        overrides = {"run": {"trajectory": self.trajectory, "alignment": self.alignment, "laps": self.laps,
                             "speed_mps": self.speed_mps, "seed": self.seed},
                     "controller": {"precontrol": self.precontrol, "feedforward": self.feedforward,
                                    "guided_point": self.guided_point, "name": self.controller},
                     "filter": {"enabled": self.filter}}
        return build_config(profile=self.sim_profile, config_file=self.config_file,
                            overrides=overrides)

    @property
    def simulated(self) -> bool:
        return self.source == "sim"

    @property
    def total_station(self) -> str:
        """As on the command line: "sim", "geocom:PORT" or "sps930:PORT"."""
        if self.simulated:
            return "sim"
        return f"{self.source}:{self.ts_port}" if self.ts_port else self.source

    def real_time_note(self) -> str:
        """What the operator must be told when a speed factor chosen for the simulator meets
        real instruments (chosen on the Connect screen): the run goes in real time. "" when the
        factor applies (the simulator) or is 1x."""
        if self.simulated or self.speed_factor == 1.0:
            return ""
        return (f"speed factor {self.speed_factor:g}x paces the simulator only: with real "
                f"instruments the run goes in real time (1x)")

    def describe(self) -> str:
        if self.simulated:
            where = f"simulator ({self.sim_profile}, seed {self.seed}, {self.speed_factor:g}x)"
        else:
            where = f"{self.source} on {self.ts_port or '?'}, box on {self.box_port or '?'}"
        cal = Path(self.calibration_ref).stem if self.calibration_ref else "none (ideal eq. 9)"
        traj = Path(self.trajectory).name
        return (f"{where} | {traj}"
                f", {self.laps} laps at {self.speed_mps:.2f} m/s | {self.controller}, pre-control "
                f"{'on' if self.precontrol else 'off'}, filter {'on' if self.filter else 'off'} | "
                f"calibration {cal}")
