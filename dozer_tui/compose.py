"""Puts a lap session together: instruments (simulated or real), session folder, runner.

Shared by `--batch` and the TUI so that both drive exactly the same code path. Imports no textual.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass, field
from pathlib import Path

from core.config import Config, to_dict
from core.interfaces import Clock, ConfigError
from core.plant import Plant
from core.runner import Runner
from core.trajectory import Trajectory


@dataclass
class Instruments:
    source: object
    sink: object
    truth: object | None = None
    plant: Plant | None = None
    raw_logs: list[str] = field(default_factory=list)
    closers: list = field(default_factory=list)

    def close(self) -> None:
        for close in self.closers:
            try:
                close()
            except Exception:
                pass


@dataclass
class Setup:
    """Everything the operator chose for one lap session."""

    cfg: Config
    trajectory: Trajectory
    sessions_dir: Path
    calibration: object | None = None  # core.calibration.Calibration
    calibration_ref: str = ""
    total_station: str = "sim"  # "sim", "geocom:PORT" or "sps930:PORT"
    rc_port: str | None = None
    baud: int | None = None
    label: str = ""

    @property
    def simulated(self) -> bool:
        return self.total_station == "sim"


def start_pose(setup: Setup) -> tuple[float, float, float]:
    """CG pose that puts the guided point on the trajectory's start, facing along it."""
    e, n, heading = setup.trajectory.start_pose()
    d = setup.cfg.plant.prism_offset_m if setup.trajectory.guided_point == "prism" else 0.0
    return Plant.start_pose_for_prism(e, n, heading, d)


def build_instruments(setup: Setup, clock: Clock, session_path: Path | None = None) -> Instruments:
    cfg = setup.cfg
    if setup.simulated and setup.rc_port is None:
        from drivers.simulated import SimulatedRemoteControl, SimulatedTotalStation

        plant = Plant(cfg.plant, start_pose(setup), seed=cfg.run.seed, t0_s=clock.now())
        source = SimulatedTotalStation(plant, cfg.total_station, seed=cfg.run.seed)
        sink = SimulatedRemoteControl(plant, cfg.voltage, cfg.vehicle.max_track_speed_mps)
        return Instruments(source, sink, truth=plant, plant=plant)
    return _real_instruments(setup, clock, session_path)


def _real_instruments(setup: Setup, clock: Clock, session_path: Path | None) -> Instruments:
    kind, _, port = setup.total_station.partition(":")
    if kind == "sim":
        raise ConfigError("the simulator drives its own simulated interface box: leave out --rc, "
                          "or give a real total station with --total-station geocom:PORT")
    if kind not in ("geocom", "sps930") or not port:
        raise ConfigError(f"--total-station must be 'sim', 'geocom:PORT' or 'sps930:PORT', "
                          f"got '{setup.total_station}'")
    if setup.rc_port is None:
        raise ConfigError("real instruments need the interface box port too: --rc PORT")
    inst = Instruments(source=None, sink=None)
    ts_log = str(session_path / "total_station_raw.log") if session_path else None
    rc_log = str(session_path / "rc_box_raw.log") if session_path else None
    from drivers.rcbox import RcBox

    inst.sink = RcBox(setup.rc_port, voltage=setup.cfg.voltage, clock=clock.now, raw_log_path=rc_log)
    inst.closers.append(inst.sink.close)
    try:
        if kind == "geocom":
            from drivers.geocom import GeoComSetup, GeoComTotalStation

            ts = setup.cfg.total_station
            kwargs = {"baud": setup.baud} if setup.baud else {}
            gsetup = GeoComSetup(station=(ts.station_e_m, ts.station_n_m, ts.station_h_m, 0.0))
            inst.source = GeoComTotalStation(port, setup=gsetup, clock=clock.now,
                                             raw_log_path=ts_log, **kwargs)
        else:
            from drivers.sps930 import Sps930Settings, Sps930Stream

            ts, sp = setup.cfg.total_station, setup.cfg.sps930
            settings = Sps930Settings(
                record_format=sp.record_format, angle_unit=sp.angle_unit,
                station_e_m=ts.station_e_m, station_n_m=ts.station_n_m, station_h_m=ts.station_h_m,
                instrument_height_m=sp.instrument_height_m, reflector_height_m=sp.reflector_height_m,
                orientation_rad=sp.orientation_rad, time_label=sp.time_label or None,
                time_format=sp.time_format, latency_s=sp.latency_s, lost_after_s=sp.lost_after_s)
            inst.source = Sps930Stream(port, settings, baud=setup.baud or sp.baud, clock=clock.now,
                                       raw_log_path=ts_log)
    except Exception:
        inst.close()
        raise
    inst.raw_logs = [p for p in (ts_log, rc_log) if p]
    return inst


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
    from dozer_tui.cli import software_version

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
        "filter": c.filter.enabled,
        "excluded_laps": list(c.run.excluded_laps),
        "total_station": setup.total_station,
        "rc_port": setup.rc_port,
        "voltage_map": to_dict(c.voltage),
        "config": to_dict(c),
    }


def session_label(setup: Setup) -> str:
    c = setup.cfg
    parts = [setup.trajectory.name,
             "sim-" + c.run.sim_profile if setup.simulated else "hw",
             "ff" if c.controller.precontrol else "noff",
             "kf" if c.filter.enabled else "nokf",
             f"s{c.run.seed}"]
    return setup.label or "_".join(parts)


def prepare_run(setup: Setup, clock: Clock, progress=None):
    """Create the session folder, the instruments and the runner. Returns (runner, writer, inst).

    The session exists before the instruments are opened so that their raw line logs land in it;
    if opening them fails, the session is closed as aborted with the reason.
    """
    from core.session import SessionWriter, recover_crashed
    from core.trajectory import export_csv

    recover_crashed(setup.sessions_dir)
    p_of_kappa, kappa_of_p, cal_desc = precontrol_maps(setup)
    writer = SessionWriter(setup.sessions_dir, session_label(setup), manifest_for(setup, cal_desc))
    try:
        inst = build_instruments(setup, clock, writer.path)
        writer.update_manifest(raw_logs=[Path(p).name for p in inst.raw_logs],
                               instruments={"total_station": inst.source.identity(),
                                            "interface_box": inst.sink.identity()})
        export_csv(setup.trajectory, writer.path / "trajectory.csv")
        if setup.calibration is not None:
            from core.calibration import save_calibration

            save_calibration(setup.calibration, writer.path / "calibration.json")
    except Exception as exc:
        writer.close("aborted", f"could not start: {exc}")
        raise
    runner = Runner(setup.cfg, setup.trajectory, inst.source, inst.sink, clock, writer=writer,
                    truth=inst.truth, p_of_kappa=p_of_kappa, kappa_of_p=kappa_of_p,
                    progress=progress)
    return runner, writer, inst


def resolve_trajectory(name_or_path: str) -> Trajectory:
    from core.trajectory import load_trajectory

    return load_trajectory(name_or_path)



def run_simulated(cfg: Config, sessions_dir: Path, calibration=None, calibration_ref: str = "",
                  label: str = "", progress=None):
    """One lap session on the simulator, on a virtual clock. Returns (result, summary, path)."""
    import json

    from core.interfaces import VirtualClock

    setup = Setup(cfg=cfg, trajectory=resolve_trajectory(cfg.run.trajectory),
                  sessions_dir=Path(sessions_dir), calibration=calibration,
                  calibration_ref=calibration_ref, label=label)
    runner, writer, inst = prepare_run(setup, VirtualClock(), progress)
    try:
        result = runner.run()
    finally:
        inst.close()
    summary = json.loads((writer.path / "summary.json").read_text())
    return result, summary, writer.path
