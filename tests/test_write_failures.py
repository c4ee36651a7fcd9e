"""A disk that fills up, a session folder made read-only, a disk remounted read-only, mid-run
(virtual time): the tracks are stopped, the summary computed in memory is kept for printing, the
reason says what happened and what to do, the manifest is closed when the disk allows it, and
otherwise the real reason is kept (events.jsonl) for the recovery. (A vanished folder: see
test_session_survival.py.)"""

from __future__ import annotations

import errno
import functools
import json
import os
import stat

import pytest

from core.config import build_config
from core.session import recover_session
from core.session.reader import read_events, recompute_summary
from core.session.writer import SPACE_RESERVE, SessionWriter
from tests.faults import CallbackClock, FullDisk, RefusingDisk
from tests.simrun import simulated_run

AT_CYCLE = 150  # the disk fails about 15 s into the first of two laps (55 s each)


def run_with(tmp_path, disk, at_fault):
    """Two laps on the oval; `at_fault()` is called at cycle AT_CYCLE. The writer thread finds
    the error at its next write (a new file: the next manifest update, at the lap's end), and
    the loop stops at its next cycle after that."""
    cfg = build_config("nominal", overrides={"run": {"laps": 2, "excluded_laps": []}})
    writer_class = functools.partial(SessionWriter, disk=disk) if disk else SessionWriter
    runner, writer, sink = simulated_run(cfg, tmp_path, clock=CallbackClock(AT_CYCLE, at_fault),
                                         writer_class=writer_class)
    return runner.run(), writer, sink


def assert_stopped_in_time(result, writer, sink):
    assert result.status == "aborted", result.reason
    assert "the session files cannot be written" in result.reason
    assert sink.stopped  # the last command to the tracks was the stop
    assert result.laps_completed <= 1  # not both laps
    assert writer.summary["samples"] == result.cycles  # the run's own, from memory


def test_a_full_disk_stops_the_run_and_the_space_reserve_closes_the_session(tmp_path):
    disk = FullDisk(10 ** 9)

    def fill_up():
        disk.free_bytes = 2000

    result, writer, sink = run_with(tmp_path, disk, fill_up)
    assert_stopped_in_time(result, writer, sink)
    assert "No space left on device" in result.reason and "Free disk space" in result.reason
    m = json.loads((writer.path / "manifest.json").read_text())
    assert m["status"] == "aborted" and m["exit_reason"] == result.reason  # closed, real reason
    summary = json.loads((writer.path / "summary.json").read_text())
    assert summary["samples"] == m["samples_written"] < writer.summary["samples"] == m["run_samples"]
    assert summary["rms_mm"] == json.loads(json.dumps(recompute_summary(writer.path)))["rms_mm"]
    assert not (writer.path / SPACE_RESERVE).exists()


def test_without_the_space_reserve_a_full_disk_leaves_the_session_running(tmp_path, monkeypatch):
    """The reserve is what closes it: with none, the manifest stays "running" (this test fails
    if the reserve is not given up or not used)."""
    import core.session.writer as writer_mod

    monkeypatch.setattr(writer_mod, "SPACE_RESERVE_BYTES", 0)
    disk = FullDisk(10 ** 9)
    result, writer, sink = run_with(tmp_path, disk, lambda: setattr(disk, "free_bytes", 0))
    assert_stopped_in_time(result, writer, sink)
    assert "closing the session failed" in result.reason
    assert json.loads((writer.path / "manifest.json").read_text())["status"] == "running"


def _make_read_only(path):
    os.chmod(path, stat.S_IRUSR | stat.S_IXUSR)


@pytest.mark.parametrize("how", ["chmod", "injected"])
def test_a_read_only_session_folder_keeps_the_real_reason_for_the_recovery(tmp_path, how):
    """Its open files still take rows and the run_end event, but no file can be replaced: the
    manifest stays "running", and the recovery closes it with the run's own reason."""
    if how == "chmod" and os.geteuid() == 0:
        pytest.skip("root writes to a read-only folder: the injected variant covers it")
    disk = RefusingDisk(errno.EACCES, appends=True) if how == "injected" else None
    folder = []

    def read_only():
        if disk is not None:
            disk.refusing = True
        else:
            (path,) = tmp_path.iterdir()
            folder.append(path)
            _make_read_only(path)

    try:
        result, writer, sink = run_with(tmp_path, disk, read_only)
    finally:
        for path in folder:
            os.chmod(path, stat.S_IRWXU)
    assert_stopped_in_time(result, writer, sink)
    assert "Permission denied" in result.reason and "not writable" in result.reason
    assert "closing the session failed" in result.reason
    m = json.loads((writer.path / "manifest.json").read_text())
    assert m["status"] == "running"
    (run_end,) = [e for e in read_events(writer.path / "events.jsonl") if e["type"] == "run_end"]
    real = run_end["reason"]
    assert real.startswith("the session files cannot be written")
    if disk is not None:
        disk.refusing = False  # writable again, as when the operator fixed it
    assert (writer.path / SPACE_RESERVE).exists()  # the folder refused its removal too
    m = recover_session(writer.path)
    assert not (writer.path / SPACE_RESERVE).exists()
    assert m["status"] == "aborted" and m["exit_reason"].startswith(real)
    assert "could not be closed at the end" in m["exit_reason"]


def test_a_disk_remounted_read_only_stops_the_run_and_keeps_the_summary_in_memory(tmp_path):
    disk = RefusingDisk(errno.EROFS)
    result, writer, sink = run_with(tmp_path, disk, lambda: setattr(disk, "refusing", True))
    assert_stopped_in_time(result, writer, sink)
    assert "Read-only file system" in result.reason and "The disk is read-only" in result.reason
    assert "Free disk space" not in result.reason
    assert json.loads((writer.path / "manifest.json").read_text())["status"] == "running"
