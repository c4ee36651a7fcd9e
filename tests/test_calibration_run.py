"""Calibration drives on the simulator, end to end: plan, drives, fits, curves, files, CLI."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core.calibration.drives import (
    FLOOR_MARGIN_M,
    PLANNING_GAUGE_FACTOR,
    plan_calibration,
    true_curvature_response,
)
from core.calibration.store import load_calibration, save_to_library
from core.config import build_config
from core.interfaces import VirtualClock
from core.lab import Floor
from core.session import load_session
from core.vehicle import curvature_from_p
from dozer_tui.services import CalibrationJob, calibrate_simulated, simulated_calibration_rig

CLI = [sys.executable, "-m", "dozer_tui"]
QUIET = {"calibration": {"speeds_mps": [0.1], "repeats": 1, "min_heading_change_rad": 6.6}}


@pytest.mark.parametrize("profile", ["nominal", "stress"])
def test_fitted_curve_matches_the_plants_true_response(profile):
    # without the plant's speed noise the run-to-run scatter is gone and what is left is the
    # processing chain: transient, outliers, window fits, prism -> CG, sign, Hermite curve;
    # and the measurement noise, as each point's standard error says (floor-limited arcs)
    cfg = build_config(profile, overrides={**QUIET, "plant": {"speed_noise_rel": 0.0,
                                                              "quantisation_mps": 0.0}})
    cal = calibrate_simulated(cfg, "t", (-1.5, 1.5), progress=lambda info: None)
    curve = cal.curve(0.1)
    sigma = max(q.sigma_kappa for q in curve.points)
    for p in np.linspace(curve.ps.min(), curve.ps.max(), 41):
        truth = true_curvature_response(cfg.plant, 0.1, p, cfg.vehicle.max_track_speed_mps)
        fitted = float(cal.kappa_of_p(p, 0.1))
        assert abs(fitted - truth) <= max(0.02 * abs(truth), 0.01, 3 * sigma), (p, truth, fitted)
    ps = curve.p_of_kappa(np.linspace(*curve.kappa_range, 500))
    assert np.all(np.diff(ps) > 0)  # the Hermite curve is monotone
    # and the plant is clearly not the ideal eq. (9) with the geometric gauge
    assert abs(curve.effective_gauge_m() - cfg.vehicle.track_gauge_m) > 0.02


def test_plan_keeps_circles_on_the_floor_and_covers_the_library():
    cfg = build_config("nominal")
    plan = plan_calibration(cfg, kappa_range=(-2.5, 2.5))
    c = cfg.calibration
    ps = sorted({d.p for d in plan})
    assert ps[0] < 60 and ps[-1] > 140  # extended beyond the default set to reach |kappa| 2.5
    assert {d.speed_mps for d in plan} == {0.06, 0.10}
    assert all(sum(1 for d in plan if d.p == p and d.speed_mps == 0.1) == c.repeats for p in ps)
    for d in plan:
        if d.full_circle:
            r = abs(1 / curvature_from_p(d.p, cfg.vehicle.track_gauge_m * PLANNING_GAUGE_FACTOR))
            e, n, _ = d.start_pose
            cy = n + r if d.p > 100 else n - r
            for ang in np.linspace(0, 2 * np.pi, 24):
                assert Floor.of(cfg).contains(e + r * np.cos(ang), cy + r * np.sin(ang), FLOOR_MARGIN_M / 2)


def test_drives_stay_on_the_floor(tmp_path):
    # where the simulated dozer really went during a calibration: its session's positions
    cfg = build_config("nominal", overrides=QUIET)
    calibrate_simulated(cfg, "t", None, progress=lambda info: None, sessions_dir=tmp_path)
    (folder,) = [f for f in tmp_path.iterdir() if f.name != "calibrations"]
    pts = load_session(folder).measurements
    c = cfg.lab
    assert pts["e_m"].min() >= c.floor_min_e_m and pts["e_m"].max() <= c.floor_max_e_m
    assert pts["n_m"].min() >= c.floor_min_n_m and pts["n_m"].max() <= c.floor_max_n_m


def test_batch_calibrate_then_laps(tmp_path):
    out = subprocess.run([*CLI, "--batch", "--calibrate", "--laps", "2", "--sessions-dir", str(tmp_path)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "calibration saved" in out.stderr and "%]" in out.stderr  # progress on stderr
    session = Path(out.stdout.strip().splitlines()[-1].split("session: ", 1)[1])
    manifest = json.loads((session / "manifest.json").read_text())
    lib = list((tmp_path / "calibrations").glob("*.json"))
    assert len(lib) == 1 and lib[0].with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert manifest["calibration"] == str(lib[0])
    # the drives were a session of their own, beside the library file, which names it
    (cal_session,) = [f for f in tmp_path.iterdir() if f.name not in ("calibrations", session.name)]
    assert json.loads((cal_session / "manifest.json").read_text())["kind"] == "calibration"
    assert load_calibration(lib[0]).meta["session"]["folder"] == cal_session.name
    assert (cal_session / "calibration.png").is_file()
    cal = load_calibration(session / "calibration.json")
    assert cal.speeds == (0.06, 0.1) and len(cal.drives) >= 20
    # the saved calibration is used again by name, and `calibration show` prints it
    again = subprocess.run([*CLI, "--batch", "--laps", "2", "--sessions-dir", str(tmp_path),
                            "--calibration", lib[0].stem], capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr
    show = subprocess.run([*CLI, "calibration", "show", lib[0].stem, "--sessions-dir", str(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert show.returncode == 0 and "kappa" in show.stdout and "0.100 m/s" in show.stdout


def test_calibration_that_does_not_cover_the_trajectory_is_refused(tmp_path):
    cfg = build_config("nominal", overrides={"calibration": {"speeds_mps": [0.1], "repeats": 1,
                                                             "p_values": [90, 95, 105, 110]}})
    cal = calibrate_simulated(cfg, "narrow", None, progress=lambda info: None)
    save_to_library(cal, tmp_path)
    out = subprocess.run([*CLI, "--batch", "--sessions-dir", str(tmp_path), "--calibration", "narrow"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert "Traceback" not in out.stderr
    assert "narrow" in out.stderr and "covers curvature" in out.stderr and "needs" in out.stderr
    assert not [f for f in tmp_path.iterdir() if f.name != "calibrations"]


def test_unknown_calibration_lists_what_there_is(tmp_path):
    out = subprocess.run([*CLI, "--batch", "--sessions-dir", str(tmp_path), "--calibration", "nope"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and "nope" in out.stderr and "Traceback" not in out.stderr


def test_job_asks_before_each_drive_and_a_refusal_ends_it_with_the_tracks_stopped():
    # headless, as the TUI drives it: in its own thread, the operator's answers by callback
    cfg = build_config("nominal", overrides={"calibration": {"speeds_mps": [0.1], "repeats": 1,
                                                             "p_values": [70, 130]}})
    asked, ended = [], []

    def operator(request):  # yes to the first drive, no to the second
        asked.append(request)
        request.answer(len(asked) == 1)

    fits = []
    job = CalibrationJob(cfg, "asked", lambda path: simulated_calibration_rig(cfg, VirtualClock()),
                         ask=True, reposition=operator, finished=ended.append,
                         progress=lambda info: fits.append(info) if "result" in info else None)
    job.start()
    assert job.wait(60)
    assert ended == [job] and not job.running
    assert [(r.drive, r.drives) for r in asked] == [(1, 2), (2, 2)]
    assert asked[0].pose == job.plan[0].start_pose
    assert len(fits) == 1 and job.latest is fits[0]  # drive 1 was fitted, drive 2 never ran
    assert job.result is None and job.aborted
    assert "aborted before drive 2 of 2" in job.error
    assert job.rig.sink.stopped
