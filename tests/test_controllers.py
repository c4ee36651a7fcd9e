"""The controller interface and the laws behind it: every controller drives the simulator stably,
the LQR's model and gains check out, the terms reach samples.csv, the CLI and the config file
select a controller, a bad name is refused."""

import json
import math

import numpy as np
import pytest

from core.config import LqrWeights, build_config
from core.controllers import CONTROLLERS, build_controller, guided_point_for
from core.controllers.lqr import lqr_gains, path_model
from core.session import load_session
from core.vehicle import ideal_kappa_of_p, ideal_p_of_kappa
from dozer_tui.assembly import run_simulated
from dozer_tui.cli import main


def _run(tmp_path, profile="nominal", laps=2, **controller):
    cfg = build_config(profile, overrides={"run": {"laps": laps, "seed": 4}, "controller": controller})
    result, summary, path = run_simulated(cfg, tmp_path)
    return result, summary, load_session(path)


@pytest.mark.parametrize("name", CONTROLLERS)
def test_each_controller_drives_two_laps_stably(tmp_path, name):
    result, summary, session = _run(tmp_path, name=name)
    assert result.status == "completed", result.reason
    true_mm = np.abs(session.samples["true_lat_dev_mm"][session.samples["lap"] == 2])
    # the PID's worst true deviation is about 2 mm here; pure pursuit, without integral action,
    # keeps about 7 mm in the arcs where the geometric gauge's map (no calibration) turns short
    assert true_mm.max() < 10.0, name
    assert summary["true_rms_mm"]["all"]["total"] < 2.0
    assert session.manifest["controller"]["name"] == name


@pytest.mark.parametrize("profile", ["nominal", "stress"])
def test_no_precontrol_guides_the_cg_without_feedforward_and_stays_stable(tmp_path, profile):
    result, summary, session = _run(tmp_path, profile, precontrol=False)
    assert result.status == "completed", result.reason
    assert session.manifest["trajectory"]["guided_point"] == "cg"
    assert session.manifest["controller"]["feedforward"] is False
    assert np.all(session.samples["p_ff"] == 100.0)
    assert summary["true_rms_mm"]["all"]["total"] < 10.0  # about 6 mm under stress: bounded, not good
    assert np.abs(session.samples["true_lat_dev_mm"][session.samples["lap"] == 2]).max() < 30.0


def test_guided_point_and_feedforward_switch_separately():
    cfg = build_config("nominal", overrides={"controller": {"guided_point": "cg"}})
    assert guided_point_for(cfg, "prism") == "cg"
    assert guided_point_for(build_config("nominal"), "prism") == "prism"
    cfg = build_config("nominal", overrides={"controller": {"feedforward": False}})
    assert guided_point_for(cfg, "prism") == "prism"
    ctl = build_controller(cfg, ideal_p_of_kappa(0.184), ideal_kappa_of_p(0.184), 0.07)
    assert ctl.straight_ahead(0.1, 1 / 0.75).p == 100.0


def test_path_model_by_hand():
    v, d, tau, T = 0.1, 0.07, 0.15, 0.1
    A, B = path_model(v, d, tau, T)
    a = math.exp(-T / tau)
    assert A[0, 1] == pytest.approx(T)
    assert A[1, 2] == pytest.approx(v * T)
    assert A[2, 3] == pytest.approx(v * tau * (1 - a))  # int_0^T v e^{-t/tau} dt
    assert A[3, 3] == pytest.approx(a)
    assert B[3, 0] == pytest.approx(1 - a)
    assert B[2, 0] == pytest.approx(v * (T - tau * (1 - a)))
    assert A[1, 3] == pytest.approx(d * v * tau * (1 - a) + v * v * (tau * T - tau * tau * (1 - a)))


def test_lqr_gains_match_the_riccati_recursion_and_stabilise():
    w = LqrWeights(q_integral=1e4, q_dev=1e6, q_heading=10.0, q_lag=0.0, r_kappa=1.0)
    K, P, A, B = lqr_gains(w, 0.1, 0.07, 0.15, 0.1)
    Q, R = np.diag([w.q_integral, w.q_dev, w.q_heading, w.q_lag]), np.array([[w.r_kappa]])
    Pk = Q.copy()
    for _ in range(5000):  # the finite-horizon recursion, iterated to its fixed point
        Kk = np.linalg.solve(R + B.T @ Pk @ B, B.T @ Pk @ A)
        Pk = Q + A.T @ Pk @ (A - B @ Kk)
    assert K == pytest.approx(Kk, rel=1e-6)
    assert max(abs(np.linalg.eigvals(A - B @ K))) < 1.0
    # signs: left of the path (e > 0), heading left (psi > 0): both turn right
    assert K[0, 1] > 0 and K[0, 2] > 0 and K[0, 0] > 0


def test_the_interface_carries_the_terms_into_samples(tmp_path):
    result, _, session = _run(tmp_path, laps=1, name="lqr")
    s = session.samples
    assert {"lqr_integral_m_s", "lqr_kappa_act_1pm", "p_ff", "p_fb"} <= set(s)
    assert np.allclose(s["p_ff"] + s["p_fb"], s["p"])
    assert np.any(s["lqr_integral_m_s"] != 0.0) and np.any(s["lqr_kappa_act_1pm"] > 1.0)
    gains = session.manifest["controller"]["gains"]
    assert len(gains["K"]) == 4 and gains["period_s"] == pytest.approx(0.1)


def test_the_cli_and_the_config_table_select_the_controller(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[controller]\nname = "stanley"\n[controller.stanley]\nk_heading_1pm = 12.5\n')
    assert main(["--batch", "--laps", "1", "--config", str(cfg), "--sessions-dir",
                 str(tmp_path / "a")]) == 0
    path = capsys.readouterr().out.strip().splitlines()[-1].removeprefix("session: ")
    manifest = json.loads((tmp_path / "a" / path.rsplit("/", 1)[-1] / "manifest.json").read_text())
    assert manifest["controller"]["name"] == "stanley"
    assert manifest["controller"]["gains"]["k_heading_1pm"] == 12.5
    assert main(["--batch", "--laps", "1", "--config", str(cfg), "--controller", "pure-pursuit",
                 "--sessions-dir", str(tmp_path / "b")]) == 0
    path = capsys.readouterr().out.strip().splitlines()[-1].removeprefix("session: ")
    manifest = json.loads((tmp_path / "b" / path.rsplit("/", 1)[-1] / "manifest.json").read_text())
    assert manifest["controller"]["name"] == "pure-pursuit"


def test_a_bad_controller_name_is_refused(tmp_path, capsys):
    assert main(["--batch", "--controller", "bogus", "--sessions-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "controller.name" in err and "'bogus'" in err and "pid" in err
    assert len(err.strip().splitlines()) == 1
    cfg = tmp_path / "c.toml"
    cfg.write_text('[controller.lqr]\nq_devv = 1.0\n')
    assert main(["--batch", "--config", str(cfg), "--sessions-dir", str(tmp_path)]) == 2
    assert "q_devv" in capsys.readouterr().err
    assert not any(tmp_path.glob("*/samples.csv"))


def test_the_tuning_tool_routes_filter_keys_to_the_filter():
    """tools/tune_controllers.py: a grid point's `filter.NAME` keys set [filter], the others the
    controller's table, and a diagnostic override reaches its own table without hiding them."""
    from tools.tune_controllers import run_overrides

    point = {"q_dev": 5.0e5, "filter.sigma_omega_base_radps": 0.02}
    over = run_overrides("lqr", point, seed=2, laps=3, extra={"feedforward": False},
                         override={"total_station": {"latency_s": 0.0},
                                   "filter": {"sigma_meas_m": 0.002}})
    cfg = build_config("stress", overrides=over)
    assert cfg.controller.name == "lqr" and cfg.controller.lqr.q_dev == 5.0e5
    assert not cfg.controller.feedforward
    assert cfg.filter.sigma_omega_base_radps == 0.02 and cfg.filter.sigma_meas_m == 0.002
    assert cfg.total_station.latency_s == 0.0 and (cfg.run.seed, cfg.run.laps) == (2, 3)
    pid = build_config("nominal", overrides=run_overrides("pid", {"gains_precontrol.kp": 9000.0},
                                                         seed=1, laps=2, extra={}))
    assert pid.controller.gains_precontrol.kp == 9000.0
    assert pid.filter == build_config("nominal").filter


def test_pure_pursuits_arc_carries_the_guided_point_through_the_target():
    """The CG curvature of `arc_curvature` turns the body about a centre on the CG's normal such
    that the point d ahead on the axis passes through the target: checked on circles of either
    hand and on the textbook form at d = 0; the former law (bearing from the guided point with
    the body's heading) was off by the guided point's slant atan(kappa d)."""
    from core.controllers.pure_pursuit import arc_curvature

    d = 0.07
    for kappa in (1.0 / 0.75, -2.0, 0.3):
        r = 1.0 / kappa
        # the guided point's circle about (0, r): rotate the point (d, 0) by the angle phi
        for phi in (0.05, 0.2, 0.6):
            phi = math.copysign(phi, kappa)
            tx = d * math.cos(phi) + r * math.sin(phi)
            ty = r + d * math.sin(phi) - r * math.cos(phi)
            assert arc_curvature(tx, ty, d) == pytest.approx(kappa, rel=1e-9)
    alpha, length = 0.3, 0.2
    assert arc_curvature(length * math.cos(alpha), length * math.sin(alpha), 0.0) == pytest.approx(
        2.0 * math.sin(alpha) / length)
    assert arc_curvature(0.01, 0.0, d) == 0.0  # the target inside the guided point's reach


def test_pure_pursuit_tracks_through_a_calibration_with_a_longer_look_ahead(tmp_path):
    """Through the calibration the plant's map is right: the geometric law no longer needs a
    look-ahead of a few cm (it gave 5.8 mm true at 0.10 m before the arc was the guided point's)."""
    from dozer_tui.benchmarks.accuracy import fitted_calibration

    cal, _ = fitted_calibration("nominal")
    cfg = build_config("nominal", overrides={
        "run": {"laps": 2, "seed": 1},
        "controller": {"name": "pure-pursuit", "pure_pursuit": {"lookahead_m": 0.10}}})
    result, summary, _ = run_simulated(cfg, tmp_path, calibration=cal, per_cycle_files=False)
    assert result.status == "completed", result.reason
    assert summary["true_rms_mm"]["all"]["total"] < 1.5
