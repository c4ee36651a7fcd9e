"""`dozer-tui --batch` end to end: the CLI, the session on disk, determinism, crash recovery,
bad input, and the controller against no control."""

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from waits import wait_until

from core.config import build_config
from core.session import load_session, recompute_summary
from dozer_tui.assembly import run_simulated

CLI = [sys.executable, "-m", "dozer_tui"]


def _cli(*args, timeout=120):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout)


def test_batch_prints_the_table_and_the_session(tmp_path):
    out = _cli("--batch", "--laps", "2", "--sessions-dir", str(tmp_path))
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert lines[-1].startswith("session: ")
    path = Path(lines[-1].split("session: ", 1)[1])
    assert path.parent == tmp_path
    assert "straight" in out.stdout and "All Laps" in out.stdout and "Lap 2" in out.stdout
    session = load_session(path)
    assert session.manifest["status"] == "completed"
    for name in ("manifest.json", "samples.csv", "measurements.csv", "events.jsonl",
                 "trajectory.csv", "summary.json"):
        assert (path / name).is_file(), name
    s = session.samples
    assert set(s["segment"]) == {"straight", "clothoid", "circle"}
    assert int(s["lap"].min()) == 1 and int(s["lap"].max()) == 2
    assert {"true_lat_dev_mm", "pred_cg_e_m", "p", "v_left_mps"} <= set(s)
    # the summary recomputed from samples.csv alone matches summary.json (but for the marker
    # that says it was recomputed)
    recomputed = recompute_summary(path)
    assert recomputed.pop("recomputed_from") == "samples.csv"
    assert recomputed == json.loads((path / "summary.json").read_text())
    total = session.summary["rms_mm"]["all"]["total"]
    assert 0.8 < total < 3.0  # measured RMS: never below the noise floor on this simulator
    assert session.summary["excluded_laps"] == [1]


def test_identical_seeds_give_identical_sessions(tmp_path):
    cfg = build_config("nominal", overrides={"run": {"laps": 2, "seed": 5}})
    _, s1, p1 = run_simulated(cfg, tmp_path / "a")
    _, s2, p2 = run_simulated(cfg, tmp_path / "b")
    assert (p1 / "samples.csv").read_bytes() == (p2 / "samples.csv").read_bytes()
    assert (p1 / "measurements.csv").read_bytes() == (p2 / "measurements.csv").read_bytes()
    assert s1 == s2
    other = build_config("nominal", overrides={"run": {"laps": 2, "seed": 6}})
    _, _, p3 = run_simulated(other, tmp_path / "c")
    assert (p3 / "samples.csv").read_bytes() != (p1 / "samples.csv").read_bytes()


def test_the_controller_beats_no_control(tmp_path):
    ctl = build_config("nominal", overrides={"run": {"laps": 1, "excluded_laps": []}})
    res, summ, _ = run_simulated(ctl, tmp_path)
    assert res.status == "completed"
    off = build_config("nominal", overrides={
        # the safety envelope opened: with it the uncontrolled dozer is stopped at 5 cm
        "run": {"laps": 1, "excluded_laps": [], "max_duration_factor": 0.5,
                "max_lateral_deviation_m": 10.0, "max_heading_error_rad": 4.0,
                "floor_margin_m": 100.0},
        "controller": {"name": "pid", "precontrol": False,
                       "gains_feedback_only": {"kp": 0.0, "ki": 0.0, "kd": 0.0}}})
    res_off, summ_off, _ = run_simulated(off, tmp_path)
    assert res_off.status == "aborted"  # drove off the oval and never finished the lap
    assert summ["rms_mm"]["all"]["total"] < 3.0
    assert summ_off["rms_mm"]["all"]["total"] > 30 * summ["rms_mm"]["all"]["total"]


def test_killed_run_is_recovered_as_crashed_on_next_start(tmp_path):
    proc = subprocess.Popen([*CLI, "--batch", "--laps", "40", "--sessions-dir", str(tmp_path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        def written() -> list[Path]:
            return [f for f in tmp_path.glob("*/samples.csv") if f.stat().st_size > 60_000]

        assert wait_until(lambda: written(), timeout_s=60, step_s=0.05), \
            "the batch run wrote no samples"
        samples = written()[0]
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    path = samples.parent
    assert json.loads((path / "manifest.json").read_text())["status"] == "running"
    rows_on_disk = (path / "samples.csv").read_text().count("\n") - 1
    out = _cli("--batch", "--laps", "1", "--sessions-dir", str(tmp_path))  # the next start
    assert out.returncode == 0, out.stderr
    session = load_session(path)
    assert session.manifest["status"] == "crashed"
    assert session.n_samples >= rows_on_disk - 1  # at most a partial last line is dropped
    assert session.summary is not None
    assert session.summary == recompute_summary(path)


def test_sigterm_stops_the_tracks_and_closes_the_session(tmp_path):
    proc = subprocess.Popen([*CLI, "--batch", "--laps", "40", "--sessions-dir", str(tmp_path)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def driving() -> bool:  # the control loop runs: samples.csv has rows beyond its header
        found = list(tmp_path.glob("*/samples.csv"))
        return bool(found) and found[0].read_text().count("\n") > 20

    assert wait_until(driving, timeout_s=60, step_s=0.05), "the batch run wrote no samples"
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1
    path = Path(out.strip().splitlines()[-1].split("session: ", 1)[1])
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["status"] == "aborted"
    assert "SIGTERM" in manifest["exit_reason"]


SIGNAL_INSIDE_THE_LOCK = """
import collections, signal, sys
from core.config import build_config
from core.interfaces import VirtualClock
from core.trajectory import load_trajectory
from dozer_tui.commands.batch import SignalStop
from dozer_tui.assembly import prepare_run
from dozer_tui.options import Setup

class SignalOnAppend(collections.deque):  # the runner appends to its path under its lock
    def append(self, item):
        super().append(item)
        if len(self) == 50:
            signal.raise_signal(signal.SIGTERM)

cfg = build_config("nominal", overrides={"run": {"laps": 4}})
setup = Setup(cfg=cfg, trajectory=load_trajectory("oval"), sessions_dir=sys.argv[1])
stopper = SignalStop()
runner, writer, inst = prepare_run(setup, VirtualClock())
stopper.attach(runner)
runner._path = SignalOnAppend(maxlen=runner.PATH_BUFFER)
result = runner.run()
inst.close()
print(result.status, result.reason)
"""


def test_a_signal_while_the_loop_holds_its_lock_still_stops_the_run(tmp_path):
    # the handler runs in the control thread itself, in the middle of whatever it was doing
    out = subprocess.run([sys.executable, "-c", SIGNAL_INSIDE_THE_LOCK, str(tmp_path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "aborted stopped by signal SIGTERM"
    (path,) = tmp_path.glob("*/manifest.json")
    assert json.loads(path.read_text())["status"] == "aborted"


@pytest.mark.parametrize("args, words", [
    (["--laps", "0"], ["run.laps"]),
    (["--speed", "0.5"], ["speed_mps", "maximum track speed"]),
    (["--sim-profile", "nominal", "--trajectory", "no/such/file.txt"], ["no/such/file.txt"]),
])
def test_bad_arguments_give_one_line_and_exit_2(tmp_path, args, words):
    out = _cli("--batch", "--sessions-dir", str(tmp_path), *args)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
    for w in words:
        assert w in out.stderr


def test_bad_trajectory_file_names_the_line(tmp_path):
    f = tmp_path / "path.txt"
    f.write_text("# E N\n0 0\n1 0\n2 zero\n3 0\n")
    out = _cli("--batch", "--sessions-dir", str(tmp_path), "--trajectory", str(f))
    assert out.returncode == 2
    assert f"{f}:4:" in out.stderr and "zero" in out.stderr  # file:line: what is wrong
    assert "Traceback" not in out.stderr


@pytest.mark.parametrize("text, words", [
    ("[run]\nlaps = 'four'\n", ["run.laps", "whole number"]),
    ("[controler]\nkp = 1\n", ["controler"]),
    ("[run\nlaps = 2\n", ["config.toml"]),
    ("[filter]\nsigma_meas_m = -1.0\n", ["filter.sigma_meas_m"]),
])
def test_bad_config_names_file_and_key(tmp_path, text, words):
    cfg = tmp_path / "config.toml"
    cfg.write_text(text)
    out = _cli("--batch", "--sessions-dir", str(tmp_path), "--config", str(cfg))
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    for w in words:
        assert w in out.stderr
    assert not any(p.is_dir() and p.name != "calibrations" for p in tmp_path.iterdir()), \
        "no session folder for a run that never started"


def test_config_file_values_reach_the_session(tmp_path):
    cfg = tmp_path / "lab.toml"
    cfg.write_text("[run]\nlaps = 2\nspeed_mps = 0.08\n[total_station]\nrate_hz = 8.0\n")
    out = _cli("--batch", "--sessions-dir", str(tmp_path), "--config", str(cfg))
    assert out.returncode == 0, out.stderr
    path = Path(out.stdout.strip().splitlines()[-1].split("session: ", 1)[1])
    m = json.loads((path / "manifest.json").read_text())
    assert m["config"]["run"]["speed_mps"] == 0.08
    assert m["config"]["total_station"]["rate_hz"] == 8.0
    assert m["laps_completed"] == 2


def test_commands_keep_flowing_through_a_measurement_gap(tmp_path):
    # a dropout-heavy total station: the box must still get a command at least every keepalive
    from core.interfaces import VirtualClock
    from core.trajectory import load_trajectory
    from dozer_tui.assembly import prepare_run
    from dozer_tui.options import Setup

    cfg = build_config("nominal", overrides={"run": {"laps": 1},
                                             "total_station": {"dropout_prob": 0.3}})
    setup = Setup(cfg=cfg, trajectory=load_trajectory("oval"), sessions_dir=tmp_path)
    runner, writer, inst = prepare_run(setup, VirtualClock())
    sent = []
    real_send = inst.sink.send

    def spy(now, vl, vr):
        sent.append(now)
        return real_send(now, vl, vr)

    inst.sink.send = spy
    result = runner.run()
    assert result.status == "completed", result.reason
    gaps = np.diff(sent)
    assert len(sent) > result.cycles + 1  # keep-alives were sent between the measurements
    assert gaps.max() <= cfg.run.command_keepalive_s + cfg.run.poll_period_s + 1e-9


def test_lost_lock_stops_the_tracks_at_once(tmp_path):
    cfg = build_config("nominal", overrides={"run": {"laps": 2},
                                             "total_station": {"lock_loss_per_min": 3.0}})
    result, _, path = run_simulated(cfg, tmp_path)
    assert result.status == "aborted" and "lost the prism" in result.reason
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["status"] == "aborted" and "lost the prism" in manifest["exit_reason"]
    events = [json.loads(line) for line in (path / "events.jsonl").read_text().splitlines()]
    assert any(e["type"] == "run_end" and e["status"] == "aborted" for e in events)


def test_a_failing_disk_stops_the_run(tmp_path, monkeypatch):
    from core.session import writer as session_mod

    cfg = build_config("nominal", overrides={"run": {"laps": 4}})
    real_append = session_mod._CsvAppender.append
    calls = {"n": 0}

    def failing(self, row):
        calls["n"] += 1
        if calls["n"] > 300:
            raise OSError(28, "No space left on device")
        return real_append(self, row)

    monkeypatch.setattr(session_mod._CsvAppender, "append", failing)
    result, _, path = run_simulated(cfg, tmp_path)
    assert result.status == "aborted" and "cannot be written" in result.reason
    assert "No space left" in result.reason


@pytest.mark.parametrize("args, words", [
    (["--box", "/dev/ttyUSB9"], ["simulator", "--box"]),
    (["--rc", "/dev/ttyUSB9"], ["simulator", "--box"]),  # the old name of --box
    (["--total-station", "geocom"], ["geocom:PORT"]),
    (["--total-station", "geocom:/dev/no-such-tty"], ["--box"]),
    (["--total-station", "geocom:/dev/no-such-tty", "--box", "/dev/no-such-box"], ["/dev/no-such"]),
])
def test_bad_instrument_arguments_are_one_line(tmp_path, args, words):
    out = _cli("--batch", "--sessions-dir", str(tmp_path), *args)
    assert out.returncode != 0
    assert "Traceback" not in out.stderr
    for w in words:
        assert w in out.stderr


@pytest.mark.parametrize("args", [["--sim-profile", "stress"], ["--no-precontrol", "--seed", "2"]])
def test_the_engine_tests_helper_drives_what_batch_drives(tmp_path, args, capsys):
    """tests/simrun.py builds a run from core and drivers alone, for the engine's tests: its
    samples.csv and measurements.csv are the --batch session's, byte for byte."""
    from simrun import run_to_end

    from dozer_tui.cli import main

    assert main(["--batch", "--laps", "1", *args, "--sessions-dir", str(tmp_path / "b")]) == 0
    batch = Path(capsys.readouterr().out.strip().splitlines()[-1].removeprefix("session: "))
    profile = "stress" if "stress" in args else "nominal"
    cfg = build_config(profile, overrides={"run": {"laps": 1, "seed": 2 if "--seed" in args else 1},
                                           "controller": {"precontrol": "--no-precontrol" not in args}})
    result, _, engine = run_to_end(cfg, tmp_path / "e")
    assert result.status == "completed", result.reason
    for name in ("samples.csv", "measurements.csv"):
        assert (engine / name).read_bytes() == (batch / name).read_bytes(), name
