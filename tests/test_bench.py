"""`dozer-tui bench` and its helpers (the figures themselves are printed, never asserted)."""

import pytest

from core.session import SessionWriter
from dozer_tui import cli
from dozer_tui.latency import epoch_to_command_s


def test_epoch_to_command_pairs_each_cycle_with_its_set_frame(tmp_path):
    w = SessionWriter(tmp_path, "lat", {})
    for t_s, age in ((1.0, 0.030), (1.1, 0.045), (1.2, float("nan"))):
        w.sample({"t_s": t_s, "lap": 1, "segment": "straight", "meas_age_s": age})
    w.close("aborted", "test")
    (w.path / "rc_box_raw.log").write_text(
        "# t_s\tdir\tline\tnote\n"
        "1.002000\tTX\t$SET,1,1.075,1.075*00\n"
        "1.004000\tRX\t$ACK,1,1.075,1.075,0*00\n"
        "1.050000\tTX\t$WDG,2,300*00\n"
        "1.103000\tTX\t$SET,3,1.070,1.080*00\n", encoding="ascii")
    lat = epoch_to_command_s(w.path)
    assert lat == pytest.approx([0.032, 0.048])  # the NaN-aged cycle has no epoch


def test_unknown_bench_section_is_a_clear_error(capsys):
    assert cli.main(["bench", "--only", "realtime,warp"]) == 2
    err = capsys.readouterr().err
    assert "warp" in err and "Traceback" not in err


def test_child_peak_rss_is_the_childs_own(tmp_path):
    from dozer_tui.benchmarks.resources import child_peak_rss

    ballast = bytearray(400 * 2 ** 20)  # this process's memory must not count
    row = child_peak_rss(["sessions", "list", "--sessions-dir", str(tmp_path)])
    del ballast
    assert row["exit_code"] == 0, row
    assert 5.0 < row["peak_rss_mib"] < 400.0 and row["within_limit"] in (True, False)


def test_estimate_error_at_the_command_time_comes_from_the_runs_replay(tmp_path):
    """A simulated run's estimate at the command time is off by a fraction of a mm to a mm (the
    station's noise through the filter); without the filter there is no estimate."""
    from core.config import build_config
    from dozer_tui.assembly import run_simulated
    from dozer_tui.benchmarks.accuracy import estimate_error_at_command_mm

    errors = {}
    for filter_on in (True, False):
        cfg = build_config(overrides={"run": {"laps": 2, "seed": 2}, "filter": {"enabled": filter_on}})
        result, _, path = run_simulated(cfg, tmp_path / str(filter_on))
        assert result.status == "completed"
        errors[filter_on] = estimate_error_at_command_mm(path)
    assert 0.2 < errors[True] < 2.0 and errors[False] is None


def test_the_controllers_bench_shows_the_estimates_error_and_the_ratio_to_the_ideal(
        tmp_path, monkeypatch, capsys):
    """The section's table and rows carry, per law, the estimate's error at the command time
    and the true total over the perfectly identified estimator's (0.470 / 1.064 mm)."""
    from types import SimpleNamespace

    from dozer_tui.benchmarks import accuracy

    totals = {"nominal": 0.94, "stress": 2.128}

    def fake_run(cfg, folder, calibration=None):
        cells = {"straight": 1.0, "clothoid": 1.0, "circle": 1.0,
                 "total": totals[cfg.run.sim_profile]}
        summary = {"rms_mm": {"all": cells}, "true_rms_mm": {"all": cells}}
        return SimpleNamespace(status="completed", cycle_compute_s=[0.001]), summary, folder

    monkeypatch.setattr(accuracy, "run_simulated", fake_run)
    monkeypatch.setattr(accuracy, "fitted_calibration", lambda profile: (None, 0.0))
    monkeypatch.setattr(accuracy, "estimate_error_at_command_mm", lambda path: 0.67)
    out = accuracy.bench_controllers(tmp_path, seeds=(11,), laps=2)
    for profile in ("nominal", "stress"):
        row = out[profile]["lqr"]
        assert row["estimate_error_at_command_mm"] == 0.67
        assert row["true_total_vs_perfectly_identified"] == 2.0
        assert out[profile]["goal"]["default_vs_perfectly_identified"] == 2.0
    err = capsys.readouterr().err
    assert "est@cmd mm" in err and "true/ideal" in err and "      0.67        2.00" in err
