"""What the operator chose on the screens, and how it becomes a `dozer_tui.compose.Setup`.

The config is resolved by the same function `--batch` uses (`commands.batch.config_from_args`), so
a TUI run and a batch run with the same choices build the same configuration.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

SPEED_FACTORS = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0)
SOURCES = ("sim", "geocom", "sps930")


@dataclass
class Choices:
    source: str = "sim"  # sim | geocom | sps930
    ts_port: str = ""
    rc_port: str = ""
    baud: int | None = None
    sim_profile: str = "nominal"
    seed: int = 1
    speed_factor: float = 1.0
    trajectory: str = "oval"  # builtin name or a point-file path
    laps: int = 4
    speed_mps: float = 0.10
    precontrol: bool = True
    filter: bool = True
    config_file: str | None = None
    sessions_dir: Path = Path("sessions")
    label: str = ""
    calibration: object | None = None  # core.calibration.Calibration
    calibration_ref: str = ""
    ascii: bool = False
    trajectory_obj: object | None = field(default=None, repr=False)  # loaded for `trajectory`

    @property
    def simulated(self) -> bool:
        return self.source == "sim"

    @property
    def total_station(self) -> str:
        return "sim" if self.simulated else f"{self.source}:{self.ts_port}"

    def describe(self) -> str:
        if self.simulated:
            where = f"simulator ({self.sim_profile}, seed {self.seed}, {self.speed_factor:g}x)"
        else:
            where = f"{self.source} on {self.ts_port or '?'}, box on {self.rc_port or '?'}"
        cal = Path(self.calibration_ref).stem if self.calibration_ref else "none (ideal eq. 9)"
        traj = Path(self.trajectory).name
        return (f"{where} | {traj}"
                f", {self.laps} laps at {self.speed_mps:.2f} m/s | pre-control "
                f"{'on' if self.precontrol else 'off'}, filter {'on' if self.filter else 'off'} | "
                f"calibration {cal}")


def _namespace(ch: Choices) -> argparse.Namespace:
    return argparse.Namespace(trajectory=ch.trajectory, laps=ch.laps, speed=ch.speed_mps,
                              seed=ch.seed, sim_profile=ch.sim_profile, config=ch.config_file,
                              no_precontrol=not ch.precontrol, no_filter=not ch.filter)


def build_config(ch: Choices):
    from ..commands.batch import config_from_args

    return config_from_args(_namespace(ch))


def choices_from_args(args) -> Choices:
    """Initial choices from the command line; values the user left out come from the config."""
    from core.session import resolve_sessions_dir

    ch = Choices()
    ts = getattr(args, "total_station", None) or "sim"
    if ts != "sim":
        kind, _, port = ts.partition(":")
        ch.source, ch.ts_port = kind, port
    ch.rc_port = getattr(args, "rc", None) or ""
    ch.baud = getattr(args, "baud", None)
    ch.config_file = getattr(args, "config", None)
    ch.label = getattr(args, "label", "") or ""
    ch.ascii = bool(getattr(args, "ascii", False))
    ch.speed_factor = float(getattr(args, "speed_factor", 1.0) or 1.0)
    ns = argparse.Namespace(trajectory=getattr(args, "trajectory", None),
                            laps=getattr(args, "laps", None), speed=getattr(args, "speed", None),
                            seed=getattr(args, "seed", None),
                            sim_profile=getattr(args, "sim_profile", None), config=ch.config_file,
                            no_precontrol=bool(getattr(args, "no_precontrol", False)),
                            no_filter=bool(getattr(args, "no_filter", False)))
    from ..commands.batch import config_from_args

    cfg = config_from_args(ns)
    ch.trajectory = cfg.run.trajectory
    ch.laps = cfg.run.laps
    ch.speed_mps = cfg.run.speed_mps
    ch.seed = cfg.run.seed
    ch.sim_profile = cfg.run.sim_profile
    ch.precontrol = cfg.controller.precontrol
    ch.filter = cfg.filter.enabled
    ch.sessions_dir = resolve_sessions_dir(getattr(args, "sessions_dir", None))
    cal = getattr(args, "calibration", None)
    if cal:
        from core.calibration import load_calibration, resolve_calibration

        path = resolve_calibration(cal, ch.sessions_dir)
        ch.calibration = load_calibration(path)
        ch.calibration_ref = str(path)
    return ch


def build_setup(ch: Choices):
    """The Setup for `compose.prepare_run`; DozerError with a plain message if a choice is bad."""
    from core.interfaces import ConfigError

    from ..compose import Setup, resolve_trajectory

    cfg = build_config(ch)
    if not ch.simulated and (not ch.ts_port or not ch.rc_port):
        raise ConfigError("real instruments need a total-station port and the interface box "
                          "port: choose both on the Connect screen (F2)")
    traj = ch.trajectory_obj if ch.trajectory_obj is not None else resolve_trajectory(ch.trajectory)
    return Setup(cfg=cfg, trajectory=traj, sessions_dir=Path(ch.sessions_dir),
                 calibration=ch.calibration, calibration_ref=ch.calibration_ref,
                 total_station=ch.total_station, rc_port=None if ch.simulated else ch.rc_port,
                 baud=ch.baud, label=ch.label)
