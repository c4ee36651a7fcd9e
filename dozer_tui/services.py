"""Services beside the UI: the rigs the calibration job runs on (the job itself, with its start,
progress, abort, reposition handshake and result, is `core.calibration.job`), and saving what it
fitted. The app and the commands drive them alike.

The lap session itself is put together in `assembly.prepare_run`, its instruments opened in
`instruments`. Imports no textual.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from pathlib import Path

from core.calibration import Calibration, default_calibration_name, plot_calibration, save_calibration, save_to_library
from core.calibration.drives import trajectory_kappa_range
from core.calibration.job import CalibrationJob, RepositionRequest, Rig
from core.config import Config
from core.interfaces import Clock, DozerError, PacedClock, RealClock, VirtualClock
from core.plant import Plant
from drivers.simulated import simulated_rig

from .assembly import Progress
from .instruments import open_instruments
from .options import RunOptions, Setup, setup_for_screens

__all__ = ["CalibrationJob", "RepositionRequest", "Rig"]  # the calibration job lives in core


# ---- calibration ----------------------------------------------------------------------------------

def simulated_calibration_rig(cfg: Config, clock: Clock, session_path: Path | None = None) -> Rig:
    """A fresh simulated plant for the calibration drives (the same profile as the laps, another
    stretch of noise); `move` repositions the stopped plant as the operator would carry it.
    `session_path` is not used (the simulator keeps no raw logs)."""
    seed = cfg.run.seed + 1000
    plant, source, sink = simulated_rig(cfg, (0.0, 0.0, 0.0), seed)
    d = cfg.plant.prism_offset_m

    def move(prism_pose: tuple[float, float, float]) -> None:
        e, n, heading = prism_pose
        plant.reposition(Plant.start_pose_for_prism(e, n, heading, d))

    return Rig(source, sink, clock, move, seed)


def open_calibration_rig(options: RunOptions, cfg: Config, speed_factor: float | None,
                         session_path: Path | None = None) -> Rig:
    """The rig for a calibration chosen on the screens (blocks while real drivers open; their raw
    logs go into `session_path`). Simulator: a virtual clock if `speed_factor` is None, else one
    paced at most that many times faster than the wall clock (lockstep: the plant moves only
    with the drives' loop)."""
    if options.simulated:
        clock = VirtualClock() if speed_factor is None else PacedClock(speed_factor)
        return simulated_calibration_rig(cfg, clock)
    setup = dataclasses.replace(setup_for_screens(options), cfg=cfg)
    clock = RealClock()
    inst = open_instruments(setup, clock, session_path)
    return Rig(inst.source, inst.sink, clock, None, options.seed, inst.close, inst.raw_logs)


def calibration_progress_lines(say: Progress) -> Callable[[dict], None]:
    """A calibration progress callback that says one line as each drive starts and is fitted."""
    def progress(info: dict) -> None:
        if "result" in info or info.get("drive_fraction", 0) == 0:
            say(f"[{info['total_fraction'] * 100:5.1f} %] {info['message']}")

    return progress


def stderr_line(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def calibrate_simulated(cfg: Config, name: str, kappa_range: tuple[float, float] | None = None,
                        progress: Callable[[dict], None] | None = None,
                        sessions_dir: Path | str | None = None) -> Calibration:
    """Calibration drives on a fresh simulated plant, on a virtual clock; the fitted result.
    With `sessions_dir`, recorded as a calibration session there (`meta["session"]` names it)."""
    job = CalibrationJob(cfg, name, lambda path: simulated_calibration_rig(cfg, VirtualClock()),
                         kappa_range, progress=progress, sessions_dir=sessions_dir)
    return job.run()


def calibration_session_path(cal: Calibration, sessions_dir: Path | str) -> Path | None:
    """The session folder a calibration came from, if it is in `sessions_dir`."""
    folder = (cal.meta.get("session") or {}).get("folder")
    path = Path(sessions_dir) / folder if folder else None
    return path if path is not None and path.is_dir() else None


def save_with_figure(cal: Calibration, sessions_dir: Path, session_path: Path | None = None) -> Path:
    """Into the library (json and png), and into a session folder: `session_path`, else the
    calibration session it came from. Returns the json."""
    path = save_to_library(cal, sessions_dir)
    plot_calibration(cal, path.with_suffix(".png"))
    session_path = session_path or calibration_session_path(cal, sessions_dir)
    if session_path is not None:
        save_calibration(cal, session_path / "calibration.json")
        plot_calibration(cal, session_path / "calibration.png")
    return path


def calibrate_for_run(setup: Setup, say: Progress) -> Setup:
    """`--batch --calibrate`: drive and fit on the simulator (a calibration session in the
    sessions folder), save to the library; the Setup with it for the laps."""
    if not setup.simulated:
        raise DozerError("--calibrate drives the calibration on the simulator only in this version; "
                         "on hardware use the TUI's calibration screen")
    profile = setup.cfg.run.sim_profile
    say(f"calibrating on the simulator ({profile} profile) ...")
    cal = calibrate_simulated(setup.cfg, default_calibration_name(f"sim-{profile}"),
                              trajectory_kappa_range([setup.trajectory]),
                              calibration_progress_lines(say), sessions_dir=setup.sessions_dir)
    path = save_with_figure(cal, setup.sessions_dir)
    say(f"calibration saved: {path} (session {calibration_session_path(cal, setup.sessions_dir)})")
    return dataclasses.replace(setup, calibration=cal, calibration_ref=str(path))
