"""A serial port that vanishes and comes back: the backoff and its state text, `instrument track`
streaming on after a reconnect, a run aborted with what happened (tracks stopped, or the box's
watchdog named when they could not be), a new run without restarting, and the Connect screen
waiting for the port.

The ports are real pseudo-terminals behind a symlink, as /dev/ttyUSB0 is behind udev: a port
vanishes when its pty master is closed and the symlink removed, and comes back as a new pty
behind the same symlink. The backoff's waits are the test's own (no time passes in them).
"""

import argparse
import os
import threading

import pytest
from waits import wait_until, wait_until_ui

from core.config import build_config
from core.interfaces import InstrumentError, RealClock
from core.plant import Plant
from core.session import load_session
from core.trajectory import load_trajectory
from dozer_tui.assembly import prepare_run
from dozer_tui.commands import instrument
from dozer_tui.options import Setup
from drivers.geocom_emulator import EmulatorConfig, serve_on_pty
from drivers.lab_emulator import EmulatedLab
from drivers.prism_paths import static_point
from drivers.reconnect import Backoff, ReconnectCancelled, retry_with_backoff
from drivers.serial_lines import open_serial

BAUD = 115200
FAST = EmulatorConfig(t_proc_s=0.001, t_proc_meas_s=0.002, t_fa_s=0.02, t_search_min_s=0.02,
                      t_search_per_rad_s=0.02, t_inc_s=0.02, t_single_s=0.03, t_edm_s=0.05,
                      t_pred_s=0.15, t_stale_s=0.5)


def plug(link, slave_path: str) -> None:
    """Point the symlink `link` at a pty slave (a new one after a replug)."""
    tmp = f"{link}.new"
    os.symlink(slave_path, tmp)
    os.replace(tmp, link)


def unplug(emulator, link) -> None:
    emulator_vanish = getattr(emulator, "unplug", None) or emulator.vanish
    emulator_vanish()
    os.unlink(link)


class FakeWaits:
    """The backoff's waits: recorded, no time passing; `on_wait(k)` runs at the k-th (1-based)."""

    def __init__(self, on_wait=None) -> None:
        self.delays: list[float] = []
        self.on_wait = on_wait or (lambda k: None)

    def __call__(self, delay_s: float) -> bool:
        self.delays.append(delay_s)
        self.on_wait(len(self.delays))
        return False


# ---- the backoff --------------------------------------------------------------------------------


def test_backoff_doubles_up_to_its_maximum_and_is_bounded():
    b = Backoff()
    assert [b.delay_s(k) for k in range(1, b.attempts + 1)] == [0.5, 1, 2, 4, 8, 8, 8, 8]
    assert b.total_s() == 39.5


@pytest.fixture
def pty_link(tmp_path):
    """A box emulator on a pty behind tmp/ttyUSB0 that this process has opened once."""
    from drivers.interface_box_emulator import serve_on_pty as serve_box

    emu, slave = serve_box()
    link = tmp_path / "ttyUSB0"
    plug(link, slave)
    open_serial(str(link), BAUD, 0.01, "interface box").close()
    yield emu, str(link)
    emu.close()


def test_retry_says_the_port_is_gone_and_connects_when_it_is_back(pty_link):
    emu, link = pty_link
    unplug(emu, link)
    states: list[str] = []
    waits = FakeWaits(lambda k: plug(link, emu.replug()) if k == 3 else None)
    got = retry_with_backoff(lambda: open_serial(link, BAUD, 0.01, "interface box"),
                             ports=[link], backoff=Backoff(attempts=5), wait=waits,
                             report=states.append, problem="interface box port failed on read")
    got.close()
    assert states == [f"port {link} gone; retrying in {d} s (attempt {k} of 5)"
                      for k, d in ((1, "0.5"), (2, "1"), (3, "2"))]
    assert waits.delays == [0.5, 1.0, 2.0]


def test_retry_gives_up_after_its_attempts_and_says_so(pty_link, tmp_path):
    emu, link = pty_link
    unplug(emu, link)
    never = str(tmp_path / "ttyACM9")  # never opened: "not found", not "gone"
    states: list[str] = []
    with pytest.raises(InstrumentError) as info:
        retry_with_backoff(lambda: None, ports=[never], backoff=Backoff(attempts=2),
                           wait=FakeWaits(), report=states.append, problem="")
    assert str(info.value) == f"port {never} not found; gave up after 2 attempts over 1.5 s"
    assert states[-1] == f"port {never} not found; retrying in 1 s (attempt 2 of 2)"
    with pytest.raises(ReconnectCancelled):
        retry_with_backoff(lambda: None, ports=[link], backoff=Backoff(), wait=lambda s: True,
                           report=states.append, problem="")


def test_retry_reports_the_error_of_a_try_that_failed(tmp_path):
    states: list[str] = []
    tries = iter([InstrumentError("total station on X: no reply"), None])

    def connect():
        exc = next(tries)
        if exc is not None:
            raise exc
        return "connected"

    assert retry_with_backoff(connect, ports=["socket://localhost:1"], backoff=Backoff(),
                              wait=FakeWaits(), report=states.append,
                              problem="port failed") == "connected"
    assert states == ["port failed; retrying in 0.5 s (attempt 1 of 8)",
                      "total station on X: no reply; retrying in 1 s (attempt 2 of 8)"]


# ---- instrument track ---------------------------------------------------------------------------


def track_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    instrument.register(parser.add_subparsers())
    return parser


def test_reconnect_attempts_out_of_range_is_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        track_parser().parse_args(["instrument", "track", "--port", "x",
                                   "--reconnect-attempts", "101"])
    err = capsys.readouterr().err
    assert info.value.code == 2
    assert "--reconnect-attempts" in err and "101 is out of range" in err and "[0, 100]" in err


def test_instrument_track_streams_on_after_the_port_came_back(tmp_path, capsys):
    emu, slave = serve_on_pty("tcrp1201", BAUD, prism_at=static_point(), config=FAST)
    link = str(tmp_path / "ttyUSB0")
    plug(link, slave)
    out = tmp_path / "positions.csv"
    args = track_parser().parse_args(["instrument", "track", "--port", link, "--baud", str(BAUD),
                              "--seconds", "1.5", "--csv", str(out)])
    waits = FakeWaits(lambda k: plug(link, emu.replug()) if k == 2 else None)
    result: dict = {}

    def run() -> None:
        try:
            result["rc"] = instrument.track(args, wait=waits)
        except Exception as exc:  # noqa: BLE001 - the assertion below shows it
            result["exc"] = exc

    th = threading.Thread(target=run, daemon=True)
    try:
        th.start()
        assert wait_until(lambda: out.exists() and len(out.read_text().splitlines()) > 5, 10.0)
        rows_before = len(out.read_text().splitlines()) - 1
        unplug(emu, link)
        th.join(20.0)
    finally:
        emu.close()
    assert not th.is_alive() and result.get("rc") == 0, result
    err = capsys.readouterr().err
    assert f"total-station port {link} gone (failed on" in err
    assert f"port {link} gone; retrying in 0.5 s (attempt 1 of 8)" in err
    assert f"port {link} gone; retrying in 1 s (attempt 2 of 8)" in err
    assert f"reconnected on {link}" in err and ", 1 reconnects" in err
    assert err.count("acquiring the prism") == 2
    assert waits.delays == [0.5, 1.0]
    rows = out.read_text().splitlines()
    assert len(rows) - 1 > rows_before + 5  # it streamed on after the reconnect


# ---- a run: aborted with what happened, and a new one without restarting ------------------------


@pytest.fixture
def linked_lab(tmp_path):
    cfg = build_config("nominal", overrides={"run": {"laps": 4, "seed": 3}})
    traj = load_trajectory("oval")
    e, n, heading = traj.start_pose()
    lab = EmulatedLab(cfg, Plant.start_pose_for_prism(e, n, heading, cfg.plant.prism_offset_m),
                      baud=BAUD)
    ts_link, box_link = str(tmp_path / "ttyUSB0"), str(tmp_path / "ttyACM0")
    plug(ts_link, lab.geocom_port)
    plug(box_link, lab.box_port)
    setup = Setup(cfg=cfg, trajectory=traj, sessions_dir=tmp_path / "sessions",
                  total_station=f"geocom:{ts_link}", box_port=box_link, baud=BAUD)
    yield lab, setup, ts_link, box_link
    lab.close()


def drive_until(setup: Setup, station_m: float, then) -> object:
    """A run through the real drivers; `then(runner)` once it has driven `station_m`; returns
    the session when the run has ended."""
    runner, writer, inst = prepare_run(setup, RealClock())
    runner.start_thread()
    try:
        assert wait_until(lambda: runner.snapshot().station_m >= station_m, 30.0)
        then(runner)
        assert runner.wait(20)
    finally:
        inst.close()
    return load_session(writer.path)


def test_a_vanished_box_port_aborts_the_run_and_its_watchdog_stops_the_tracks(linked_lab):
    lab, setup, _, box_link = linked_lab
    session = drive_until(setup, 0.15, lambda runner: unplug(lab.box, box_link))
    reason = session.manifest["exit_reason"]
    assert session.status == "aborted"
    assert reason.startswith(f"interface box port {box_link} gone (failed on"), reason
    assert "the tracks could not be commanded to stop" in reason
    assert "the box's watchdog stops them within 300 ms of silence" in reason
    assert "tracks stopped" not in reason and "prism" not in reason
    # the box, without its host, stops the tracks itself
    assert wait_until(lambda: lab.box.at_standstill, 3.0) and lab.box.watchdog_trips >= 1


def test_a_vanished_station_port_aborts_the_run_and_a_new_run_needs_no_restart(linked_lab):
    lab, setup, ts_link, _ = linked_lab
    session = drive_until(setup, 0.15, lambda runner: unplug(lab.geocom, ts_link))
    reason = session.manifest["exit_reason"]
    assert session.status == "aborted"
    assert reason.startswith(f"total-station port {ts_link} gone (failed on"), reason
    assert reason.endswith("; tracks stopped") and "lost the prism" not in reason
    assert lab.box.at_standstill and lab.box.watchdog_trips == 0  # commanded, not the watchdog
    plug(ts_link, lab.geocom.replug())  # the adapter plugged in again: the same program runs on
    again = drive_until(setup, session.samples["station_m"].max() + 0.05,
                        lambda runner: runner.request_stop("test: enough driving"))
    assert again.status == "stopped" and again.manifest["exit_reason"] == "test: enough driving"


# ---- the Connect screen -------------------------------------------------------------------------


async def test_connect_screen_waits_for_a_gone_port_and_shows_it(linked_lab, monkeypatch):
    from dozer_tui.options import RunOptions
    from dozer_tui.tui.app import DozerApp
    from dozer_tui.tui.screens.connect import ConnectScreen

    lab, setup, ts_link, box_link = linked_lab
    monkeypatch.setattr(ConnectScreen, "LISTEN_S", 0.3)
    waits: list[float] = []
    release = threading.Event()

    def wait_retry(screen, delay_s, cancel):
        waits.append(delay_s)
        release.wait(10.0)
        release.clear()
        return cancel.is_set()

    monkeypatch.setattr(ConnectScreen, "wait_retry", wait_retry)
    options = RunOptions(source="geocom", ts_port=ts_link, box_port=box_link, baud=BAUD,
                         sessions_dir=setup.sessions_dir)
    app = DozerApp(options, install_signals=False)
    async with app.run_test(size=(100, 40)) as pilot:
        screen = app.screen
        assert isinstance(screen, ConnectScreen)

        def result() -> str:
            return str(screen.query_one("#result").render())

        await pilot.press("t")
        await wait_until_ui(pilot, lambda: result().startswith("OK"), 20.0)
        unplug(lab.geocom, ts_link)
        await pilot.press("t")
        await wait_until_ui(pilot, lambda: "WAITING" in result(), 10.0)
        assert f"port {ts_link} gone; retrying in 0.5 s (attempt 1 of 8)" in result()
        release.set()  # the port still gone at the first try: the second wait shows
        await wait_until_ui(pilot, lambda: "(attempt 2 of 8)" in result(), 10.0)
        assert f"port {ts_link} gone; retrying in 1 s (attempt 2 of 8)" in result()
        plug(ts_link, lab.geocom.replug())
        release.set()
        await wait_until_ui(pilot, lambda: result().startswith(("OK", "NOT OK")), 20.0)
        assert result().startswith("OK"), result()
        assert waits == [0.5, 1.0]


# ---- the SPS930 stream --------------------------------------------------------------------------


def test_the_sps930_stream_reconnects_by_itself_with_the_geocom_backoff(tmp_path):
    """Its port pulled: poll raises PortLost (a run stops on it, as on GeoCOM's), the stream
    tries the port again with the backoff, and a caller that goes on polling gets records."""
    from drivers.prism_paths import circle_path
    from drivers.serial_lines import PortLost
    from drivers.sps930 import Sps930Settings, Sps930Stream
    from drivers.sps930_emulator import serve_on_pty as serve_sps930

    assert Sps930Stream("unused").backoff == Backoff()  # GeoCOM's: instrument track's default
    emu, slave = serve_sps930(circle_path(0.0, 0.0, 1.0, 0.1), Sps930Settings(), rate_hz=20.0)
    link = tmp_path / "ttyUSB0"
    plug(link, slave)
    src = Sps930Stream(str(link), Sps930Settings(), backoff=Backoff(first_s=0.05, max_s=0.2))
    got: list = []

    def poll() -> bool:
        try:
            got.extend(src.poll(0.0))
        except PortLost as exc:
            got.append(exc)
        return False

    try:
        src.start(0.0)
        assert wait_until(lambda: poll() or src.records >= 2)
        unplug(emu, link)
        assert wait_until(lambda: poll() or "retrying in" in src.state, timeout_s=5.0)
        assert wait_until(lambda: poll() or any(isinstance(x, PortLost) for x in got))
        lost = next(x for x in got if isinstance(x, PortLost))
        assert str(link) in str(lost)
        before = src.records
        plug(link, emu.replug())
        assert wait_until(lambda: poll() or src.records > before + 2, timeout_s=10.0)
        assert src.reconnects == 1 and src.state == f"reconnected on {link}"
        assert src.poll(0.0) is not None  # no error once reconnected
    finally:
        src.stop()
        emu.close()
