"""The runner's safety envelope, rehearsed with the simulator's fault injection (virtual time).

Each stop: the reason in the manifest, status aborted, the tracks commanded to stop, and the stop
within one cycle of crossing its limit (the row before the last one is still inside, and the
overshoot, the value at the stop minus the limit, is printed in the assertion messages and by
`-s`). Also: laps count only once the path was covered forwards, an open path completes at its
end, and events.jsonl holds one lap_end per lap.
"""

from __future__ import annotations

import contextlib
import io
import math
from pathlib import Path

import numpy as np
import pytest

from core.config import build_config
from core.interfaces import VirtualClock
from core.numeric import wrap_pi
from core.session import load_session
from core.trajectory import load_trajectory
from dozer_tui.assembly import prepare_run
from dozer_tui.cli import main
from dozer_tui.options import Setup

WIDE = {"max_lateral_deviation_m": 10.0, "max_heading_error_rad": 4.0, "floor_margin_m": 100.0}


def run(tmp_path: Path, run_cfg: dict | None = None, plant: dict | None = None,
        station: dict | None = None, trajectory: str = "oval", laps: int = 2):
    overrides = {"run": {"laps": laps, "seed": 4, "trajectory": trajectory, **(run_cfg or {})}}
    if plant:
        overrides["plant"] = plant
    if station:
        overrides["total_station"] = station
    cfg = build_config("nominal", overrides=overrides)
    setup = Setup(cfg=cfg, trajectory=load_trajectory(trajectory), sessions_dir=tmp_path)
    runner, writer, inst = prepare_run(setup, VirtualClock())
    try:
        result = runner.run()
    finally:
        inst.close()
    return result, load_session(writer.path), inst.sink, runner


def assert_safety_stop(result, session, sink, words: str) -> None:
    assert result.status == "aborted", result.reason
    assert session.status == "aborted"
    assert words in session.manifest["exit_reason"], session.manifest["exit_reason"]
    assert session.manifest["exit_reason"].startswith("safety stop")
    assert sink.stopped  # the last thing sent to the tracks was the stop
    assert [e["type"] for e in session.events].count("run_end") == 1


@pytest.mark.parametrize("fault", ["left-stuck", "right-stuck", "runaway"])
def test_a_track_fault_ends_in_the_deviation_stop_within_one_cycle(tmp_path, fault):
    # the heading limit out of the way: a stuck track pivots the dozer, and its heading error may
    # cross 0.8 rad first (the heading stop has a test of its own)
    result, session, sink, _ = run(tmp_path, plant={"track_fault": fault, "track_fault_at_s": 20.0},
                                   run_cfg={"max_heading_error_rad": 3.0})
    assert_safety_stop(result, session, sink, "lateral deviation")
    dev_mm = np.abs(session.samples["ctrl_lat_dev_mm"])
    t = session.samples["t_s"]
    limit_mm = 50.0
    overshoot_mm = dev_mm[-1] - limit_mm
    msg = f"{fault}: stop at t = {t[-1]:.2f} s, overshoot {overshoot_mm:.2f} mm"
    print(msg)
    assert t[-1] > 20.0, msg
    assert dev_mm[-1] > limit_mm and dev_mm[-2] <= limit_mm, msg  # the first cycle beyond
    # one 0.1 s cycle at the plant's top track speed (0.25 m/s) moves the guided point 25 mm at most
    assert overshoot_mm < 25.0, msg
    assert session.manifest["exit_reason"].endswith("tracks stopped")


def test_the_heading_stop_within_one_cycle(tmp_path):
    result, session, sink, runner = run(
        tmp_path, run_cfg={"max_lateral_deviation_m": 10.0, "floor_margin_m": 100.0},
        plant={"track_fault": "left-stuck", "track_fault_at_s": 20.0})
    assert_safety_stop(result, session, sink, "heading error")
    s = session.samples
    table = runner.traj.samples

    def heading_err(i: int) -> float:
        foot = table.project(s["pred_cg_e_m"][i], s["pred_cg_n_m"][i])
        return abs(wrap_pi(s["pred_heading_rad"][i] - foot.heading_rad))

    overshoot = heading_err(-1) - 0.8
    msg = f"heading stop at t = {s['t_s'][-1]:.2f} s, overshoot {overshoot:.3f} rad"
    print(msg)
    assert heading_err(-1) > 0.8 >= heading_err(-2), msg
    assert overshoot < 0.3, msg  # the filter heading jumps when it re-initialises


def test_the_floor_stop_within_one_cycle(tmp_path):
    result, session, sink, runner = run(
        tmp_path, run_cfg={**WIDE, "floor_margin_m": 0.2},
        plant={"track_fault": "runaway", "track_fault_at_s": 20.0})
    assert_safety_stop(result, session, sink, "floor rectangle")
    e0, e1, n0, n1 = runner.envelope.floor
    s = session.samples

    def outside_m(i: int) -> float:  # the prism is the guided point on the oval
        e, n = s["meas_e_m"][i], s["meas_n_m"][i]
        return max(e0 - e, e - e1, n0 - n, n - n1)

    msg = f"floor stop at t = {s['t_s'][-1]:.2f} s, overshoot {outside_m(-1) * 1000:.1f} mm"
    print(msg)
    assert outside_m(-1) > 0 >= outside_m(-2), msg
    assert outside_m(-1) < 0.03, msg  # 0.25 m/s, 10 Hz


def test_lock_lost_for_good_stops_the_run(tmp_path):
    result, session, sink, _ = run(tmp_path, station={"lock_lost_at_s": 15.0})
    assert result.status == "aborted"
    assert "lost the prism" in session.manifest["exit_reason"]
    assert sink.stopped
    print(f"lock lost at 15.00 s, stop at t = {result.sim_time_s:.2f} s")
    assert 15.0 <= result.sim_time_s <= 15.0 + 0.1 + 0.11  # the next epoch's arrival, one cycle


def test_frozen_positions_stop_the_run(tmp_path):
    result, session, sink, _ = run(tmp_path, station={"frozen_at_s": 15.0})
    assert_safety_stop(result, session, sink, "repeated one position")
    e, n = session.samples["meas_e_m"], session.samples["meas_n_m"]
    assert e[-1] == e[-5] and n[-1] == n[-5] and e[-6] != e[-1]  # stopped at the 5th repeat


def test_normal_runs_stay_inside_the_envelope(tmp_path):
    for i, traj in enumerate(("oval", "eight", "kidney")):
        result, session, _, _ = run(tmp_path / str(i), trajectory=traj, laps=1)
        assert result.status == "completed", (traj, result.reason)
        assert [e["type"] for e in session.events].count("lap_end") == 1  # once, not twice
        assert session.manifest["late_cycles"] == 0 == session.summary["late_cycles"]


def test_an_out_and_back_path_is_not_two_laps(tmp_path):
    points = tmp_path / "out-and-back.txt"
    points.write_text("0 0\n1 0\n2 0\n1 0\n0 0\n")
    result, session, sink, _ = run(tmp_path, trajectory=str(points), laps=2)
    assert result.laps_completed == 0, result.reason
    assert session.manifest["laps_completed"] == 0
    assert result.status == "aborted" and result.reason.startswith("safety stop"), result.reason
    assert sink.stopped


def test_an_open_path_completes_at_its_end_as_one_lap(tmp_path):
    points = tmp_path / "open.txt"
    points.write_text("0 0\n1 0\n2 0.3\n3 0.3\n")
    traj = load_trajectory(str(points))
    assert not traj.closed
    result, session, sink, _ = run(tmp_path, trajectory=str(points), laps=4)
    assert result.status == "completed", result.reason
    assert "end of the open path" in result.reason
    assert result.laps_completed == 1 and session.manifest["laps_completed"] == 1
    assert [e["type"] for e in session.events].count("lap_end") == 1
    nominal_s = traj.length_m / 0.10
    assert result.sim_time_s < nominal_s + 3.0  # not driven past the end
    assert sink.stopped
    station = session.samples["station_m"]
    assert station[-1] > traj.length_m - 0.05


def test_a_closed_lap_needs_the_whole_length_driven_forwards(tmp_path):
    result, session, _, _ = run(tmp_path, laps=1)
    lap_end = [e for e in session.events if e["type"] == "lap_end"]
    assert len(lap_end) == 1
    nominal_s = load_trajectory("oval").length_m / 0.10
    assert lap_end[0]["t_s"] == pytest.approx(nominal_s, abs=4.0)  # the plant slips 2 %


def test_the_batch_command_prints_the_safety_stop(tmp_path, capsys):
    cfg = tmp_path / "fault.toml"
    cfg.write_text('[plant]\ntrack_fault = "left-stuck"\ntrack_fault_at_s = 12.0\n')
    status = main(["--batch", "--laps", "1", "--config", str(cfg), "--sessions-dir",
                   str(tmp_path / "s")])
    err = capsys.readouterr().err
    assert status == 1
    assert "run aborted: safety stop: lateral deviation" in err


def test_an_unknown_track_fault_is_a_config_error(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[plant]\ntrack_fault = "wobbly"\n')
    with contextlib.redirect_stderr(io.StringIO()) as err:
        status = main(["--batch", "--laps", "1", "--config", str(cfg), "--sessions-dir",
                       str(tmp_path / "s")])
    assert status == 2, err.getvalue()
    assert "plant.track_fault" in err.getvalue() and "wobbly" in err.getvalue()


def test_wrap_angle():
    assert wrap_pi(2 * math.pi + 0.1) == pytest.approx(0.1)
    assert wrap_pi(-math.pi - 0.1) == pytest.approx(math.pi - 0.1)
