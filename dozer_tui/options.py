"""The options of a lap session: the run arguments declared once, parsed once into `RunOptions`,
and resolved into the `Setup` that `assembly.prepare_run` turns into a session.

`add_run_arguments` declares the arguments of `dozer-tui` (the TUI and --batch); `sweep` and
`tune` take the ones that define a run through `add_config_arguments`, and
`config_overrides(args)` is the one way from those arguments to config keys for all of them, as
`calibration_of` is the one rule for finding a calibration. `RunOptions.from_args` resolves the
configuration once (defaults, profile, file, arguments); the screens edit the options, and
`to_config()` resolves it again only when they have changed one of its choices. Imports no
textual.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from core.calibration import CalibrationError, load_calibration, resolve_calibration
from core.config import BOUNDS, Bound, Config, ControllerConfig, build_config, overrides_at, value_at
from core.controllers import CONTROLLERS
from core.interfaces import ConfigError
from core.session import resolve_sessions_dir
from core.trajectory import check_drivable, load_for_run
from core.trajectory.transform import parse_place, parse_scale, parse_stations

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
    "--closure-tol-m": BOUNDS["run.closure_tol_m"],
    "--closure-tol-rad": BOUNDS["run.closure_tol_rad"],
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

# The run arguments that set a config key: (argparse dest, dotted key), given when not None;
# and the flags that switch a key off.
ARGUMENT_KEYS = (("trajectory", "run.trajectory"), ("alignment", "run.alignment"),
                 ("stations", "trajectory.stations"), ("scale", "trajectory.scale"),
                 ("place", "trajectory.place"),
                 ("laps", "run.laps"), ("speed", "run.speed_mps"), ("seed", "run.seed"),
                 ("guided_point", "controller.guided_point"), ("controller", "controller.name"))
OFF_FLAGS = (("no_precontrol", "controller.precontrol"), ("no_feedforward", "controller.feedforward"),
             ("no_filter", "filter.enabled"))
# The RunOptions fields that are config choices (the screens edit them), by dotted key; the
# profile is build_config's own argument.
CHOICE_KEYS = {"trajectory": "run.trajectory", "alignment": "run.alignment",
               "stations": "trajectory.stations", "scale": "trajectory.scale", "place": "trajectory.place",
               "laps": "run.laps",
               "speed_mps": "run.speed_mps", "seed": "run.seed",
               "precontrol": "controller.precontrol", "feedforward": "controller.feedforward",
               "guided_point": "controller.guided_point", "controller": "controller.name",
               "filter": "filter.enabled"}


def _checked(parse):
    """An argparse type: the text as it is, once `parse` (a transform parser) accepts it."""
    def check(text: str) -> str:
        try:
            parse(text)
        except ConfigError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return text

    check.__name__ = "text"
    return check


def add_transform_arguments(g) -> None:
    """From road to model: --stations, --scale, --place (core.trajectory.transform), for a run
    and for `trajectory show | export`."""
    g.add_argument("--stations", metavar="FROM:TO", type=_checked(parse_stations),
                   help="drive a section of the design, by its own stationing in metres "
                        "(LandXML staStart): the elements are cut there")
    g.add_argument("--scale", metavar="1:N", type=_checked(parse_scale),
                   help="model scale (default 1:1; the lab's dozer is 1:14): lengths and radii / N, "
                        "curvature x N")
    g.add_argument("--place", metavar="centre|E,N,ROT_DEG", type=_checked(parse_place),
                   help="where the path goes on the lab floor ([lab]): its centre on the floor's "
                        "centre along the floor's long side (the default with --stations or "
                        "--scale), or its centre at E,N [m] turned ROT_DEG counter-clockwise")


def add_config_arguments(g, *, controller: bool = True) -> None:
    """The arguments that define a run, shared by `dozer-tui` (--batch and the TUI), `sweep` and
    `tune` (which declares its own --controller: `controller=False`)."""
    g.add_argument("--trajectory", metavar="NAME|FILE", help="oval (default), eight, kidney, a point file "
                   "or a LandXML file (.xml)")
    g.add_argument("--alignment", metavar="NAME", help="the alignment of a LandXML file that holds several")
    add_transform_arguments(g)
    g.add_argument("--laps", type=int, help="laps to drive (default 4)")
    g.add_argument("--speed", type=float, metavar="M_PER_S", help="mean speed in m/s (default 0.10)")
    g.add_argument("--no-precontrol", action="store_true",
                   help="no pre-control: no curvature feed-forward and the CG guided, with the "
                        "feedback-only gains")
    g.add_argument("--no-feedforward", action="store_true", help="no curvature feed-forward")
    g.add_argument("--guided-point", choices=("cg", "prism"),
                   help="the point whose deviation is regulated (default: the trajectory's)")
    if controller:
        g.add_argument("--controller", metavar="NAME|MODULE:CLASS|FILE.py:CLASS",
                       help=f"lateral control law: {', '.join(CONTROLLERS)} (default pid; its gains "
                            "from its [controller.TABLE] config table), or a plug-in law of your own "
                            "as package.module:Class or path/to/file.py:Class (gains from "
                            "[controller.params]; see docs/controllers.md)")
    g.add_argument("--no-filter", action="store_true", help="use the raw positions, no Kalman filter")
    g.add_argument("--config", metavar="FILE.toml", help="configuration file")
    g.add_argument("--calibration", metavar="NAME|PATH",
                   help="use a saved steering calibration (its map, lag and gauge): a file, or a "
                        "name in the library of the sessions folder")
    g.add_argument("--sessions-dir", metavar="DIR", help="the sessions folder (default ./sessions "
                   "or $DOZER_TUI_SESSIONS): --batch and the TUI save there, --calibration NAME "
                   "looks in its library")


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The lap-session arguments of `dozer-tui` (the TUI and --batch share them)."""
    g = parser.add_argument_group("lap session (TUI and --batch)")
    g.add_argument("--batch", action="store_true", help="run headless: drive the laps, print the RMS table")
    add_config_arguments(g)
    g.add_argument("--seed", type=int, help="simulator seed (default 1)")
    g.add_argument("--sim-profile", choices=("nominal", "stress"), help="simulator profile (default nominal)")
    g.add_argument("--total-station", default="sim", metavar="sim|geocom:PORT|sps930:PORT",
                   help="position source (default: the simulator)")
    g.add_argument("--box", "--rc", dest="box", metavar="PORT",
                   help="interface box port (real instruments); --rc is the old name")
    g.add_argument("--baud", type=bounded("--baud", int), help="total-station baud rate")
    g.add_argument("--calibrate", action="store_true",
                   help="run the calibration drives first, then the laps with the new calibration")
    g.add_argument("--label", default="", help="name part of the session folder")
    g.add_argument("--speed-factor", type=bounded("--speed-factor"), metavar="F",
                   help="simulator: at most F simulated seconds per wall second, in lockstep with the "
                   "loop (TUI default 1; --batch default: as fast as possible); refused with real "
                   "instruments, which run in real time")
    t = parser.add_argument_group("TUI")
    t.add_argument("--no-mouse", action="store_true", help="no mouse reporting (keyboard only)")
    t.add_argument("--ascii", action="store_true", help="ASCII plots (no braille fonts needed)")


def config_overrides(args: argparse.Namespace) -> dict:
    """The config keys the run arguments given set, as the nested table build_config takes.
    Arguments a parser does not declare (sweep has no --seed) count as not given."""
    given = {key: getattr(args, dest) for dest, key in ARGUMENT_KEYS
             if getattr(args, dest, None) is not None}
    given.update({key: False for dest, key in OFF_FLAGS if getattr(args, dest, False)})
    return overrides_at(given)


def calibration_of(ref: str | None, sessions_dir: str | Path | None = None
                   ) -> tuple[Calibration | None, str]:
    """The calibration `--calibration` names and its path: a file as it is (it needs no sessions
    folder), else the entry of that name in the library of the sessions folder (`sessions_dir`,
    as --sessions-dir gives it); (None, "") without one. ConfigError (bad input: exit 2) says
    what is wrong."""
    if not ref:
        return None, ""
    given = Path(ref)
    try:
        path = given if given.is_file() else resolve_calibration(ref,
                                                                 resolve_sessions_dir(sessions_dir))
        return load_calibration(path), str(path)
    except CalibrationError as exc:
        raise ConfigError(f"--calibration: {exc}") from None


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
    stations: str = ""  # "FROM:TO": a section of the design ([trajectory] stations)
    scale: str = "1:1"  # the model's scale
    place: str = ""  # "", "centre" or "E,N,ROT_DEG" on the lab floor
    laps: int = 4
    speed_mps: float = 0.10
    precontrol: bool = True
    feedforward: bool = True
    guided_point: str = ""  # "" = the trajectory's
    controller: str = ControllerConfig.name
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
    # the configuration resolved for the choices above, and those choices (to_config keeps both)
    config: Config | None = field(default=None, repr=False, compare=False)
    config_choices: tuple | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> RunOptions:
        """The options from parsed `add_run_arguments` arguments, the configuration resolved once:
        values left out come from the config file (or the defaults). ConfigError /
        CalibrationError if one is bad."""
        if args.total_station != "sim" and args.speed_factor is not None:
            # time is not ours to pace with real instruments
            raise ConfigError(f"--speed-factor {args.speed_factor:g} paces the simulator only: "
                              f"with real instruments (--total-station {args.total_station}) "
                              f"the run goes in real time; leave --speed-factor out")
        sessions_dir = resolve_sessions_dir(args.sessions_dir)
        calibration, calibration_ref = calibration_of(args.calibration, sessions_dir)
        cfg = build_config(profile=args.sim_profile, config_file=args.config,
                           overrides=config_overrides(args),
                           calibrated=calibration is not None or bool(args.calibrate))
        opts = cls(config_file=args.config, label=args.label or "", baud=args.baud,
                   box_port=args.box or "", sim_profile=cfg.run.sim_profile,
                   speed_factor=1.0 if args.speed_factor is None else float(args.speed_factor),
                   paced_batch=args.speed_factor is not None,
                   ascii=bool(args.ascii), mouse=not args.no_mouse, calibrate=bool(args.calibrate),
                   sessions_dir=sessions_dir, config=cfg, calibration=calibration,
                   calibration_ref=calibration_ref,
                   **{name: value_at(cfg, key) for name, key in CHOICE_KEYS.items()})
        opts.config_choices = opts._choices()
        if args.total_station != "sim":
            opts.source, _, opts.ts_port = args.total_station.partition(":")
        return opts

    def to_config(self) -> Config:
        """The configuration of a session with these options: defaults, profile, config file,
        then the choices made here; validated (ConfigError). The one resolved by `from_args` (or
        by the last call) while the choices are still its own, else resolved again and kept."""
        choices = self._choices()
        if self.config is None or choices != self.config_choices:
            self.config = build_config(profile=self.sim_profile, config_file=self.config_file,
                                       overrides=overrides_at(dict(zip(CHOICE_KEYS.values(),
                                                                       choices[2:]))),
                                       calibrated=choices[1])
            self.config_choices = choices
        return self.config

    @property
    def calibrated(self) -> bool:
        """The laps go through a calibration (a loaded one, or --calibrate's): the profile's
        settings for calibrated runs apply (core.config.CALIBRATED)."""
        return self.calibration is not None or self.calibrate

    def _choices(self) -> tuple:
        """The profile, whether calibrated, and the config choices, in CHOICE_KEYS order."""
        return (self.sim_profile, self.calibrated, *(getattr(self, name) for name in CHOICE_KEYS))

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
        if self.stations or self.scale.replace(" ", "") != "1:1" or self.place:
            traj += f" ({', '.join(x for x in (self.stations, self.scale, self.place) if x)})"
        return (f"{where} | {traj}"
                f", {self.laps} laps at {self.speed_mps:.2f} m/s | {self.controller}, pre-control "
                f"{'on' if self.precontrol else 'off'}, filter {'on' if self.filter else 'off'} | "
                f"calibration {cal}")


@dataclass
class Setup:
    """The options of one lap session resolved: the configuration built, the trajectory and the
    calibration loaded, the instruments named. `assembly.prepare_run` turns it into a session;
    it applies the guided point and the calibration, once."""

    cfg: Config
    trajectory: Trajectory
    sessions_dir: Path
    calibration: Calibration | None = None
    calibration_ref: str = ""
    total_station: str = "sim"  # "sim", "geocom:PORT" or "sps930:PORT"
    box_port: str | None = None
    baud: int | None = None
    label: str = ""
    simulated: bool = field(init=False)  # the simulator, not real instruments

    def __post_init__(self) -> None:
        self.simulated = self.total_station == "sim"


def setup_for(options: RunOptions) -> Setup:
    """The Setup of a lap session with these options (as given on the command line)."""
    cfg = options.to_config()
    if options.trajectory_obj is not None:
        traj = options.trajectory_obj
        check_drivable(traj, cfg)
    else:
        traj = load_for_run(cfg)
    return Setup(cfg=cfg, trajectory=traj, sessions_dir=Path(options.sessions_dir),
                 calibration=options.calibration, calibration_ref=options.calibration_ref,
                 total_station=options.total_station, box_port=options.box_port or None,
                 baud=options.baud, label=options.label)


def setup_for_screens(options: RunOptions) -> Setup:
    """As `setup_for`, for a session chosen on the screens: real instruments need both ports
    (Connect screen); the simulator ignores a box port left over from a real choice."""
    if not options.simulated and (not options.ts_port or not options.box_port):
        raise ConfigError("real instruments need a total-station port and the interface box "
                          "port: choose both on the Connect screen (F2)")
    return setup_for(dataclasses.replace(options, box_port="") if options.simulated else options)
