"""A simulated lap session from the engine alone (core and drivers), for the tests of the
engine: the runner, a session writer and the simulated rig, put together as
`dozer_tui.assembly.prepare_run` puts them together for the simulator (the guided point, the
calibration, the start pose, the sample columns, trajectory.csv), without the program's
manifest, label or instruments factory. `tests/test_batch_e2e.py` checks that it drives what
`--batch` drives, byte for byte."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from core.calibration import Calibration
from core.config import Config, to_dict
from core.interfaces import Clock, PositionSource, VirtualClock
from core.plant import Plant
from core.session import SessionWriter
from core.trajectory import Trajectory, export_csv, load_for_run
from drivers.simulated import simulated_rig


def simulated_run(cfg: Config, sessions_dir: Path, *, trajectory: Trajectory | None = None,
                  calibration: Calibration | None = None, clock: Clock | None = None,
                  writer_class: Callable[..., SessionWriter] = SessionWriter,
                  wrap_source: Callable[[PositionSource], PositionSource] | None = None,
                  label: str = "engine"):
    """(runner, writer, sink) of one lap session on the simulated rig, not yet run (the sink:
    the simulated interface box, whose commands a test reads).

    `trajectory`: instead of the one `cfg` names. `wrap_source`: the simulated station as
    another instrument reports it (in the file's frame, say): the run then takes it as a real
    one, not in the local frame and without the plant's truth."""
    from core.runner import Runner, plan_lap_run

    plan = plan_lap_run(cfg, trajectory if trajectory is not None else load_for_run(cfg),
                        calibration)
    cfg, traj = plan.cfg, plan.trajectory
    clock = clock if clock is not None else VirtualClock()
    e, n, heading = traj.to_local().start_pose()
    offset = cfg.plant.prism_offset_m if traj.guided_point == "prism" else 0.0
    plant, source, sink = simulated_rig(cfg, Plant.start_pose_for_prism(e, n, heading, offset),
                                        cfg.run.seed, t0_s=clock.now())
    manifest = {"label": label, "seed": cfg.run.seed, "excluded_laps": list(cfg.run.excluded_laps),
                "config": to_dict(cfg)}
    writer = writer_class(Path(sessions_dir), label, manifest, sample_columns=plan.sample_columns)
    export_csv(traj, writer.path / "trajectory.csv")
    real = wrap_source is not None
    runner = Runner(cfg, traj, wrap_source(source) if real else source, sink, clock,
                    writer=writer, truth=None if real else plant, p_of_kappa=plan.p_of_kappa,
                    kappa_of_p=plan.kappa_of_p, instruments_local=not real)
    return runner, writer, sink


def run_to_end(cfg: Config, sessions_dir: Path, **kwargs):
    """`simulated_run`, run to its end: (result, summary, session path)."""
    runner, writer, _ = simulated_run(cfg, sessions_dir, **kwargs)
    result = runner.run()
    return result, writer.summary, writer.path
