"""One pilot test per screen of the TUI, at 80x24 (the smallest supported terminal) and bigger."""

from __future__ import annotations

from pathlib import Path

from waits import wait_until_ui as wait_until  # noqa: E402

from dozer_tui.options import RunOptions
from dozer_tui.tui.app import DozerApp
from dozer_tui.tui.widgets.histogram import HistogramView
from dozer_tui.tui.widgets.plot import PlotView


def static_text(app, selector: str) -> str:
    return str(app.screen.query_one(selector).render())


async def test_connect_screen(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_until(pilot, lambda: type(app.screen).__name__ == "ConnectScreen")
        assert app.screen.query_one("#sim-box").display
        assert not app.screen.query_one("#real-box").display
        await pilot.press("t")  # simulator: the test only confirms the choices
        assert "simulator ready" in static_text(app, "#result")
        # switch to GeoCOM with the keyboard: the port fields appear
        app.screen.query_one("#source").focus()
        await pilot.press("down", "enter")
        await wait_until(pilot, lambda: app.options.source == "geocom")
        assert app.screen.query_one("#real-box").display
        app.screen.query_one("#ts-url").focus()
        await pilot.press(*"/dev/does-not-exist")
        await wait_until(pilot, lambda: app.options.ts_port == "/dev/does-not-exist")
        app.screen.query_one("#source").focus()
        await pilot.press("t")
        await wait_until(pilot, lambda: "NOT OK" in static_text(app, "#result"), timeout=10)
        assert "check:" in static_text(app, "#result")


async def test_trajectory_screen(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(100, 30)) as pilot:
        await pilot.press("f4")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "TrajectoryScreen")
        info = lambda: static_text(app, "#info")  # noqa: E731
        await wait_until(pilot, lambda: "length" in info())
        assert "oval" in info() and "min radius 0.75 m" in info()
        assert app.screen.query_one("#segments").row_count >= 4
        await wait_until(pilot, lambda: app.screen.query_one("#preview", PlotView).builds >= 1)
        # choose the figure eight, then a file that does not exist
        app.screen.query_one("#shape").value = "eight"
        await wait_until(pilot, lambda: app.options.trajectory == "eight")
        await wait_until(pilot, lambda: "eight" in info())
        app.screen.query_one("#path").focus()
        await pilot.press(*"nope.csv", "enter")
        await wait_until(pilot, lambda: "cannot load" in info())
        assert app.options.trajectory == "eight"  # the bad file did not replace the choice
        app.screen.query_one("#laps").value = "2"
        await wait_until(pilot, lambda: app.options.laps == 2)


async def test_calibration_screen(tmp_path):
    from core.calibration import Calibration, CurvePoint, SpeedCurve, save_to_library

    curve = SpeedCurve(0.1, tuple(CurvePoint(k, p, 0.01, 2, 0.0)
                                  for k, p in ((-1.0, 60.0), (0.0, 100.0), (1.2, 150.0))))
    cal = Calibration("lab2", "2026-01-01T00:00:00Z", {}, {"track_gauge_m": 0.16}, (0.1,), (),
                      (curve,))
    save_to_library(cal, tmp_path)
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f3")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "CalibrationScreen")
        assert "repeats" in static_text(app, "#plan")
        assert not app.screen.query_one("#run").disabled  # the simulator can always drive
        lib = app.screen.query_one("#library")
        assert lib.option_count == 2
        lib.focus()
        await pilot.press("down", "down")  # none -> lab2
        await wait_until(pilot, lambda: app.screen.selected is not None)
        await wait_until(pilot, lambda: app.screen.query_one("#plot", PlotView).builds >= 1)
        await pilot.press("a")
        used = app.options.calibration  # read back from the library file
        assert used is not cal and used.name == "lab2"
        assert used.curves[0].kappas.tolist() == [-1.0, 0.0, 1.2]
        assert used.curves[0].ps.tolist() == [60.0, 100.0, 150.0]
        assert app.options.calibration_ref.endswith("lab2.json")


def _fake_session(tmp_path: Path, label: str, status: str = "completed", rms_scale: float = 1.0):
    import numpy as np

    from core.session import SessionWriter

    w = SessionWriter(tmp_path, label, {"trajectory": {"name": "oval"}, "precontrol": True,
                                        "filter": True, "excluded_laps": [1]})
    rng = np.random.default_rng(3)
    t = 0.0
    for lap in (1, 2, 3):
        for seg in ("straight", "clothoid", "circle"):
            for _ in range(20):
                t += 0.1
                w.sample({"t_s": t, "lap": lap, "segment": seg,
                          "lat_dev_mm": float(rng.normal(0, rms_scale * lap)),
                          "true_lat_dev_mm": float(rng.normal(0, rms_scale))})
        w.lap_end(lap, t)
    if status == "running":
        return w
    w.close(status, "test")
    return w


async def test_summary_screen(tmp_path):
    w = _fake_session(tmp_path, "one")
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        app.show_summary(Path(w.path))
        await wait_until(pilot, lambda: getattr(app.screen, "summary", None) is not None)
        text = static_text(app, "#measured")
        assert "Lap 2" in text and "Lap 3" in text and "Lap 1" not in text and "All Laps" in text
        assert "True RMS" in static_text(app, "#true")
        hist = app.screen.query_one("#hist", HistogramView)
        await wait_until(pilot, lambda: len(hist.values) == 120)  # laps 2 and 3
        await pilot.press("e")  # lap 1 back in
        assert "Lap 1" in static_text(app, "#measured")
        assert app.screen.summary["excluded_laps"] == [] and len(hist.values) == 180
        await pilot.press("e")
        assert "Lap 1" not in static_text(app, "#measured")


async def test_sessions_screen(tmp_path):
    a = _fake_session(tmp_path, "first")
    b = _fake_session(tmp_path, "second", rms_scale=2.0)
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(120, 30)) as pilot:
        await pilot.press("f7")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "SessionsScreen")
        table = app.screen.query_one("DataTable")
        assert table.row_count == 2
        # export the highlighted session
        await pilot.press("x")
        await wait_until(pilot, lambda: any(p.suffix == ".zip" for p in tmp_path.iterdir()))
        # mark both and compare (Table 3)
        await pilot.press("space", "down", "space", "c")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "SummaryScreen")
        await wait_until(pilot, lambda: "Table 3" in static_text(app, "#compare"))
        text = static_text(app, "#compare")
        assert text.count("oval") >= 2
        # back, open one with enter
        await pilot.press("f7")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "SessionsScreen")
        await pilot.press("enter")
        await wait_until(pilot, lambda: getattr(app.screen, "summary", None) is not None)
        assert app.summary_path in (Path(a.path), Path(b.path))


async def test_sessions_recover(tmp_path):
    import json

    w = _fake_session(tmp_path, "dead")
    # make it look like a session of a process that died
    m = json.loads((Path(w.path) / "manifest.json").read_text())
    m.update(status="running", process={"pid": 999999999, "host": m.get("process", {}).get("host")
                                        or __import__("socket").gethostname()})
    (Path(w.path) / "manifest.json").write_text(json.dumps(m))
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(100, 24)) as pilot:
        await pilot.press("f7")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "SessionsScreen")
        await pilot.press("r")
        await wait_until(pilot, lambda: json.loads((Path(w.path) / "manifest.json").read_text())
                         ["status"] == "crashed")


async def test_live_screen_idle_and_help(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f5")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "LiveScreen")
        assert "press s to start" in static_text(app, "#numbers")
        await pilot.press("ctrl+e")  # e-stop with nothing running: a warning, no crash
        await pilot.press("f1")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "HelpScreen")
        await pilot.press("escape")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "LiveScreen")
        await pilot.press("q")
        await wait_until(pilot, lambda: not app.is_running)


async def test_connect_screen_tests_emulated_instruments(tmp_path, monkeypatch):
    """Real drivers against the wire-protocol emulators on pseudo-terminals, via the Connect test."""
    from dozer_tui.tui.screens.connect import ConnectScreen
    from drivers.geocom_emulator import serve_on_pty as geocom_on_pty
    from drivers.geocom_emulator import static_point
    from drivers.interface_box_emulator import serve_on_pty as box_on_pty

    monkeypatch.setattr(ConnectScreen, "LISTEN_S", 0.5)
    ts_emu, ts_path = geocom_on_pty(prism_at=static_point())
    box_emu, box_path = box_on_pty()
    try:
        app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
        async with app.run_test(size=(80, 24)) as pilot:
            await wait_until(pilot, lambda: type(app.screen).__name__ == "ConnectScreen")
            app.screen.query_one("#src-geocom").value = True
            await wait_until(pilot, lambda: app.options.source == "geocom")
            app.screen.query_one("#ts-url").value = ts_path
            app.screen.query_one("#box-url").value = box_path
            await wait_until(pilot, lambda: app.options.box_port == box_path)
            app.screen.query_one("#source").focus()
            await pilot.press("t")
            await wait_until(pilot, lambda: "OK" in static_text(app, "#result")
                             and "testing" not in static_text(app, "#result"), timeout=15)
            text = static_text(app, "#result")
            assert text.startswith("OK"), text
            assert "TCRP1201" in text and "firmware" in text and "lock: locked" in text
            assert "DOZER-RCBOX" in text
    finally:
        ts_emu.close()
        box_emu.close()


async def test_a_run_ending_while_quitting_does_not_switch_screens(tmp_path):
    from dozer_tui.tui.messages import RunFinished

    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_until(pilot, lambda: type(app.screen).__name__ == "ConnectScreen")
        exits = []
        app.exit = lambda *a, **k: exits.append(a)  # hold the app open to deliver the late message
        await app.action_quit()
        assert exits
        await app.on_run_finished(RunFinished("completed", "4 laps driven", tmp_path, 4))
        await pilot.pause()
        assert app.summary_path is None and type(app.screen).__name__ == "ConnectScreen"
