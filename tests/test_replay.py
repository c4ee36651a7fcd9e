"""`dozer-tui sessions replay`: the filter run again over a recorded session gives the run's
filtered states to the last bit (with and without a calibration), its innovation statistics and
its error against the truth; bad input is one line and exit 2."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from core.estimation import innovation_stats, load_recording, replay, truth_errors
from core.estimation.recording import COMMAND
from core.estimation.replay import NIS_BAND
from dozer_tui.cli import main


def _steep_calibration(path: Path) -> Path:
    """A hand-made steering table at 0.10 m/s, steeper than the ideal map, with an actuator
    lag (the filter's model takes both from it)."""
    from core.calibration import Calibration, CurvePoint, SpeedCurve, save_calibration

    curve = SpeedCurve(0.1, tuple(CurvePoint(k, p, 0.01, 2, 0.0) for k, p in
                                  ((-2.0, 40.0), (-1.0, 68.0), (0.0, 100.0), (1.0, 135.0),
                                   (2.0, 175.0))))
    cal = Calibration("steep", "2026-01-01T00:00:00Z", {}, {"track_gauge_m": 0.16,
                                                          "prism_offset_m": 0.07},
                      (0.1,), (), (curve,), actuator_lag_s=0.27)
    return save_calibration(cal, path)


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    """Three short sessions: with the ideal map, through a calibration, and with the filter's
    optional model terms on (the skid and the coloured turn-rate disturbance's fourth state)."""
    root = tmp_path_factory.mktemp("replay")
    cal = _steep_calibration(root / "steep.json")
    terms = root / "terms.toml"
    terms.write_text("[filter]\nicr_shift_m = 0.01\nomega_bias_corr_s = 1.0\n"
                     "sigma_omega_bias_radps = 0.01\nslip_mean = 0.02\n")
    return {"plain": _batch(root / "s"),
            "calibrated": _batch(root / "s", "--calibration", str(cal)),
            "terms": _batch(root / "s", "--config", str(terms))}


def _batch(sessions_dir: Path, *args: str) -> Path:
    """One short simulated `--batch` session; returns its folder (the output's last line)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        assert main(["--batch", "--laps", "1", "--seed", "3", "--sessions-dir",
                     str(sessions_dir), *args]) == 0
    return Path(out.getvalue().strip().splitlines()[-1].removeprefix("session: "))


def _csv_cells(path: Path) -> dict[str, list[str]]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return {name: [row[i] for row in rows[1:]] for i, name in enumerate(rows[0])}


@pytest.mark.parametrize("kind", ["plain", "calibrated", "terms"])
def test_a_replay_reproduces_the_runs_filtered_states_to_the_last_bit(sessions, kind):
    path = sessions[kind]
    rec = load_recording(path)
    assert rec.exact and rec.own_settings and not rec.notes
    if kind == "calibrated":
        assert rec.cfg.filter.model_lag_s == 0.27  # the calibration's lag reached the model
    if kind == "terms":
        assert rec.cfg.filter.icr_shift_m == 0.01 and rec.cfg.filter.omega_bias_corr_s == 1.0
    result = replay(rec)
    cells = _csv_cells(path / "samples.csv")
    assert len(cells["t_s"]) > 500
    for column, values in (("pred_cg_e_m", result.pred_e), ("pred_cg_n_m", result.pred_n),
                           ("pred_heading_rad", result.pred_heading)):
        assert [repr(v) for v in values.tolist()] == cells[column], column
    meas = _csv_cells(path / "measurements.csv")
    assert [repr(v) for v in result.filt_e.tolist()] == meas["filt_prism_e_m"]
    assert [str(v) for v in result.accepted.tolist()] == meas["gate_accepted"]


def test_the_commands_samples_csv_lacks_are_recorded_and_needed(sessions):
    path = sessions["plain"]
    events = [json.loads(line) for line in (path / "events.jsonl").read_text().splitlines()]
    commands = [e for e in events if e["type"] == "command"]
    assert commands[0]["cause"] == "run start" and commands[0]["t_s"] == 0.0
    assert any(e["cause"] == "keep-alive" for e in commands)
    rec = load_recording(path)
    rows = set(rec.samples["t_s"].tolist())
    # without the keep-alive re-sends (same speeds, other sub-steps) the states differ
    without = dataclasses.replace(rec, ops=[op for op in rec.ops if op[0] != COMMAND
                                            or op[1] in rows or op[1] == 0.0])
    exact, rough = replay(rec), replay(without)
    assert not np.array_equal(exact.pred_e, rough.pred_e)
    assert np.max(np.abs(exact.pred_e - rough.pred_e)) < 1e-3  # close: the same speeds
    # and other settings give other states: the comparison above can fail
    other = replay(rec.with_filter(sigma_omega_base_radps=0.02))
    assert not np.array_equal(exact.pred_e, other.pred_e)


def test_innovations_and_their_nis_are_the_filters(sessions):
    result = replay(load_recording(sessions["plain"]))
    i = result.scored()[100]
    s = np.array([[result.s_ee[i], result.s_en[i]], [result.s_en[i], result.s_nn[i]]])
    nu = np.array([result.nu_e[i], result.nu_n[i]])
    assert result.nis[i] == pytest.approx(nu @ np.linalg.solve(s, nu), rel=1e-9)
    stats = innovation_stats([result])
    assert stats["updates"] == result.scored().size
    assert 0.5 < stats["mean_nis"] < 3.0 and 0.0 < stats["outside_95"] < 0.2
    # the simulator's station noise: 1.5 mm along the line of sight, 0.5 mm across
    assert 1.0 < stats["rms_los_mm"] < 3.0 and 0.3 < stats["rms_cross_mm"] < 1.2
    assert NIS_BAND[0] == pytest.approx(0.0506, abs=1e-4)
    assert NIS_BAND[1] == pytest.approx(7.378, abs=1e-3)


def test_the_estimate_against_the_truth_in_simulation(sessions):
    rec = load_recording(sessions["plain"])
    assert truth_errors(replay(rec))["epoch"]["rows"] == 0  # one lap: lap 1 is not counted
    err = truth_errors(replay(dataclasses.replace(rec, excluded_laps=())))
    assert err["compared"] == "prism"
    for key in ("epoch", "command"):
        assert err[key]["rows"] > 500
        assert 0.05 < err[key]["rms_across_mm"] < 3.0, err


def test_sessions_replay_prints_the_statistics_and_writes_the_files(sessions, capsys, tmp_path):
    path = sessions["calibrated"]
    assert main(["sessions", "replay", str(path)]) == 0
    out = capsys.readouterr().out
    assert "reproduced exactly" in out and "mean NIS" in out and "95 % band" in out
    assert "against the simulator's truth" in out
    inno = _csv_cells(path / "replay" / "innovations.csv")
    assert len(inno["nis"]) == len(_csv_cells(path / "measurements.csv")["t_meas_s"])
    summary = json.loads((path / "replay" / "summary.json").read_text())
    assert summary["reproduction"]["equal"] == summary["reproduction"]["rows"] > 0
    # other settings: written where --out says, and no longer the run's states
    toml = tmp_path / "f.toml"
    toml.write_text("[filter]\nsigma_meas_m = 0.0075\n")
    assert main(["sessions", "replay", str(path), "--config", str(toml),
                 "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "--config" in out and "reproduced exactly" not in out
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["filter"][
        "sigma_meas_m"] == 0.0075


def test_bad_input_is_one_line_and_exit_2(sessions, capsys, tmp_path):
    assert main(["sessions", "replay", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a session folder" in err
    no_filter = tmp_path / "no-filter"
    shutil.copytree(sessions["plain"], no_filter)
    manifest = json.loads((no_filter / "manifest.json").read_text())
    manifest["config"]["filter"]["enabled"] = False
    (no_filter / "manifest.json").write_text(json.dumps(manifest))
    assert main(["sessions", "replay", str(no_filter)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "without the Kalman filter" in err
    empty = tmp_path / "empty"
    shutil.copytree(sessions["plain"], empty)
    header = (empty / "measurements.csv").read_text().splitlines()[0]
    (empty / "measurements.csv").write_text(header + "\n")
    assert main(["sessions", "replay", str(empty)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no measurements" in err
    assert main(["sessions", "replay", str(sessions["plain"]), "--calibration",
                 str(tmp_path / "none.json")]) == 2
    assert capsys.readouterr().err.count("\n") == 1


@pytest.mark.parametrize("module", ["core.estimation", "dozer_tui.commands.replay",
                                    "dozer_tui.commands.filter"])
def test_the_estimation_modules_do_not_import_textual(module):
    code = (f"import sys, importlib; importlib.import_module({module!r}); "
            "print([m for m in ('textual', 'rich') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_replay_and_filter_fit_take_the_sessions_their_settings_the_same_way(capsys):
    """--sessions-dir, --config and --calibration are declared once (dozer_tui.recordings) for
    `sessions replay` and `filter fit`: the same names and metavars, a --sessions-dir given
    before the command kept by both, after it taken by both."""
    from dozer_tui.cli import build_parser

    parser = build_parser()
    for command in (["sessions", "replay", "S"], ["filter", "fit", "S"]):
        args = parser.parse_args(["--sessions-dir", "before", *command])
        assert (args.sessions_dir, args.config, args.calibration) == ("before", None, None)
        args = parser.parse_args([*command, "--sessions-dir", "after", "--config", "c.toml",
                                  "--calibration", "cal"])
        assert (args.sessions_dir, args.config, args.calibration) == ("after", "c.toml", "cal")
        with pytest.raises(SystemExit):
            parser.parse_args([*command, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        for option in ("--sessions-dir DIR sessions folder (default: $DOZER_TUI_SESSIONS, else "
                       "./sessions)", "--config FILE.toml settings", "--calibration NAME|FILE"):
            assert option in text, (command, text)
