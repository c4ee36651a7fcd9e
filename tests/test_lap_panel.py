"""The Live screen's lap panel (the runner snapshot's lap_rms_mm) is Table 2's row of the lap it
names: the lap in progress during a run, the lap just finished once the run has completed."""

from __future__ import annotations

import pytest

from core.analysis import summary_from_columns
from core.config import build_config
from core.interfaces import VirtualClock
from core.session import load_session
from core.trajectory import load_trajectory
from dozer_tui.assembly import prepare_run
from dozer_tui.options import Setup


def _prepared(tmp_path, laps: int = 2):
    cfg = build_config("nominal", overrides={"run": {"laps": laps, "seed": 1,
                                                     "trajectory": "oval"}})
    setup = Setup(cfg=cfg, trajectory=load_trajectory("oval"), sessions_dir=tmp_path)
    return prepare_run(setup, VirtualClock())


def test_the_lap_panel_of_a_completed_run_is_table_2_of_its_last_lap(tmp_path):
    runner, writer, inst = _prepared(tmp_path)
    try:
        result = runner.run()
    finally:
        inst.close()
    assert result.status == "completed", result.reason
    snap = runner.snapshot()
    assert snap.lap_rms_lap == 2 and snap.lap_rms_finished
    session = load_session(writer.path)
    table = summary_from_columns(session.samples, excluded_laps=())["rms_mm"]["laps"]["2"]
    for key in ("straight", "clothoid", "circle", "total"):
        assert snap.lap_rms_mm[key] == pytest.approx(table[key], rel=1e-9), key


def test_the_lap_panel_during_a_run_is_the_lap_in_progress(tmp_path):
    runner, writer, inst = _prepared(tmp_path)
    seen = []
    cycle = runner._cycle

    def watched(now, meas, late_s):
        stop = cycle(now, meas, late_s)
        snap = runner.snapshot()
        if snap.lap == 2 and not seen and snap.station_m > 0.6 * runner.traj.length_m:
            seen.append((snap, now))
        return stop

    runner._cycle = watched
    try:
        runner.run()
    finally:
        inst.close()
    assert seen, "the run never reached the middle of lap 2"
    snap, t_s = seen[0]
    assert snap.lap_rms_lap == 2 and not snap.lap_rms_finished
    samples = load_session(writer.path).samples
    cut = {k: v[samples["t_s"] <= t_s] for k, v in samples.items()}
    table = summary_from_columns(cut, excluded_laps=())["rms_mm"]["laps"]["2"]
    for key in ("straight", "clothoid", "circle", "total"):
        assert snap.lap_rms_mm[key] == pytest.approx(table[key], rel=1e-9), key
