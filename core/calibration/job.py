"""A calibration as a headless job (start / progress / abort / result), driven alike by the TUI,
`dozer-tui calibration run` and `--batch --calibrate`: its session folder, its rig (simulated or
real instruments, opened by the caller's `open_rig`), the plan driven by the control loop
(`procedure.CalibrationRun`) and the operator's handshake before each drive."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from ..interfaces import DozerError
from .drives import PlannedDrive, plan_calibration

if TYPE_CHECKING:
    from ..config import Config
    from ..interfaces import Clock, PositionSource, TrackCommandSink
    from .model import Calibration
    from .procedure import CalibrationRun


@dataclass
class Rig:
    """What the calibration drives run on. move(prism_pose): the simulator carries the plant
    there itself; None on hardware, where the operator does. raw_logs: the real drivers' line
    logs (in the calibration's session folder)."""

    source: PositionSource
    sink: TrackCommandSink
    clock: Clock
    move: Callable[[tuple[float, float, float]], None] | None
    seed: int
    close: Callable[[], None] = lambda: None
    raw_logs: list[str] = field(default_factory=list)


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
    """One calibration: a session folder (with `sessions_dir`), the rig, the plan driven by the
    control loop (`core.calibration.procedure.CalibrationRun`), the fit.

    `run()` drives it in the calling thread and returns the Calibration (DozerError with the
    run's reason if it ends otherwise); `start()` drives it in a thread of its own, and `result`,
    `error`, `aborted` tell how it ended; `session_path` is its session folder (None without
    `sessions_dir`). `open_rig(session_path)` opens the instruments (their raw logs in the
    folder). The callbacks run in the driving thread: `progress(info)` per update of the drives
    (`latest` keeps the newest), `reposition(request)` before each drive when `ask` is set or the
    rig cannot move the dozer itself (then the job waits for `request.answer`), `finished(job)`
    once at the end of a started job.
    """

    def __init__(self, cfg: Config, name: str, open_rig: Callable[[Path | None], Rig],
                 kappa_range: tuple[float, float] | None = None, *, ask: bool = False,
                 progress: Callable[[dict], None] | None = None,
                 reposition: Callable[[RepositionRequest], None] | None = None,
                 finished: Callable[[CalibrationJob], None] | None = None,
                 sessions_dir: Path | str | None = None, total_station: str = "sim",
                 box_port: str | None = None) -> None:
        self.cfg, self.name, self.kappa_range, self.ask = cfg, name, kappa_range, ask
        self.plan: list[PlannedDrive] = plan_calibration(cfg, kappa_range)  # the one driven
        self.sessions_dir = Path(sessions_dir) if sessions_dir is not None else None
        self.total_station, self.box_port = total_station, box_port
        self.rig: Rig | None = None
        self.runner: CalibrationRun | None = None
        self.session_path: Path | None = None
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
        """End at the loop's next pass (the tracks stop); a pending reposition request is
        refused."""
        self._abort.set()
        runner = self.runner
        if runner is not None:
            runner.request_stop("calibration stopped by the operator; tracks stopped")
        req = self._request
        if req is not None:
            req.answer(False)

    def emergency_stop(self) -> None:
        """The tracks stop now (not at the loop's next pass), then the job ends (aborted)."""
        self._abort.set()
        runner = self.runner
        if runner is not None:
            runner.estop("emergency stop during the calibration; tracks stopped")
        else:
            rig = self.rig
            if rig is not None:
                try:
                    rig.sink.stop_tracks(rig.clock.now())
                except Exception:  # the loop's own stop follows
                    pass
        req = self._request
        if req is not None:
            req.answer(False)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run_recorded, name="calibration",
                                        daemon=True)
        self._thread.start()

    def _run_recorded(self) -> None:
        try:
            self.result = self.run()
        except DozerError as exc:
            self.error, self.aborted = str(exc), self.should_stop()
        except Exception as exc:  # a bug or a driver fault: the loop's safe stop ran
            self.error = f"calibration failed: {exc!r}"
        finally:
            self._done.set()
            self._on_finished(self)

    def run(self) -> Calibration:
        # the control loop's package imports the Kalman filter (filterpy, over a second): only a
        # calibration pays it, not every `dozer-tui` command that imports this module
        from .procedure import CalibrationRun, open_calibration_session

        simulated = self.total_station == "sim"
        writer = None
        if self.sessions_dir is not None:
            writer = open_calibration_session(self.sessions_dir, self.cfg, self.name, self.plan,
                                              simulated=simulated,
                                              total_station=self.total_station,
                                              box_port=self.box_port)
            self.session_path = writer.path
        try:
            rig = self._open_rig(self.session_path)
        except Exception as exc:
            if writer is not None:
                writer.close("aborted", f"could not start: cannot open the instruments: {exc}")
            raise DozerError(f"cannot open the instruments: {exc}") from exc
        self.rig = rig
        try:
            reposition = rig.move
            if self.ask or reposition is None:
                drives = iter(self.plan)

                def reposition(pose) -> None:
                    self._ask_operator(next(drives), pose, rig.move)

            if writer is not None:
                writer.update_manifest(raw_logs=[Path(path).name for path in rig.raw_logs],
                                       instruments={"total_station": rig.source.identity(),
                                                    "interface_box": rig.sink.identity()})
            runner = CalibrationRun(self.cfg, self.plan, rig.source, rig.sink, rig.clock,
                                    reposition, self.name, writer=writer,
                                    progress=self._progress, seed=rig.seed)
            self.runner = runner
            if self.should_stop():  # aborted while the instruments opened
                runner.request_stop("calibration stopped by the operator; tracks stopped")
            result = runner.run()
        finally:
            rig.close()
        if result.status != "completed" or runner.calibration is None:
            raise DozerError(result.reason)
        return runner.calibration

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


