"""Sweeps under accident and attack (issue 21): one sweep per folder, resumes only with the same
settings and file contents, runs lost to I/O and damaged rows redone, only a sweep's own folder
reused, a killed sweep takes its pool with it, every size bounded before anything is built.

Most cases run the sweep engine on a pool that makes up its rows (no simulation); the lock and
kill cases run real `dozer-tui sweep` processes of a few one-lap, summary-only runs.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from core.analysis import CELL_KEYS
from core.config import BOUNDS, build_config
from core.interfaces import ConfigError
from dozer_tui.cli import main
from dozer_tui.experiments.aggregate import aggregate
from dozer_tui.experiments.plan import SweepPlan, parse_param, parse_seeds
from dozer_tui.experiments.results import read_results, result_columns
from dozer_tui.experiments.sweep import run_sweep
from tests.waits import wait_until

ROOT = Path(__file__).resolve().parents[1]


class FakePool:
    """A pool whose runs make up a completed row from the seed, or the row `make(job)` returns;
    counts the runs it was given."""

    def __init__(self, make=None) -> None:
        self.make = make
        self.runs = 0

    def map_completed(self, fn, items):
        for i, job in enumerate(items):
            self.runs += 1
            row = self.make(job) if self.make else None
            yield i, row if row is not None else fake_row(job.cfg.run.seed)


def fake_row(seed: int, status="completed", reason="2 laps driven") -> dict:
    row = {"status": status, "reason": reason, "clipped_fraction": 0.0, "wall_s": 0.1,
           "session": ""}
    for measure in ("rms", "true_rms"):
        for cell in CELL_KEYS:
            row[f"{measure}_{cell}_mm"] = 1.0 + seed
    return row


def make_plan(seeds=(1, 2, 3), values="0.05,0.07", base=None, config_file=None) -> SweepPlan:
    return SweepPlan((parse_param(f"prism_offset_m={values}"),), tuple(seeds), ("nominal",),
                     config_file, base or {"run": {"laps": 2}})


def assert_results_valid(path: Path, plan: SweepPlan) -> list[dict]:
    """results.csv: the plan's header, every row whole, each run at most once."""
    columns = result_columns(plan)
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == columns
    assert all(len(r) == len(columns) for r in rows[1:]), rows
    keys = [tuple(r[:len(plan.params) + 2]) for r in rows[1:]]
    assert len(keys) == len(set(keys)), keys
    return read_results(path)


def sweep_cmd(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "dozer_tui", "sweep", "--param", "prism_offset_m=0.05",
            "--laps", "1", "--summary-only", "--no-plots", "--out", str(out), *extra]


def env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


# ---- one sweep per folder ------------------------------------------------------------------------

def test_two_concurrent_sweeps_into_one_folder_one_refused(tmp_path, capsys):
    out = tmp_path / "sweep"
    first = subprocess.Popen(sweep_cmd(out, "--seeds", "1", "--jobs", "1"), env=env(),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # the first holds the folder once it wrote its pid into the lock file
        assert wait_until(lambda: (out / ".sweep.lock").exists()
                          and (out / ".sweep.lock").read_text().strip() == str(first.pid), 60)
        t0 = time.monotonic()
        code = main(["sweep", "--param", "prism_offset_m=0.05", "--seeds", "1", "--laps", "1",
                     "--summary-only", "--no-plots", "--jobs", "1", "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2 and "another sweep is running into it" in err, err
        assert len(err.strip().splitlines()) == 1 and time.monotonic() - t0 < 10
        _, first_err = first.communicate(timeout=240)
    finally:
        first.kill()
    assert first.returncode == 0, first_err
    rows = assert_results_valid(out / "results.csv", make_plan((1,), "0.05"))
    assert [(r["seed"], r["status"]) for r in rows] == [("1", "completed")]


# ---- the fingerprint -----------------------------------------------------------------------------

def test_resume_refuses_changed_seeds_grid_options_and_file_contents(tmp_path):
    traj = tmp_path / "path.csv"
    traj.write_text("x,y\n0,0\n1,0\n")
    cal = tmp_path / "cal.json"
    cal.write_text("{}")
    out = tmp_path / "sweep"
    base = {"run": {"laps": 2, "trajectory": str(traj)}}
    run_sweep(make_plan(base=base), out, FakePool(), calibration_ref=str(cal))
    stored = json.loads((out / "sweep.json").read_text())
    assert stored["seeds"] == [1, 2, 3] and str(traj) in stored["trajectory_sha256"]

    def refused(plan, ref=str(cal)) -> str:
        pool = FakePool()
        with pytest.raises(ConfigError) as err:
            run_sweep(plan, out, pool, calibration_ref=ref)
        assert pool.runs == 0
        return str(err.value)

    assert "changed: seeds" in refused(make_plan((1, 2, 3, 4), base=base))
    assert "changed: values" in refused(make_plan(values="0.05,0.08", base=base))
    assert "changed: base" in refused(make_plan(base={"run": {"laps": 3,
                                                              "trajectory": str(traj)}}))
    traj.write_text("x,y\n0,0\n2,0\n")  # same name, other content
    assert "changed: trajectory_sha256" in refused(make_plan(base=base))
    traj.write_text("x,y\n0,0\n1,0\n")
    cal.write_text('{"other": 1}')
    assert "changed: calibration_sha256" in refused(make_plan(base=base))
    cal.write_text("{}")
    again = run_sweep(make_plan(base=base), out, FakePool(), calibration_ref=str(cal))
    assert (again.ran, again.skipped) == (0, 6)


def test_a_corrupt_sweep_json_is_a_clear_error(tmp_path, capsys):
    out = tmp_path / "sweep"
    run_sweep(make_plan(), out, FakePool())
    (out / "sweep.json").write_text('{"base": ')
    with pytest.raises(ConfigError, match="sweep.json: damaged"):
        run_sweep(make_plan(), out, FakePool())
    (out / "sweep.json").write_text("[1, 2]")
    capsys.readouterr()
    assert main(["sweep", "--param", "prism_offset_m=0.05,0.07", "--seeds", "1-3", "--laps", "2",
                 "--jobs", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "damaged" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


# ---- runs lost, rows damaged ---------------------------------------------------------------------

IO_REASON = ("the session files cannot be written ([Errno 28] No space left on device); tracks "
             "stopped. Free space on the disk")


def test_runs_lost_to_io_errors_or_exceptions_are_redone_on_resume(tmp_path):
    out = tmp_path / "sweep"

    def failing(job):
        if job.cfg.run.seed == 2:
            return fake_row(2, "aborted", IO_REASON)
        if job.cfg.run.seed == 3:
            raise OSError("worker lost")  # raised in the pool's loop: as a worker exception
        return None

    class Raising(FakePool):
        def map_completed(self, fn, items):
            for i, job in enumerate(items):
                self.runs += 1
                try:
                    row = failing(job)
                except OSError as exc:
                    row = exc
                yield i, row if row is not None else fake_row(job.cfg.run.seed)

    first = run_sweep(make_plan(), out, Raising())
    assert first.failed == 4 and len(first.errors) == 4
    assert sorted(r["seed"] for r in first.rows) == ["1", "1"]
    # a row of an older sweep that recorded a lost run as final
    with (out / "results.csv").open("a", newline="") as fh:
        row = {"prism_offset_m": 0.05, "seed": 2, "profile": "nominal", **fake_row(2, "aborted",
                                                                                IO_REASON)}
        csv.writer(fh, lineterminator="\n").writerow(
            ["" if row.get(c) is None else row[c] for c in result_columns(make_plan())])
    pool = FakePool()
    again = run_sweep(make_plan(), out, pool)
    assert pool.runs == 4 and again.lost == 1 and again.skipped == 2
    rows = assert_results_valid(out / "results.csv", make_plan())
    assert len(rows) == 6 and all(r["status"] == "completed" for r in rows)


def test_a_damaged_row_is_counted_and_its_run_redone_never_n_7(tmp_path):
    out = tmp_path / "sweep"
    plan = make_plan(seeds=(1, 2, 3, 4, 5, 6), values="0.05")
    run_sweep(plan, out, FakePool())
    lines = (out / "results.csv").read_text().splitlines(keepends=True)
    lines[3] = lines[3][:25] + "\n"  # a row cut in the middle, a line still after it
    lines.insert(5, lines[5])  # a row twice
    lines.insert(6, "0.05,9,nominal,completed,x" + ",1" * 16 + ",\n")  # a run of no plan
    (out / "results.csv").write_text("".join(lines))
    pool = FakePool()
    again = run_sweep(plan, out, pool)
    assert again.damaged == 3 and pool.runs == 1
    rows = assert_results_valid(out / "results.csv", plan)
    (agg,) = aggregate(rows, ["prism_offset_m"])
    assert agg["n"] == 6


# ---- only a sweep's own folder -------------------------------------------------------------------

def test_a_folder_of_the_users_own_is_refused_and_nothing_left_behind(tmp_path, capsys):
    mine = tmp_path / "study"
    mine.mkdir()
    (mine / "aggregate.csv").write_text("my,own\n1,2\n")
    (mine / "rms_vs_prism_offset_m.png").write_bytes(b"my plot")
    before = {p.name: p.read_bytes() for p in mine.iterdir()}
    args = ["sweep", "--param", "prism_offset_m=0.05", "--seeds", "1", "--laps", "1",
            "--jobs", "1", "--out"]
    assert main([*args, str(mine)]) == 2
    assert "no sweep made" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in mine.iterdir()} == before  # no sweep.json, sessions/
    # --out a file
    target = tmp_path / "file.txt"
    target.write_text("keep")
    assert main([*args, str(target)]) == 2
    assert "not a folder" in capsys.readouterr().err and target.read_text() == "keep"
    # refused for a bad option: the new folder is never made
    assert main([*args, str(tmp_path / "new"), "--scheduler", "127.0.0.1"]) == 2
    assert not (tmp_path / "new").exists()


# ---- a killed sweep takes its pool with it -------------------------------------------------------

def _children() -> dict[int, int]:
    """pid -> parent pid of every live (not zombie) process."""
    out = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rfind(")") + 2:].split()
            if fields[0] != "Z":
                out[int(entry)] = int(fields[1])
    return out


def _descendants(pid: int) -> set[int]:
    table = _children()
    found, frontier = set(), {pid}
    while frontier:
        frontier = {p for p, parent in table.items() if parent in frontier} - found
        found |= frontier
    return found


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_kill_9_of_the_sweep_leaves_no_worker_behind(tmp_path):
    out = tmp_path / "sweep"
    proc = subprocess.Popen(sweep_cmd(out, "--seeds", "1-6", "--jobs", "2"), env=env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        # the resource tracker, the forkserver and both workers (the forkserver's children)
        assert wait_until(lambda: len(_descendants(proc.pid)) >= 4, 90, 0.05)
        family = _descendants(proc.pid)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert wait_until(lambda: not (family & set(_children())), 15, 0.05), \
        f"left running: {family & set(_children())}"


# ---- bounds, before anything is built -------------------------------------------------------------

@pytest.mark.parametrize("extra, words", [
    (["--seeds", "0-1000000000"], ["1000000001 seeds", "DOZER_TUI_MAX_SEEDS"]),
    (["--param", "run.speed_mps=0.01:0.1:1e-9"], ["values", "DOZER_TUI_MAX_VALUES"]),
    (["--param", "run.max_lateral_deviation_m=0.001:1:0.001", "--seeds", "1-1000"],
     ["1000000 runs", "DOZER_TUI_MAX_RUNS"]),
    (["--jobs", "0"], ["--jobs must be from 1 to", "DOZER_TUI_MAX_JOBS"]),
    (["--jobs", "100000"], ["--jobs must be from 1 to"]),
    (["--scheduler", "127.0.0.1"], ["--scheduler", "tcp://HOST:PORT"]),
    (["--scheduler", "tcp://127.0.0.1:abc"], ["--scheduler"]),
    (["--scheduler", "foo://127.0.0.1:8786"], ["--scheduler"]),
])
def test_sizes_and_addresses_refused_at_once(tmp_path, capsys, extra, words):
    out = tmp_path / "s"
    t0 = time.monotonic()
    assert main(["sweep", "--param", "prism_offset_m=0.05", "--laps", "1", "--out", str(out),
                 *extra]) == 2
    assert time.monotonic() - t0 < 5
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and all(w in err for w in words), err
    assert not out.exists()


def test_limits_are_raised_by_their_variables(monkeypatch):
    plan = make_plan(seeds=tuple(range(1, 7)))
    monkeypatch.setenv("DOZER_TUI_MAX_RUNS", "11")
    with pytest.raises(ConfigError, match="12 runs, more than the limit of 11"):
        plan.check_size()
    monkeypatch.setenv("DOZER_TUI_MAX_RUNS", "12")
    plan.check_size()
    assert parse_seeds("5-7,1,6") == [5, 6, 7, 1]
    monkeypatch.setenv("DOZER_TUI_MAX_SEEDS", "3")
    with pytest.raises(ConfigError, match="DOZER_TUI_MAX_SEEDS"):
        parse_seeds("1-4")
    # seeds listed in linear time: a 100 000-seed range well under a second
    monkeypatch.delenv("DOZER_TUI_MAX_SEEDS")
    t0 = time.monotonic()
    assert len(parse_seeds("0-99999")) == 100_000
    assert time.monotonic() - t0 < 1.0


def test_a_plan_builds_its_runs_lazily():
    plan = make_plan(seeds=tuple(range(1, 1001)), values="0.05")
    specs = plan.specs()
    assert not isinstance(specs, list) and next(specs).seed == 1
    assert plan.count() == 1000 and len(plan.combo_configs) == 1  # one config per combination


def test_tune_with_one_lap_refused(tmp_path, capsys):
    assert main(["tune", "--controller", "stanley", "--laps", "1", "--budget", "2",
                 "--train-seeds", "1", "--test-seeds", "2", "--out", str(tmp_path / "t.toml")]) == 2
    err = capsys.readouterr().err
    assert "nothing to optimise" in err and "--laps 2" in err
    assert not (tmp_path / "t.toml").exists()


# ---- combinations that cannot work, names checked first -------------------------------------------

def test_rate_1_hz_with_the_1_s_stale_limit_refused_with_the_reason():
    with pytest.raises(ConfigError, match="rate_hz 1 Hz gives a position every 1 s"):
        build_config(overrides={"total_station": {"rate_hz": 1.0}})
    # consistent limits are accepted at the bottom of the range
    build_config(overrides={"total_station": {"rate_hz": 1.0},
                            "run": {"max_measurement_age_s": 2.5}})


def test_p_values_bound_says_whole_numbers():
    assert "whole numbers" in BOUNDS["calibration.p_values"].describe()
    assert not BOUNDS["calibration.p_values"].admits(60.5)


def test_a_bad_calibration_name_is_refused_before_any_drive(tmp_path, capsys):
    sessions = tmp_path / "sessions"
    t0 = time.monotonic()
    assert main(["calibration", "run", "--name", "../escape", "--sessions-dir", str(sessions)]) == 2
    assert time.monotonic() - t0 < 10
    assert "calibration name" in capsys.readouterr().err
    assert not any(sessions.glob("*/manifest.json"))
    assert main(["calibration", "show", "no-such-cal", "--sessions-dir", str(sessions)]) == 2
