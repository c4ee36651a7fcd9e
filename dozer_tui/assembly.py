"""A lap session put together from its resolved `options.Setup`: the session folder and its
manifest, the instruments, the runner. `--batch`, the TUI, sweeps, tuning and the bench all go
through `prepare_run`, so every path drives the same code. Imports no textual.
"""

from __future__ import annotations

import dataclasses
import socket
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from core.calibration import Calibration, save_calibration
from core.config import Config, ControllerConfig, to_dict
from core.controllers import build_controller, law_record, resolve_law
from core.interfaces import Clock, VirtualClock
from core.session import SessionWriter, recover_crashed, software_version
from core.trajectory import export_csv, load_for_run
from core.trajectory.transform import design_elements, transform_of
from core.vehicle import ideal_kappa_of_p, ideal_p_of_kappa

from .instruments import Instruments, open_instruments
from .options import Setup

if TYPE_CHECKING:
    from core.runner import Runner

Progress = Callable[[str], None]


def calibration_description(setup: Setup) -> str:
    """The manifest's `calibration`: the calibration's file or name, or the ideal map's gauge."""
    cal = setup.calibration
    if cal is None:
        return f"none: ideal eq. (9) with effective gauge {setup.cfg.controller.effective_gauge_m} m"
    return setup.calibration_ref or cal.name


def manifest_for(setup: Setup, calibration_desc: str) -> dict:
    traj = setup.trajectory
    transform = transform_of(traj)  # a road design brought onto the floor: how, to map back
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
                       "digest": traj.digest(),
                       **({"closure": traj.closure.record()} if traj.closure is not None else {}),
                       **({"transform": {**transform.record(), "elements": design_elements(traj)}}
                          if transform is not None else {})},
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
    """The controller of a session: its name, origin (built-in, or a plug-in's module or file
    with its sha256), params as configured and gains as used (the LQR forms: in curvature units,
    computed for this run's speed and period; they do not depend on the steering map)."""
    c = setup.cfg.controller
    ideal = ideal_p_of_kappa(c.effective_gauge_m), ideal_kappa_of_p(c.effective_gauge_m)
    offset = setup.cfg.vehicle.prism_offset_m if setup.trajectory.guided_point == "prism" else 0.0
    ctl = build_controller(setup.cfg, *ideal, offset)
    return {"name": c.name, "feedforward": c.precontrol and c.feedforward,
            "guided_point": setup.trajectory.guided_point, **law_record(setup.cfg, ctl)}


def session_label(setup: Setup) -> str:
    c = setup.cfg
    parts = [setup.trajectory.name,
             "sim-" + c.run.sim_profile if setup.simulated else "hw",
             # the law's name unless it is the default
             *([resolve_law(c.controller.name).name]
               if c.controller.name != ControllerConfig.name else []),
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
    from core.runner import Runner, plan_lap_run

    if recover:
        damaged: list[tuple[Path, str]] = []
        recover_crashed(setup.sessions_dir, damaged=damaged)
        for path, why in damaged if progress is not None else ():
            progress(f"warning: session {path.name} is damaged and was left as it is: {why}")
    plan = plan_lap_run(setup.cfg, setup.trajectory, setup.calibration)
    setup = dataclasses.replace(setup, cfg=plan.cfg, trajectory=plan.trajectory)
    writer = writer_class(setup.sessions_dir, session_label(setup),
                          {**manifest_for(setup, calibration_description(setup)),
                           "steering_map": plan.steering_map},
                          per_cycle_files=per_cycle_files, sample_columns=plan.sample_columns,
                          clock=clock.now)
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
                        truth=inst.truth, p_of_kappa=plan.p_of_kappa, kappa_of_p=plan.kappa_of_p,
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
