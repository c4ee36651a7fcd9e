"""Chaos: many short simulated runs, each with random faults, must all end in a valid session.

Virtual time, seeded (run k draws from `random.Random(SEED + k)`; a failure names k and what it
drew, and `CHAOS_RUNS=k1,k2` replays only those). The faults: a track stuck or running away, the
prism lost for good, the total station's port lost (its driver raises), bursts of lock loss or
dropouts, frozen positions, a disk that fills up under the session writer (the writer's `Disk` hook)
or a session folder made read-only, and a SIGTERM / SIGINT / SIGHUP delivered to this process at a
random cycle, handled by batch mode's own signal handler (`SignalStop`), or an emergency stop. The
runs are a few seconds of simulated time: a short open path (completes at its end) or a fraction of
a lap of the oval (always stopped by a signal if nothing else ends it).

Every run must end with: a final status and a reason (the same in the result and the manifest),
the tracks commanded to stop (the simulated box's last command), every row of samples.csv and
measurements.csv and every line of events.jsonl parseable (a partial last line only after a
write error), summary.json equal to its recomputation from samples.csv, the manifest's row count
equal to the file's, and one run_end event unless the disk refused it. A session whose final
manifest could not be written (the read-only folder) must keep the run's reason in run_end, and
the recovery must close it with that reason and the same status.
"""

from __future__ import annotations

import errno
import functools
import gc
import json
import os
import random
import signal
from pathlib import Path

import pytest

from core.config import build_config
from core.session import load_session, recover_session
from core.session.reader import count_rows, read_csv_table, read_events, recompute_summary
from core.session.schema import FINAL_STATUSES, SessionError
from core.session.writer import SPACE_RESERVE, SessionWriter
from core.trajectory import load_trajectory
from dozer_tui.assembly import prepare_run
from dozer_tui.commands.batch import SignalStop
from dozer_tui.options import Setup
from drivers.serial_lines import PortLost, port_failure
from tests.faults import CallbackClock, FullDisk, RefusingDisk

SEED = 20261217
RUNS = 200
SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


def draw(k: int) -> dict:
    """Run k's faults and settings (a plain dict: printed when the run fails)."""
    rng = random.Random(SEED + k)
    plan: dict = {"k": k, "open_path": rng.random() < 0.4, "seed": rng.randrange(10_000),
                  "plant": {}, "total_station": {}}
    if rng.random() < 0.3:
        plan["plant"] = {"track_fault": rng.choice(["left-stuck", "right-stuck", "runaway"]),
                         "track_fault_at_s": round(rng.uniform(0.0, 3.0), 2)}
    ts = plan["total_station"]
    if rng.random() < 0.15:
        ts["lock_lost_at_s"] = round(rng.uniform(0.0, 3.0), 2)
    if rng.random() < 0.2:  # bursts of lock loss
        ts.update(lock_loss_per_min=rng.uniform(10.0, 60.0),
                  lock_loss_duration_s=round(rng.uniform(0.2, 1.5), 2))
    if rng.random() < 0.2:  # dropouts
        ts["dropout_prob"] = round(rng.uniform(0.1, 0.7), 2)
    if rng.random() < 0.2:
        ts.update(frozen_at_s=round(rng.uniform(0.0, 3.0), 2),
                  frozen_duration_s=rng.choice([0.0, round(rng.uniform(0.1, 1.0), 2)]))
    # the free bytes left when the run starts (rows take ~0.7 kB a cycle), or when the session
    # folder is made: then it may not start at all
    plan["free_bytes"] = rng.randrange(0, 30_000) if rng.random() < 0.25 else None
    plan["full_from_the_start"] = plan["free_bytes"] is not None and rng.random() < 0.2
    # or the session folder is made read-only as the run starts: rows still go to the open
    # files, but no manifest can be written (the recovery closes the session)
    plan["read_only_folder"] = plan["free_bytes"] is None and rng.random() < 0.12
    # the total station's port fails at a cycle (the driver raises, as on a vanished port)
    if rng.random() < 0.1:
        plan["port_lost_at_poll"] = rng.randrange(1, 60)
    # a stop at a cycle: always on the oval (a lap is far too long), sometimes on the open path;
    # cycle 0: the signal comes while the run is being set up, before the loop starts
    if not plan["open_path"] or rng.random() < 0.3:
        plan["stop"] = rng.choice(["SIGTERM", "SIGTERM", "SIGINT", "SIGHUP", "estop"])
        plan["stop_at_cycle"] = rng.randrange(0, 40)
    return plan


@pytest.fixture(scope="module")
def open_path(tmp_path_factory):
    points = tmp_path_factory.mktemp("path") / "short-open.txt"
    points.write_text("0 0\n0.2 0\n0.4 0.01\n0.6 0.03\n")  # 0.6 m: 6 s at 0.1 m/s
    return load_trajectory(str(points))


@pytest.fixture
def signal_handlers():
    """Batch mode's handlers are installed by each run; pytest's are put back after."""
    saved = {sig: signal.getsignal(sig) for sig in SIGNALS}
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def chaos_run(plan: dict, sessions_dir: Path, open_path) -> dict:
    """Run one plan as `--batch` would (the signal handler included); returns what happened."""
    cfg = build_config("nominal", overrides={
        "run": {"laps": 1, "seed": plan["seed"], "excluded_laps": []},
        "plant": plan["plant"], "total_station": plan["total_station"]})
    traj = open_path if plan["open_path"] else load_trajectory("oval")
    setup = Setup(cfg=cfg, trajectory=traj, sessions_dir=sessions_dir)
    disk = RefusingDisk(errno.EACCES, appends=True) if plan["read_only_folder"] else None
    if plan["free_bytes"] is not None:
        disk = FullDisk(plan["free_bytes"] + 70_000 if plan["full_from_the_start"] else 10 ** 9)
    writer_class = functools.partial(SessionWriter, disk=disk) if disk else SessionWriter
    stopper = SignalStop()
    box = {}

    def stop_now() -> None:
        kind = plan["stop"]
        if kind == "estop":
            box["runner"].estop("emergency stop (chaos)")
        else:
            os.kill(os.getpid(), getattr(signal, kind))  # handled before the next bytecode

    clock = CallbackClock(plan.get("stop_at_cycle", -1), stop_now)
    try:
        runner, writer, inst = prepare_run(setup, clock, writer_class=writer_class)
    except SessionError as exc:  # the disk was full before the run could start
        return {"not_started": str(exc), "disk": disk}
    box["runner"] = runner
    if plan.get("stop_at_cycle") == 0:
        stop_now()
    if plan["read_only_folder"]:
        disk.refusing = True
    elif disk is not None and not plan["full_from_the_start"]:
        disk.free_bytes = plan["free_bytes"]  # the disk fills up while the laps are driven
    if "port_lost_at_poll" in plan:
        _lose_the_port(inst.source, plan["port_lost_at_poll"])
    stopper.attach(runner)
    try:
        result = runner.run()
    except PortLost:
        result = runner.result  # the loop closed the session before it raised
        assert "port_lost_at_poll" in plan
    finally:
        inst.close()
    return {"result": result, "writer": writer, "sink": inst.sink, "disk": disk}


def _lose_the_port(source, at_poll: int) -> None:
    """From its `at_poll`th poll on, the source raises as a driver whose port vanished."""
    poll, polls = source.poll, [0]

    def failing_poll(now_s: float):
        polls[0] += 1
        if polls[0] >= at_poll:
            raise PortLost(port_failure("total station", "/dev/chaos", "read", "chaos"))
        return poll(now_s)

    source.poll = failing_poll


def check(plan: dict, run: dict, sessions_dir: Path) -> None:
    """The session of one run is valid (see the module docstring); a run that could not start
    left no folder behind."""
    if "not_started" in run:
        assert plan["full_from_the_start"] and "No space left on device" in run["not_started"]
        assert not list(sessions_dir.iterdir()), "a half-made session folder was left"
        return
    result, writer, disk = run["result"], run["writer"], run["disk"]
    path = writer.path
    failed = isinstance(disk, FullDisk) and disk.refused > 0
    assert result.status in FINAL_STATUSES and result.reason
    assert run["sink"].stopped, "the last command to the tracks was not the stop"
    reason = result.reason
    if plan["read_only_folder"]:  # the run's reason survives in run_end for the recovery
        assert "closing the session failed" in result.reason
        assert json.loads((path / "manifest.json").read_text())["status"] == "running"
        (run_end,) = [e for e in read_events(path / "events.jsonl") if e["type"] == "run_end"]
        assert run_end["status"] == result.status and reason.startswith(run_end["reason"])
        disk.refusing = False  # writable again
        reason = recover_session(path)["exit_reason"]
        assert reason.startswith(run_end["reason"] + " (the session could not be closed")
    manifest = json.loads((path / "manifest.json").read_text())
    assert manifest["status"] == result.status
    assert manifest["exit_reason"] == reason
    assert not (path / SPACE_RESERVE).exists()
    if result.status == "stopped":
        assert plan.get("stop") == "SIGINT"
    if result.status == "completed":
        assert plan["open_path"] and "end of the open path" in result.reason
    if "/dev/chaos" in result.reason:  # the driver's own words become the reason
        assert "port_lost_at_poll" in plan
        assert result.reason.startswith("total station port /dev/chaos gone (failed on read: chaos)")
    if "stop" in plan and "signal" in result.reason:
        assert f"signal {plan['stop']}" in result.reason
    for name in ("samples.csv", "measurements.csv"):
        _, skipped = read_csv_table(path / name)
        assert skipped == [], f"{name}: rows {skipped} cannot be read"
        text = (path / name).read_bytes()
        assert failed or not text or text.endswith(b"\n"), f"{name} ends in a partial line"
    skipped_events: list[int] = []
    events = read_events(path / "events.jsonl", skipped=skipped_events)
    assert skipped_events == []
    if not failed:
        assert [e["type"] for e in events].count("run_end") == 1
    assert manifest["samples_written"] == count_rows(path / "samples.csv")
    summary = json.loads((path / "summary.json").read_text())
    again = json.loads(json.dumps(recompute_summary(path)))
    assert ({k: v for k, v in summary.items() if k != "recomputed_from"}
            == {k: v for k, v in again.items() if k != "recomputed_from"})
    assert manifest["total_rms_mm"] == summary["rms_mm"]["all"]["total"]
    assert writer.summary is not None  # what batch mode prints
    load_session(path)


def _selected_runs() -> list[int]:
    chosen = os.environ.get("CHAOS_RUNS", "")
    return [int(k) for k in chosen.split(",")] if chosen else list(range(RUNS))


def test_chaos_every_run_ends_in_a_valid_session(tmp_path, open_path, signal_handlers,
                                                  monkeypatch):
    # durability is not what this test checks; a few fsyncs per run on a slow disk would be most
    # of its time
    monkeypatch.setattr(os, "fsync", lambda fd: None)
    # nor is the loop's timing, for which each run starts with a full collection (0.1-0.3 s here)
    monkeypatch.setattr(gc, "collect", lambda *args: 0)
    statuses: dict[str, int] = {}
    disk_full = read_only = 0
    for k in _selected_runs():
        plan = draw(k)
        sessions_dir = tmp_path / f"run{k:03d}"
        run = chaos_run(plan, sessions_dir, open_path)
        try:
            check(plan, run, sessions_dir)
        except AssertionError as exc:
            got = (f"{run['result'].status}: {run['result'].reason}" if "result" in run
                   else f"not started: {run['not_started']}")
            raise AssertionError(f"chaos run {k} {plan}: {got}: {exc}") from exc
        status = run["result"].status if "result" in run else "not started"
        statuses[status] = statuses.get(status, 0) + 1
        disk_full += isinstance(run["disk"], FullDisk) and run["disk"].refused > 0
        read_only += plan["read_only_folder"]
    print(f"chaos: {sum(statuses.values())} runs passed: {statuses}, {disk_full} with a full "
          f"disk, {read_only} with a read-only folder")
    if not os.environ.get("CHAOS_RUNS"):  # the mix is what the test is for
        assert set(statuses) == {"completed", "stopped", "aborted", "not started"}
        assert disk_full >= 10 and read_only >= 5
