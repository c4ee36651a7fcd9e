"""A calibration is a run of the one control loop: recorded as a session (kind "calibration"),
guarded as the laps are, and ended by the same safe stop (virtual time, the simulator)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.calibration import load_calibration
from core.calibration.drives import plan_calibration
from core.calibration.procedure import CalibrationRun
from core.config import build_config
from core.interfaces import DozerError, Measurement, VirtualClock
from core.session import list_sessions, load_session
from dozer_tui.cli import main
from dozer_tui.services import CalibrationJob, calibrate_simulated, simulated_calibration_rig

QUICK = {"calibration": {"speeds_mps": [0.1], "repeats": 1, "p_values": [70, 130]}}


def job_for(cfg, tmp_path) -> CalibrationJob:
    return CalibrationJob(cfg, "t", lambda path: simulated_calibration_rig(cfg, VirtualClock()),
                          sessions_dir=tmp_path)


def test_a_simulated_calibration_is_a_session_that_sessions_show_reads(tmp_path, capsys):
    cfg = build_config("nominal", overrides=QUICK)
    cal = calibrate_simulated(cfg, "quick", sessions_dir=tmp_path)
    (folder,) = [f for f in tmp_path.iterdir() if f.name != "calibrations"]
    assert cal.meta["session"]["folder"] == folder.name  # the calibration names its session
    session = load_session(folder)
    m = session.manifest
    assert m["kind"] == "calibration" and m["status"] == "completed", m["exit_reason"]
    assert m["drives_completed"] == m["drives_planned"] == 2
    s = session.samples
    assert set(s["drive"]) == {1.0, 2.0} and set(s["p"]) == {70.0, 130.0}
    assert set(s["phase"]) == {"settle", "drive", "halt"}
    assert len(session.measurements["e_m"]) >= len(s["t_s"]) > 1000
    types = [e["type"] for e in session.events]
    assert types.count("drive_start") == types.count("drive_end") == types.count("drive_fitted") == 2
    assert types[0] == "run_start" and types[-1] == "run_end"
    assert [d["drive"] for d in session.summary["drives"]] == [1, 2]
    in_session = load_calibration(folder / "calibration.json")
    assert in_session.drives == cal.drives
    # the samples of the drives hold the fitted positions: each drive's within the floor
    driving = s["phase"] == "drive"
    c = cfg.lab
    assert np.all((c.floor_min_e_m <= s["meas_e_m"][driving]) & (s["meas_e_m"][driving] <= c.floor_max_e_m))
    capsys.readouterr()
    assert main(["sessions", "show", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "calibration session" in out and "2 of 2 drives fitted" in out, out
    assert main(["sessions", "list", "--sessions-dir", str(tmp_path)]) == 0
    assert "(calibration)" in capsys.readouterr().out
    assert [r["status"] for r in list_sessions(tmp_path)] == ["completed"]
    assert main(["sessions", "report", str(folder)]) == 2  # one line, no lap tables to draw
    assert "calibration session" in capsys.readouterr().err


@pytest.mark.parametrize("fault_at_s, guard", [(5.0, "over speed"), (40.0, "over speed"),
                                               (0.5, "standing still")])
def test_a_runaway_track_during_a_drive_ends_in_the_safety_stop(tmp_path, fault_at_s, guard):
    # 0.5 s: while the dozer settles at its first start pose, its tracks commanded to stop
    cfg = build_config("nominal", overrides={
        **QUICK, "plant": {"track_fault": "runaway", "track_fault_at_s": fault_at_s}})
    job = job_for(cfg, tmp_path)
    with pytest.raises(DozerError, match="safety stop") as err:
        job.run()
    session = load_session(job.session_path)
    m = session.manifest
    assert m["status"] == "aborted" and m["exit_reason"] == str(err.value)
    assert m["exit_reason"].startswith("safety stop") and m["exit_reason"].endswith("tracks stopped")
    assert job.rig.sink.stopped  # the last thing the tracks were told was the stop
    assert job.runner.result.guard == guard, job.runner.result
    assert not (job.session_path / "calibration.json").exists()
    assert not (tmp_path / "calibrations").exists()  # nothing saved
    # the stop came soon after the fault: the runaway's 0.25 m/s against the drive's 0.1 m/s
    # shows within the one-second speed window
    t_end = [e for e in session.events if e["type"] == "run_end"][0]["t_s"]
    assert fault_at_s < t_end < fault_at_s + 2.0, (fault_at_s, t_end)
    print(f"runaway at {fault_at_s:.1f} s: {job.runner.result.guard} stop at {t_end:.2f} s")


def test_the_lock_lost_during_a_drive_ends_the_calibration_as_a_lap_run_ends(tmp_path):
    cfg = build_config("nominal", overrides={**QUICK, "total_station": {"lock_lost_at_s": 30.0}})
    job = job_for(cfg, tmp_path)
    with pytest.raises(DozerError, match="lost the prism"):
        job.run()
    m = json.loads((job.session_path / "manifest.json").read_text())
    assert m["status"] == "aborted" and job.runner.result.guard == "lock lost"
    assert job.rig.sink.stopped


def test_an_operator_stop_mid_drive_is_a_stopped_session(tmp_path):
    cfg = build_config("nominal", overrides=QUICK)
    job = None

    def progress(info):
        if 0 < info.get("drive_fraction", 0) < 1:
            job.abort()

    job = CalibrationJob(cfg, "t", lambda path: simulated_calibration_rig(cfg, VirtualClock()),
                         progress=progress, sessions_dir=tmp_path)
    with pytest.raises(DozerError, match="stopped by the operator"):
        job.run()
    m = json.loads((job.session_path / "manifest.json").read_text())
    assert m["status"] == "stopped" and m["drives_completed"] == 0
    assert job.rig.sink.stopped and job.should_stop()


def test_the_prism_off_the_calibration_floor_is_a_safety_stop():
    cfg = build_config("nominal", overrides=QUICK)
    c = cfg.lab
    run = CalibrationRun(cfg, plan_calibration(cfg), None, None, None, None, "t")
    inside = Measurement(1.0, 1.1, (c.floor_min_e_m + c.floor_max_e_m) / 2, c.floor_max_n_m - 0.01)
    outside = Measurement(1.1, 1.2, inside.e_m, c.floor_max_n_m + 0.01)
    assert run._guard(inside, driving=False) is None
    stop = run._guard(outside, driving=False)
    assert stop.status == "aborted" and stop.guard == "floor"
    assert "left the calibration floor rectangle" in stop.reason, stop.reason
    assert stop.reason.startswith("safety stop") and stop.reason.endswith("tracks stopped")
