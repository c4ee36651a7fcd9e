"""The drivers' and the engine's log records reach the record and the screen: a session's
events.jsonl (`log` events with their source), the TUI's status line, stderr in --batch; and
`--log-level` is checked like every other option."""

from __future__ import annotations

import contextlib
import io
import logging
import threading

from faults import CallbackClock
from test_interface_box import LAB, PTY_ACK_S
from waits import wait_until, wait_until_ui

from core.interfaces import VirtualClock
from core.session import SessionWriter, read_events
from core.session.log import LogTap, logging_shown
from core.session.writer import Disk
from dozer_tui.cli import main
from drivers.interface_box import InterfaceBox
from drivers.interface_box_emulator import serve_on_pty


def log_events(session_path) -> list[dict]:
    return [e for e in read_events(session_path / "events.jsonl") if e["type"] == "log"]


def test_the_box_drivers_watchdog_warning_lands_in_the_open_session(tmp_path):
    # the real driver against its emulator on a pty: the PC goes silent past the box's watchdog,
    # and the next acknowledgement's flag makes the driver's reader path log a warning
    emu, port = serve_on_pty(LAB, apply=lambda *a: None, watchdog_ms=100)
    clock = VirtualClock()
    clock.t_s = 12.5
    writer = SessionWriter(tmp_path, "watchdog", clock=clock.now)
    try:
        with InterfaceBox(port, LAB, watchdog_ms=100, ack_timeout_s=PTY_ACK_S) as box:
            box.send(0.0, 0.10, 0.10)
            assert wait_until(lambda: emu.at_standstill, timeout_s=2.0)
            box.send(0.3, 0.10, 0.10)
            assert box.watchdog_trips == 1
    finally:
        writer.close("stopped", "test")
        emu.close()
    [event] = [e for e in log_events(writer.path) if "watchdog" in e["message"]]
    assert event["source"] == "drivers.interface_box" and event["level"] == "warning"
    assert "stopped the tracks" in event["message"] and event["t_s"] == 12.5
    assert event["t_utc"].endswith("Z")


def test_a_driver_warning_during_a_run_is_a_log_event_at_the_runs_time(tmp_path):
    from core.config import build_config
    from core.trajectory import load_trajectory
    from dozer_tui.assembly import prepare_run
    from dozer_tui.options import Setup

    def warn() -> None:
        logging.getLogger("drivers.sps930").warning("SPS930: unreadable time %r; using arrival "
                                                    "time", "12:6x")
        logging.getLogger("drivers.sps930").info("chatter a session does not keep")

    def from_a_reader_thread() -> None:
        reader = threading.Thread(target=warn)
        reader.start()
        reader.join()

    cfg = build_config("nominal", overrides={"run": {"laps": 1, "seed": 1}})
    setup = Setup(cfg=cfg, trajectory=load_trajectory("oval"), sessions_dir=tmp_path)
    clock = CallbackClock(30, from_a_reader_thread)  # at the loop's 30th sleep
    runner, writer, inst = prepare_run(setup, clock)
    try:
        assert runner.run().status == "completed"
    finally:
        inst.close()
    logging.getLogger("drivers.sps930").warning("after the session: in no session")
    events = read_events(writer.path / "events.jsonl")
    kinds = [e["type"] for e in events]
    [log] = [e for e in events if e["type"] == "log"]
    assert kinds.index("run_start") < kinds.index("log") < kinds.index("run_end")
    assert log["source"] == "drivers.sps930" and log["level"] == "warning"
    assert log["message"] == "SPS930: unreadable time '12:6x'; using arrival time"
    end = events[kinds.index("run_end")]["t_s"]
    assert 0.5 < log["t_s"] < end  # the control clock's time when it was logged


class StalledDisk(Disk):
    """A disk whose appends, once `stall` is set, wait until `release` is (a writer thread
    stuck in the kernel)."""

    def __init__(self) -> None:
        self.stall = threading.Event()
        self.release = threading.Event()
        self.stalled = threading.Event()  # a write is waiting

    def open_append(self, path):
        file, disk = super().open_append(path), self

        class Stalled:
            def __getattr__(self, name):
                return getattr(file, name)

            def write(self, text):
                if disk.stall.is_set():
                    disk.stalled.set()
                    disk.release.wait()
                return file.write(text)

        return Stalled()


def test_records_from_many_threads_all_land_and_logging_never_waits_for_the_disk(tmp_path):
    disk = StalledDisk()
    writer = SessionWriter(tmp_path, "threads", disk=disk)  # its headers written
    disk.stall.set()
    log = logging.getLogger("drivers.test_threads")

    def reader(k: int) -> None:
        for i in range(50):
            log.warning("reader %d line %d", k, i)
        log.error("reader %d gave up", k)

    threads = [threading.Thread(target=reader, args=(k,)) for k in range(4)]
    try:
        for t in threads:
            t.start()
        # the writer thread sits in a write that only `release` ends: a logging call that
        # waited for the disk would never return before it
        assert wait_until(lambda: disk.stalled.is_set() and not any(t.is_alive() for t in threads),
                          timeout_s=20.0)
    finally:
        disk.release.set()
    writer.close("completed", "test")
    events = log_events(writer.path)
    assert len(events) == 4 * 51
    assert sum(e["level"] == "error" for e in events) == 4
    assert {e["source"] for e in events} == {"drivers.test_threads"}


def test_only_the_projects_loggers_and_only_warnings_and_up_are_recorded(tmp_path):
    writer = SessionWriter(tmp_path, "levels")
    logging.getLogger("core.runner").debug("not recorded")
    logging.getLogger("core.runner").warning("recorded: core")
    logging.getLogger("urllib3").warning("not ours")
    logging.getLogger("drivers.geocom.driver").error("recorded: drivers")
    writer.close("completed", "test")
    assert [(e["source"], e["message"], e["t_s"]) for e in log_events(writer.path)] == [
        ("core.runner", "recorded: core", None), ("drivers.geocom.driver", "recorded: drivers", None)]


def test_log_level_shows_lines_on_stderr_and_the_session_keeps_its_warnings(tmp_path):
    log = logging.getLogger("drivers.geocom.driver")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        with logging_shown(logging.ERROR):
            entries = []
            tap = LogTap(entries.append)  # what a session takes
            log.warning("the station answered late")
            log.error("the station is gone")
            tap.close()
    assert err.getvalue() == "drivers.geocom.driver: error: the station is gone\n"
    assert [e.level for e in entries] == ["warning", "error"]
    with contextlib.redirect_stderr(err := io.StringIO()), logging_shown(logging.DEBUG):
        log.debug("GeoCOM %s", "%R1Q,5004:")
    assert err.getvalue() == "drivers.geocom.driver: debug: GeoCOM %R1Q,5004:\n"
    assert logging.getLogger("drivers").level == logging.NOTSET  # as it was


def test_a_bad_log_level_is_one_line_and_exit_2(tmp_path):
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        status = main(["--log-level", "loud", "--batch", "--sessions-dir", str(tmp_path)])
    assert status == 2
    assert err.getvalue().splitlines() == [
        "dozer-tui: error: --log-level 'loud': choose one of debug, info, warning, error"]
    assert not any(tmp_path.iterdir())  # nothing ran


def test_log_level_is_accepted_in_any_case_by_batch(tmp_path):
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        status = main(["--log-level", "INFO", "--batch", "--laps", "1", "--sessions-dir",
                       str(tmp_path)])
    assert status == 0 and "session: " in out.getvalue()


async def test_the_tui_status_line_shows_the_newest_driver_warning(tmp_path):
    from dozer_tui.options import RunOptions
    from dozer_tui.tui.app import DozerApp

    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(100, 30)) as pilot:
        def status_line() -> str:
            return str(app.screen.query_one("#status-bar").render())

        await wait_until_ui(pilot, lambda: app.screen.query("#status-bar"))
        reader = threading.Thread(target=logging.getLogger("drivers.interface_box").warning,
                                  args=("interface box on /dev/ttyUSB1: its watchdog stopped "
                                        "the tracks since the previous command",))
        reader.start()
        reader.join()
        await wait_until_ui(pilot, lambda: "watchdog stopped the tracks" in app.status_text)
        # the line is longer than the bar: its start and its end stay, the log (F8) has it whole
        await wait_until_ui(pilot, lambda: status_line().startswith(
            "drivers.interface_box: warning: interface box on"))
        assert status_line().rstrip().endswith("since the previous command")
        assert app.status_severity == "warning"
    logging.getLogger("drivers.interface_box").warning("the app has ended: no tap left")
    assert "no tap left" not in app.status_text
