"""Services beside the UI: the instruments (one factory, simulated or real), a lap session put
together (session folder, instruments, runner), the connection check and the calibration job.

`--batch`, the commands and the TUI all go through these, so every path drives the same code.
Imports no textual.
"""

from __future__ import annotations

import dataclasses
import socket
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from core.calibration import (Calibration, apply_calibration, default_calibration_name,
                              plot_calibration, save_calibration, save_to_library)
from core.calibration.drives import (PlannedDrive, plan_calibration, run_calibration,
                                  trajectory_kappa_range)
from core.config import Config, to_dict
from core.controllers import build_controller, guided_point_for, term_columns
from core.interfaces import (Clock, ConfigError, DozerError, PacedClock, PositionSource, RealClock,
                             TrackCommandSink, VirtualClock)
from core.plant import Plant
from core.session import SAMPLE_COLUMNS, SessionWriter, recover_crashed, software_version
from core.trajectory import Trajectory, check_drivable, export_csv, load_for_run
from core.vehicle import ideal_kappa_of_p, ideal_p_of_kappa
from drivers.geocom import GeoComSetup, GeoComTotalStation
from drivers.interface_box import InterfaceBox
from drivers.simulated import simulated_rig
from drivers.sps930 import Sps930Settings, Sps930Stream

from .options import RunOptions

if TYPE_CHECKING:
    from core.runner import Runner

Progress = Callable[[str], None]


# ---- instruments --------------------------------------------------------------------------------

@dataclass
class Instruments:
    source: PositionSource
    sink: TrackCommandSink
    truth: Plant | None = None  # the simulator's plant: the true path beside the measured one
    local: bool = False  # reports in the trajectory's local frame (the simulator), not the file's
    raw_logs: list[str] = field(default_factory=list)
    closers: list[Callable[[], None]] = field(default_factory=list)

    def close(self) -> None:
        for close in self.closers:
            try:
                close()
            except Exception:
                pass


def open_total_station(kind: str, port: str, cfg: Config, baud: int | None,
                       clock: Callable[[], float], raw_log_path: str | None = None) -> PositionSource:
    """The real total-station driver `kind` ("geocom" or "sps930") on `port`, set up from `cfg`."""
    ts = cfg.total_station
    if kind == "geocom":
        kwargs = {"baud": baud} if baud else {}
        gsetup = GeoComSetup(station=(ts.station_e_m, ts.station_n_m, ts.station_h_m, 0.0))
        return GeoComTotalStation(port, setup=gsetup, clock=clock, raw_log_path=raw_log_path,
                                  **kwargs)
    sp = cfg.sps930
    settings = Sps930Settings(
        record_format=sp.record_format, angle_unit=sp.angle_unit,
        station_e_m=ts.station_e_m, station_n_m=ts.station_n_m, station_h_m=ts.station_h_m,
        instrument_height_m=sp.instrument_height_m, reflector_height_m=sp.reflector_height_m,
        orientation_rad=sp.orientation_rad, time_label=sp.time_label or None,
        time_format=sp.time_format, latency_s=sp.latency_s, lost_after_s=sp.lost_after_s)
    return Sps930Stream(port, settings, baud=baud or sp.baud, clock=clock, raw_log_path=raw_log_path)


def open_box(port: str, cfg: Config, clock: Callable[[], float],
             raw_log_path: str | None = None) -> InterfaceBox:
    """The interface-box driver on `port`, with the configured voltage map."""
    return InterfaceBox(port, voltage=cfg.voltage, clock=clock, raw_log_path=raw_log_path)


@dataclass
class Setup:
    """Everything the operator chose for one lap session, resolved: config and trajectory."""

    cfg: Config
    trajectory: Trajectory
    sessions_dir: Path
    calibration: Calibration | None = None
    calibration_ref: str = ""
    total_station: str = "sim"  # "sim", "geocom:PORT" or "sps930:PORT"
    box_port: str | None = None
    baud: int | None = None
    label: str = ""

    @property
    def simulated(self) -> bool:
        return self.total_station == "sim"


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


def start_pose(setup: Setup) -> tuple[float, float, float]:
    """CG pose that puts the guided point on the trajectory's start, facing along it, in the
    trajectory's local frame (where the simulator runs)."""
    e, n, heading = setup.trajectory.to_local().start_pose()
    d = setup.cfg.plant.prism_offset_m if setup.trajectory.guided_point == "prism" else 0.0
    return Plant.start_pose_for_prism(e, n, heading, d)


def open_instruments(setup: Setup, clock: Clock, session_path: Path | None = None) -> Instruments:
    """The simulated rig, or the real drivers (their raw line logs in `session_path` if given)."""
    cfg = setup.cfg
    if setup.simulated and setup.box_port is None:
        plant, source, sink = simulated_rig(cfg, start_pose(setup), cfg.run.seed, t0_s=clock.now())
        return Instruments(source, sink, truth=plant, local=True)
    kind, _, port = setup.total_station.partition(":")
    if kind == "sim":
        raise ConfigError("the simulator drives its own simulated interface box: leave out --box, "
                          "or give a real total station with --total-station geocom:PORT")
    if kind not in ("geocom", "sps930") or not port:
        raise ConfigError(f"--total-station must be 'sim', 'geocom:PORT' or 'sps930:PORT', "
                          f"got '{setup.total_station}'")
    if setup.box_port is None:
        raise ConfigError("real instruments need the interface box port too: --box PORT")
    ts_log = str(session_path / "total_station_raw.log") if session_path else None
    box_log = str(session_path / "rc_box_raw.log") if session_path else None
    box = open_box(setup.box_port, cfg, clock.now, box_log)
    try:
        source = open_total_station(kind, port, cfg, setup.baud, clock.now, ts_log)
    except Exception:
        box.close()
        raise
    return Instruments(source, box, raw_logs=[path for path in (ts_log, box_log) if path],
                       closers=[box.close])


def check_connection(options: RunOptions, listen_s: float = 2.0) -> tuple[bool, list[str]]:
    """Open the chosen real drivers, report what they say (identity, lock, position rate), close
    them. Blocks for seconds: call it from a worker thread. Returns (all ok, lines)."""
    if not options.ts_port:
        return False, ["no total-station port chosen: pick one from the list or type a path "
                       "or URL (e.g. /dev/ttyUSB0, socket://host:port)"]
    cfg = options.to_config()
    lines: list[str] = []
    ok = True
    ts = None
    try:
        ts = open_total_station(options.source, options.ts_port, cfg, options.baud, time.monotonic)
        ident = ts.identity()
        lines.append("total station: " + ", ".join(f"{k} {v}" for k, v in ident.items()
                                                   if v not in ("", None)))
        ts.start(time.monotonic())  # blocks until the prism is locked
        t0 = time.monotonic()
        n = 0
        t_end = time.monotonic() + listen_s
        while time.monotonic() < t_end:
            n += len(ts.poll(time.monotonic()))
            time.sleep(0.02)  # a poll cadence, not a synchronisation
        span = time.monotonic() - t0
        lines.append(f"lock: {ts.lock_state()}; {n} positions in {span:.1f} s after the lock = "
                     f"{n / span:.1f} Hz")
    except Exception as exc:
        ok = False
        lines.append(f"total station on {options.ts_port}: {exc}")
        lines.append("check: cable and port name, baud rate (GeoCOM default 19200), the "
                     "instrument is on and in GeoCOM/online mode, the prism is in view")
    finally:
        if ts is not None:
            try:
                ts.stop()
            except Exception:
                pass
    if not options.box_port:
        lines.append("interface box: no port chosen")
        return False, lines
    box = None
    try:
        box = open_box(options.box_port, cfg, time.monotonic).open()
        ident = box.identity()
        lines.append("interface box: " + ", ".join(f"{k} {v}" for k, v in ident.items()
                                                   if v not in ("", None)))
    except Exception as exc:
        ok = False
        lines.append(f"interface box on {options.box_port}: {exc}")
        lines.append("check: the box is powered, its USB cable, and the port name")
    finally:
        if box is not None:
            try:
                box.close()
            except Exception:
                pass
    return ok, lines


# ---- a lap session ------------------------------------------------------------------------------

def precontrol_maps(setup: Setup):
    """(p_of_kappa, kappa_of_p, description) from the calibration, or None for the ideal map."""
    cal = setup.calibration
    if cal is None:
        return None, None, (f"none: ideal eq. (9) with effective gauge "
                            f"{setup.cfg.controller.effective_gauge_m} m")
    pts = setup.trajectory.points(0.05)["curvature_1pm"]
    cal.check_covers(float(pts.min()), float(pts.max()), setup.cfg.run.speed_mps)
    return cal.p_of_kappa, cal.kappa_of_p, setup.calibration_ref or cal.name


def manifest_for(setup: Setup, calibration_desc: str) -> dict:
    traj = setup.trajectory
    c = setup.cfg
    return {
        "label": setup.label,
        "software": {"name": "dozer-tui", "version": software_version()},
        "host": socket.gethostname(),
        "mode": "simulator" if setup.simulated else "hardware",
        "seed": c.run.seed,
        "sim_profile": c.run.sim_profile if setup.simulated else None,
        "trajectory": {"name": traj.name, "source": traj.source, "length_m": traj.length_m,
                       "closed": traj.closed, "guided_point": traj.guided_point,
                       "digest": traj.digest()},
        "calibration": calibration_desc,
        "laps": c.run.laps,
        "speed_mps": c.run.speed_mps,
        "precontrol": c.controller.precontrol,
        "controller": controller_record(setup),
        "filter": c.filter.enabled,
        "excluded_laps": list(c.run.excluded_laps),
        "total_station": setup.total_station,
        "rc_port": setup.box_port,  # the interface box's port; the key is kept for old readers
        "voltage_map": to_dict(c.voltage),
        "config": to_dict(c),
    }


def controller_record(setup: Setup) -> dict:
    """The controller of a session and its gains as used (the LQR forms: in curvature units,
    computed for this run's speed and period; they do not depend on the steering map)."""
    c = setup.cfg.controller
    ideal = ideal_p_of_kappa(c.effective_gauge_m), ideal_kappa_of_p(c.effective_gauge_m)
    offset = setup.cfg.vehicle.prism_offset_m if setup.trajectory.guided_point == "prism" else 0.0
    ctl = build_controller(setup.cfg, *ideal, offset)
    return {"name": c.name, "feedforward": c.precontrol and c.feedforward,
            "guided_point": setup.trajectory.guided_point, "gains": ctl.gains()}


def session_label(setup: Setup) -> str:
    c = setup.cfg
    parts = [setup.trajectory.name,
             "sim-" + c.run.sim_profile if setup.simulated else "hw",
             *([c.controller.name] if c.controller.name != "pid" else []),
             "ff" if c.controller.precontrol else "noff",
             "kf" if c.filter.enabled else "nokf",
             f"s{c.run.seed}"]
    return setup.label or "_".join(parts)


def prepare_run(setup: Setup, clock: Clock, progress: Progress | None = None, *,
                writer_class: type[SessionWriter] = SessionWriter, per_cycle_files: bool = True,
                recover: bool = True) -> tuple[Runner, SessionWriter, Instruments]:
    """Create the session folder, the instruments and the runner. Returns (runner, writer, inst).

    The session exists before the instruments are opened so that their raw line logs land in it;
    if opening them fails, the session is closed as aborted with the reason. A sweep passes
    `per_cycle_files=False` (manifest and summary only) and `recover=False` (it recovers the
    folder once, not before each of its thousands of runs).
    """
    # the runner's Kalman filter (filterpy) takes over a second to import: only a run pays it,
    # not every `dozer-tui` command
    from core.runner import Runner

    if recover:
        damaged: list[tuple[Path, str]] = []
        recover_crashed(setup.sessions_dir, damaged=damaged)
        for path, why in damaged if progress is not None else ():
            progress(f"warning: session {path.name} is damaged and was left as it is: {why}")
    guided = guided_point_for(setup.cfg, setup.trajectory.guided_point)
    if guided != setup.trajectory.guided_point:
        setup = dataclasses.replace(setup, trajectory=setup.trajectory.with_guided_point(guided))
    if setup.calibration is not None:  # its lag and gauge replace the configured defaults
        setup = dataclasses.replace(setup, cfg=apply_calibration(setup.cfg, setup.calibration))
    p_of_kappa, kappa_of_p, cal_desc = precontrol_maps(setup)
    columns = SAMPLE_COLUMNS + [c for c in term_columns(setup.cfg) if c not in SAMPLE_COLUMNS]
    writer = writer_class(setup.sessions_dir, session_label(setup), manifest_for(setup, cal_desc),
                          per_cycle_files=per_cycle_files, sample_columns=columns, clock=clock.now)
    inst = None
    try:
        inst = open_instruments(setup, clock, writer.path)
        writer.update_manifest(raw_logs=[Path(path).name for path in inst.raw_logs],
                               instruments={"total_station": inst.source.identity(),
                                            "interface_box": inst.sink.identity()})
        if per_cycle_files:
            export_csv(setup.trajectory, writer.path / "trajectory.csv")
        if setup.calibration is not None:
            save_calibration(setup.calibration, writer.path / "calibration.json")
        runner = Runner(setup.cfg, setup.trajectory, inst.source, inst.sink, clock, writer=writer,
                        truth=inst.truth, p_of_kappa=p_of_kappa, kappa_of_p=kappa_of_p,
                        progress=progress, instruments_local=inst.local)
    except BaseException as exc:  # a MemoryError or ctrl+c too: the folder exists, close it
        if inst is not None:
            inst.close()
        try:
            writer.close("aborted", f"could not start: {type(exc).__name__}: {exc}")
        except Exception:  # noqa: BLE001 - the first error is the one to report
            pass
        raise
    return runner, writer, inst


def run_simulated(cfg: Config, sessions_dir: Path, calibration: Calibration | None = None,
                  calibration_ref: str = "", label: str = "", progress: Progress | None = None,
                  **writer_options):
    """One lap session on the simulator, on a virtual clock. Returns (result, summary, path).
    `writer_options`: those of `prepare_run` (writer_class, per_cycle_files, recover)."""
    setup = Setup(cfg=cfg, trajectory=load_for_run(cfg),
                  sessions_dir=Path(sessions_dir), calibration=calibration,
                  calibration_ref=calibration_ref, label=label)
    runner, writer, inst = prepare_run(setup, VirtualClock(), progress, **writer_options)
    try:
        result = runner.run()
    finally:
        inst.close()
    return result, writer.summary, writer.path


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
