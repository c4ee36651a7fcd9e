"""Services beside the UI: the calibration job (start, progress, abort, the reposition handshake,
result) that the app and the commands drive alike, its rigs, and saving what it fitted.

The lap session itself is put together in `assembly.prepare_run`, its instruments opened in
`instruments`. Imports no textual.
"""

from __future__ import annotations

import dataclasses
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from core.calibration import (Calibration, default_calibration_name, plot_calibration,
                              save_calibration, save_to_library)
from core.calibration.drives import PlannedDrive, plan_calibration, run_calibration, trajectory_kappa_range
from core.config import Config
from core.interfaces import (Clock, DozerError, PacedClock, PositionSource, RealClock,
                             TrackCommandSink, VirtualClock)
from core.plant import Plant
from drivers.simulated import simulated_rig

from .assembly import Progress
from .instruments import open_instruments
from .options import RunOptions, Setup, setup_for_screens


# ---- calibration ----------------------------------------------------------------------------------

@dataclass
class Rig:
    """What the calibration drives run on. move(prism_pose): the simulator carries the plant
    there itself; None on hardware, where the operator does."""

    source: PositionSource
    sink: TrackCommandSink
    clock: Clock
    move: Callable[[tuple[float, float, float]], None] | None
    seed: int
    close: Callable[[], None] = lambda: None


def simulated_calibration_rig(cfg: Config, clock: Clock) -> Rig:
    """A fresh simulated plant for the calibration drives (the same profile as the laps, another
    stretch of noise); `move` repositions the stopped plant as the operator would carry it."""
    seed = cfg.run.seed + 1000
    plant, source, sink = simulated_rig(cfg, (0.0, 0.0, 0.0), seed)
    d = cfg.plant.prism_offset_m

    def move(prism_pose: tuple[float, float, float]) -> None:
        e, n, heading = prism_pose
        plant.reposition(Plant.start_pose_for_prism(e, n, heading, d))

    return Rig(source, sink, clock, move, seed)


def open_calibration_rig(options: RunOptions, cfg: Config, speed_factor: float | None) -> Rig:
    """The rig for a calibration chosen on the screens (blocks while real drivers open).
    Simulator: a virtual clock if `speed_factor` is None, else one paced at most that many times
    faster than the wall clock (lockstep: the plant moves only with the drives' loop)."""
    if options.simulated:
        clock = VirtualClock() if speed_factor is None else PacedClock(speed_factor)
        return simulated_calibration_rig(cfg, clock)
    setup = dataclasses.replace(setup_for_screens(options), cfg=cfg)
    clock = RealClock()
    inst = open_instruments(setup, clock)
    return Rig(inst.source, inst.sink, clock, None, options.seed, inst.close)


@dataclass
class RepositionRequest:
    """The job asks the operator to put the dozer at a drive's start pose; the UI answers."""

    drive: int  # 1-based
    drives: int
    p: float
    speed_mps: float
    pose: tuple[float, float, float]  # prism E [m], N [m], heading [rad]
    answered: threading.Event = field(default_factory=threading.Event)
    go_on: bool = False

    def answer(self, go_on: bool) -> None:
        self.go_on = bool(go_on)
        self.answered.set()


class CalibrationJob:
    """One calibration: open the rig, drive the plan, fit.

    `run()` drives it in the calling thread and returns the Calibration (DozerError if it ends
    early); `start()` drives it in a thread of its own, and `result`, `error`, `aborted` tell how
    it ended. The callbacks run in the driving thread: `progress(info)` per update of
    `core.calibration.drives.run_calibration` (`latest` keeps the newest), `reposition(request)`
    before each drive when `ask` is set or the rig cannot move the dozer itself (then the job
    waits for `request.answer`), `finished(job)` once at the end of a started job.
    """

    def __init__(self, cfg: Config, name: str, open_rig: Callable[[], Rig],
                 kappa_range: tuple[float, float] | None = None, *, ask: bool = False,
                 progress: Callable[[dict], None] | None = None,
                 reposition: Callable[[RepositionRequest], None] | None = None,
                 finished: Callable[[CalibrationJob], None] | None = None) -> None:
        self.cfg, self.name, self.kappa_range, self.ask = cfg, name, kappa_range, ask
        self.plan: list[PlannedDrive] = plan_calibration(cfg, kappa_range)  # the one driven
        self.rig: Rig | None = None
        self.result: Calibration | None = None
        self.error = ""
        self.aborted = False
        self.latest: dict = {}
        self._open_rig = open_rig
        self._on_progress = progress or (lambda info: None)
        self._on_reposition = reposition
        self._on_finished = finished or (lambda job: None)
        self._abort = threading.Event()
        self._request: RepositionRequest | None = None
        self._thread: threading.Thread | None = None
        self._done = threading.Event()

    @property
    def running(self) -> bool:
        return self._thread is not None and not self._done.is_set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """True once a started job has ended."""
        return self._done.wait(timeout_s)

    def should_stop(self) -> bool:
        return self._abort.is_set()

    def abort(self) -> None:
        """End at the next check (the tracks stop); a pending reposition request is refused."""
        self._abort.set()
        req = self._request
        if req is not None:
            req.answer(False)

    def emergency_stop(self) -> None:
        """The tracks stop now (not at the job's next check), then the job ends."""
        rig = self.rig
        if rig is not None:
            try:
                rig.sink.stop_tracks(rig.clock.now())
            except Exception:  # the job's own stop follows in its finally
                pass
        self.abort()

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run_recorded, name="calibration",
                                        daemon=True)
        self._thread.start()

    def _run_recorded(self) -> None:
        try:
            self.result = self.run()
        except DozerError as exc:
            self.error, self.aborted = str(exc), self.should_stop()
        except Exception as exc:  # a bug or a driver fault: the tracks were stopped by finally
            self.error = f"calibration failed: {exc!r}"
        finally:
            self._done.set()
            self._on_finished(self)

    def run(self) -> Calibration:
        try:
            rig = self._open_rig()
        except Exception as exc:
            raise DozerError(f"cannot open the instruments: {exc}") from exc
        self.rig = rig
        try:
            reposition = rig.move
            if self.ask or reposition is None:
                drives = iter(self.plan)

                def reposition(pose) -> None:
                    self._ask_operator(next(drives), pose, rig.move)

            return run_calibration(self.cfg, rig.source, rig.sink, rig.clock, reposition,
                                   self.name, kappa_range=self.kappa_range,
                                   progress=self._progress, should_stop=self.should_stop,
                                   seed=rig.seed)
        finally:
            rig.close()

    def _progress(self, info: dict) -> None:
        self.latest = info
        self._on_progress(info)

    def _ask_operator(self, drive: PlannedDrive, pose, move) -> None:
        """Wait until the operator has put the dozer at `pose` (or refused, or aborted)."""
        req = RepositionRequest(drive.index + 1, len(self.plan), drive.p, drive.speed_mps,
                                tuple(pose))
        if self._on_reposition is None:
            raise DozerError("the dozer must be carried to each start pose, but nobody is asked")
        self._request = req
        if self.should_stop():
            req.answer(False)
        self._on_reposition(req)
        while not req.answered.wait(0.1):
            if self.should_stop():
                break
        self._request = None
        if not req.go_on:
            self._abort.set()
            raise DozerError(f"calibration aborted before drive {req.drive} of {req.drives}: the "
                             f"dozer was not put at its start pose; tracks stopped")
        if move is not None:
            move(pose)  # simulator rehearsal: the plant is carried there as the operator said


def calibration_progress_lines(say: Progress) -> Callable[[dict], None]:
    """A calibration progress callback that says one line as each drive starts and is fitted."""
    def progress(info: dict) -> None:
        if "result" in info or info.get("drive_fraction", 0) == 0:
            say(f"[{info['total_fraction'] * 100:5.1f} %] {info['message']}")

    return progress


def stderr_line(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def calibrate_simulated(cfg: Config, name: str, kappa_range: tuple[float, float] | None = None,
                        progress: Callable[[dict], None] | None = None) -> Calibration:
    """Calibration drives on a fresh simulated plant, on a virtual clock; the fitted result."""
    job = CalibrationJob(cfg, name, lambda: simulated_calibration_rig(cfg, VirtualClock()),
                         kappa_range, progress=progress)
    return job.run()


def save_with_figure(cal: Calibration, sessions_dir: Path, session_path: Path | None = None) -> Path:
    """Into the library (json and png), and into a session folder if given. Returns the json."""
    path = save_to_library(cal, sessions_dir)
    plot_calibration(cal, path.with_suffix(".png"))
    if session_path is not None:
        save_calibration(cal, session_path / "calibration.json")
        plot_calibration(cal, session_path / "calibration.png")
    return path


def calibrate_for_run(setup: Setup, say: Progress) -> Setup:
    """`--batch --calibrate`: drive and fit on the simulator, save to the library; the Setup
    with it for the laps."""
    if not setup.simulated:
        raise DozerError("--calibrate drives the calibration on the simulator only in this version; "
                         "on hardware use the TUI's calibration screen")
    profile = setup.cfg.run.sim_profile
    say(f"calibrating on the simulator ({profile} profile) ...")
    cal = calibrate_simulated(setup.cfg, default_calibration_name(f"sim-{profile}"),
                              trajectory_kappa_range([setup.trajectory]),
                              calibration_progress_lines(say))
    path = save_with_figure(cal, setup.sessions_dir)
    say(f"calibration saved: {path}")
    return dataclasses.replace(setup, calibration=cal, calibration_ref=str(path))
