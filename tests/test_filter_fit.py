"""`dozer-tui filter fit`: the filter's noise by maximum likelihood of the innovations over
replays, from a deliberately wrong start; its uncertainty; the [filter] table it writes."""

from __future__ import annotations

import contextlib
import io
import math
from pathlib import Path

import numpy as np
import pytest

from core.config import build_config
from core.estimation import fit_noise, load_recording, negative_log_likelihood
from core.estimation.noise_fit import bounds_of
from dozer_tui.cli import main


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    """One short simulated session (nominal: 1.5 mm along the line of sight, 0.5 mm across)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        assert main(["--batch", "--laps", "1", "--seed", "5", "--sessions-dir",
                     str(tmp_path_factory.mktemp("fit"))]) == 0
    return Path(out.getvalue().strip().splitlines()[-1].removeprefix("session: "))


def test_the_fit_mends_a_measurement_noise_five_times_too_large(session):
    # the turn-rate noise the test was written with (the shipped 0.01 / 0, tuned for tracking,
    # leaves the fit's curvature in sigma_meas_m undetermined within its 12 iterations)
    wrong = load_recording(session).with_filter(sigma_meas_m=0.0075, sigma_cross_m=0.0015,
                                                sigma_omega_base_radps=0.05, sigma_omega_rel=0.05)
    keys = ("sigma_meas_m", "sigma_cross_m", "sigma_omega_base_radps")
    fit = fit_noise([wrong], keys, terms=(), max_iter=12)
    before, after = fit.stats_before, fit.stats_after
    assert before["mean_nis"] < 1.0  # the filter expects far more noise than it sees
    assert abs(after["mean_nis"] - 2.0) < 0.25 * abs(before["mean_nis"] - 2.0)
    assert after["predicted_los_mm"] < 0.5 * before["predicted_los_mm"]
    assert fit.nll < fit.nll_start
    assert fit.nll == pytest.approx(negative_log_likelihood([wrong], fit.values)[0], rel=1e-9)
    assert fit.start["sigma_meas_m"] == 0.0075
    # the simulator's station noise (1.5 mm along the line of sight, 0.5 mm across), found
    # a little low: the filter's white process noise takes up some of it (docs/estimation.md)
    for key, true in (("sigma_meas_m", 0.0015), ("sigma_cross_m", 0.0005)):
        value, sigma = fit.values[key], fit.sigma[key]
        assert abs(value - true) < 0.2 * true, (key, value)
        assert math.isfinite(sigma) and 0.0 < sigma < 0.1 * value, (key, value, sigma)
    assert not fit.at_bound


def test_filter_fit_writes_a_filter_table_for_config(session, tmp_path, capsys):
    wrong = tmp_path / "wrong.toml"
    wrong.write_text("[filter]\nsigma_meas_m = 0.0075\n")
    out = tmp_path / "fitted.toml"
    assert main(["filter", "fit", str(session), "--config", str(wrong), "--keys",
                 "sigma_meas_m,sigma_cross_m", "--max-iter", "4", "--write",
                 "sigma_meas_m,model_lag_s", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "before" in text and "after" in text and "model_lag_s" in text
    cfg = build_config(config_file=out)
    assert 0.001 < cfg.filter.sigma_meas_m < 0.0025
    table = out.read_text()
    assert "[filter]" in table and "mean NIS" in table and "sigma_cross_m" not in table


def test_bad_input_is_one_line_and_exit_2(session, tmp_path, capsys):
    for args in ([str(tmp_path)], [str(session), "--keys", "enabled"],
                 [str(session), "--keys", "no_such_key"], [str(session), "--max-iter", "0"],
                 [str(session), "--keys", "sigma_meas_m", "--write", "sigma_omega_rel"],
                 [str(session), "--terms", "lag,wobble"],
                 [str(session), "--terms", "none", "--write", "model_lag_s"]):
        assert main(["filter", "fit", *args, "--out", str(tmp_path / "x.toml")]) == 2, args
        assert capsys.readouterr().err.count("\n") == 1, args
    assert not (tmp_path / "x.toml").exists()


def test_the_bounds_are_the_configs():
    assert bounds_of("sigma_meas_m") == (1e-6, 1.0)  # (0, 1] in BOUNDS: a positive floor
    assert bounds_of("model_lag_s") == pytest.approx((5e-6, 5.0))


def test_the_fit_finds_the_plants_mean_slip_and_keeps_it_only_as_it_earns_its_place(session):
    """The simulator's tracks slip 2 % on average (nominal); the filter's model assumes none.
    The slip term earns its place by the likelihood-ratio test and comes out near the plant's;
    the coloured turn-rate term, beside a white turn-rate noise of 0.05 rad/s + 5 % (the one the
    test was written with; beside the shipped 0.01 / 0 the coloured term does earn its place), does
    not."""
    rec = load_recording(session).with_filter(sigma_omega_base_radps=0.05, sigma_omega_rel=0.05)
    assert rec.cfg.filter.slip_mean == 0.0
    fit = fit_noise([rec], ("sigma_meas_m",), terms=("slip", "coloured"), max_iter=3)
    assert "slip_mean" in fit.keys and "omega_bias_corr_s" not in fit.keys
    slip, sigma = fit.values["slip_mean"], fit.sigma["slip_mean"]
    assert 0.01 < slip < 0.04, slip
    assert math.isfinite(sigma) and 0.0 < sigma < 0.3 * slip
    assert fit.terms[0].startswith("slip fitted") and fit.terms[1].startswith("coloured not")
    assert fit.nll < negative_log_likelihood([rec], {"sigma_meas_m": fit.values["sigma_meas_m"]})[0]


@pytest.fixture(scope="module")
def calibration_session(tmp_path_factory) -> Path:
    """A short simulated calibration: two circles at 0.10 m/s (nominal: the tracks slip 2 %)."""
    root = tmp_path_factory.mktemp("cal")
    small = root / "small.toml"
    small.write_text("[calibration]\nspeeds_mps = [0.1]\nrepeats = 1\np_values = [70, 130]\n")
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        assert main(["calibration", "run", "--name", "small", "--seed", "4", "--config",
                     str(small), "--sessions-dir", str(root)]) == 0
    return Path(out.getvalue().strip().splitlines()[-1].removeprefix("session: "))


def test_a_calibration_session_is_replayed_drive_by_drive_and_fitted(calibration_session):
    """Each drive starts the filter afresh at its start heading (the dozer was carried there);
    the positions before the first drive are left out; the fit finds the slip from the
    circles."""
    from core.estimation import innovation_stats, replay

    rec = load_recording(calibration_session, require_filter=False)
    events = (calibration_session / "events.jsonl").read_text().splitlines()
    drives = sum('"drive_start"' in line for line in events)
    assert drives >= 2 and len(rec.segment_heading_rad) == drives
    assert set(np.unique(rec.segment).tolist()) <= set(range(-1, drives))
    assert (rec.segment == drives - 1).any()
    result = replay(rec, track=False)
    stats = innovation_stats([result])
    assert stats["updates"] > 500 and 0.5 < stats["mean_nis"] < 3.0, stats
    # the station's outliers (0.2 %) rejected; a drive's start from standing into a tight circle
    # may trip the gate's lock-out guard once, not every drive
    assert stats["rejected"] < 0.01 * stats["updates"] and result.forced < drives
    # each drive's first updates are its start's, not scored
    scored = result.scored()
    for drive in range(drives):
        first = np.flatnonzero((rec.segment == drive) & np.isfinite(result.nis))[:10]
        assert not np.isin(first, scored).any()
    fit = fit_noise([rec], ("sigma_meas_m",), terms=("slip",), max_iter=3)
    assert "slip_mean" in fit.keys and 0.01 < fit.values["slip_mean"] < 0.04, fit.values


def test_an_indefinite_hessian_gives_each_values_own_uncertainty_and_says_so(monkeypatch):
    """A saddle (the gate's kink, a value the data hardly identify) has no joint uncertainty:
    each value with a positive curvature of its own gets 1 / sqrt(H_ii), the others held."""
    import core.estimation.noise_fit as nf

    curv = {"sigma_meas_m": 400.0, "sigma_speed_rel": -25.0}  # d2 NLL / dx2 in log coordinates
    at = {"sigma_meas_m": 0.0015, "sigma_speed_rel": 0.03}

    def nll(recordings, values):
        x = {k: math.log(values[k] / at[k]) for k in curv}
        return 0.5 * sum(curv[k] * x[k] ** 2 for k in curv) + 3.0 * x["sigma_meas_m"] * \
            x["sigma_speed_rel"], 1

    monkeypatch.setattr(nf, "negative_log_likelihood", nll)
    sigma, conditional = nf._x_sigmas([], dict(at), list(curv), {"n": 0})
    assert conditional
    assert sigma["sigma_meas_m"] == pytest.approx(1 / math.sqrt(400.0), rel=1e-3)
    assert math.isnan(sigma["sigma_speed_rel"])
    # a true minimum: the joint figures, not the conditional ones
    curv["sigma_speed_rel"] = 25.0
    sigma, conditional = nf._x_sigmas([], dict(at), list(curv), {"n": 0})
    hess = np.array([[400.0, 3.0], [3.0, 25.0]])
    joint = np.sqrt(np.diag(np.linalg.inv(hess)))
    assert not conditional
    assert sigma["sigma_meas_m"] == pytest.approx(joint[0], rel=1e-3)
    assert sigma["sigma_speed_rel"] == pytest.approx(joint[1], rel=1e-3)
    assert sigma["sigma_speed_rel"] > 1 / math.sqrt(25.0)  # the coupling widens it


def test_a_lag_the_calibration_identified_is_kept_unless_asked_for(tmp_path, capsys):
    """Sessions through a calibration: its drive starts measured the lag, so the default fit
    does not test it again (fitted, it takes up what the model misses); --terms lag does."""
    cal = Path(__file__).resolve().parent / "fixtures" / "golden" / "oval-stress-calibrated-s2" \
        / "calibration.json"
    with contextlib.redirect_stderr(io.StringIO()):
        assert main(["--batch", "--laps", "1", "--seed", "4", "--sim-profile", "stress",
                     "--calibration", str(cal), "--sessions-dir", str(tmp_path)]) == 0
    capsys.readouterr()
    (session,) = [p for p in tmp_path.iterdir() if (p / "manifest.json").is_file()]
    common = ["filter", "fit", str(session), "--keys", "sigma_meas_m", "--max-iter", "1"]
    assert main([*common, "--out", str(tmp_path / "a.toml")]) == 0
    text = capsys.readouterr().out
    assert "calibration identified it" in text and "model_lag_s" not in text
    assert main([*common, "--terms", "lag", "--out", str(tmp_path / "b.toml")]) == 0
    text = capsys.readouterr().out
    assert "calibration identified it" not in text and "fit of model_lag_s" in text
