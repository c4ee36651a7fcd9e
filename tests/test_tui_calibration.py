"""The Calibration screen drives a short calibration on the simulator: progress, the fitted drives,
accept / save, the reposition dialog and abort. Plans are cut down to two drives to stay fast."""

from __future__ import annotations

import time

from textual.widgets import DataTable, ProgressBar
from waits import wait_until_ui as wait_until

from dozer_tui.options import RunOptions, setup_for_screens
from dozer_tui.tui.app import DozerApp
from dozer_tui.tui.messages import CalibrationFinished, CalibrationProgress
from dozer_tui.tui.screens.calibration import RepositionDialog
from dozer_tui.tui.screens.calibration.plan import FIT_COLUMNS
from dozer_tui.tui.screens.calibration.plots import floor_extent
from dozer_tui.tui.widgets.plot import PlotView


async def open_calibration(app, pilot, speeds="10", ps="70, 130", repeats="1", extend=False,
                           ask=False):
    await pilot.press("f3")
    await wait_until(pilot, lambda: type(app.screen).__name__ == "CalibrationScreen")
    screen = app.screen
    screen.query_one("#speeds").value = speeds
    screen.query_one("#ps").value = ps
    screen.query_one("#repeats").value = repeats
    screen.query_one("#extend").value = extend
    screen.query_one("#ask").value = ask
    await pilot.pause()
    return screen


async def test_short_calibration_run_accept_and_use_for_laps(tmp_path):
    messages = []
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24), message_hook=messages.append) as pilot:
        screen = await open_calibration(app, pilot)
        plan = str(screen.query_one("#plan").render())
        assert "speeds 10 cm/s, 1 repeat\n" in plan and "p 70, 130\n" in plan
        # the planned length is the upper bound for 3 % track-speed noise; stop_at_target ends
        # each drive once its standard error is reached (here after its two circles, ~4 min)
        assert "2 drives, about 4 min of driving (at most 28 min)" in plan
        assert "floor E -4.5..7.5 m, N -2..3 m" in plan  # the lab floor
        t0 = time.monotonic()
        await pilot.press("r")
        await wait_until(pilot, lambda: not screen.running, timeout=20)
        wall_s = time.monotonic() - t0
        assert screen.result is not None, screen.last_error
        assert screen.query_one("#drive-bar", ProgressBar).percentage == 1.0
        assert screen.query_one("#total-bar", ProgressBar).percentage == 1.0
        fits = screen.query_one("#fits", DataTable)
        assert fits.row_count == 2
        assert [fits.get_row_at(i)[0] for i in range(2)] == ["70", "130"]
        kind = FIT_COLUMNS.index("kind")
        assert all(fits.get_row_at(i)[kind] == "circle" for i in range(2))
        # at 80x24 the fit's columns up to the radius are whole in the table's width
        radius = FIT_COLUMNS.index("R m")
        widths = [c.get_render_width(fits) for c in fits.columns.values()]
        assert sum(widths[:radius + 1]) <= screen.query_one("#views").content_region.width
        # the drive plot spans the floor (and a margin), not the data
        assert screen.query_one("#live", PlotView)._extent == floor_extent(
            screen._cfg.lab)
        # a message is seen by the hook at the screen and again where it bubbles to the app
        progress = list({id(m): m for m in messages
                         if isinstance(m, CalibrationProgress)}.values())
        fitted = [m for m in progress if "result" in m.info]
        assert len(fitted) == 2
        # throttled to ~5 a second, plus each drive's last positions just before its fit
        assert len(progress) - len(fitted) <= 5 * wall_s + 2 + len(fitted)
        assert len(screen.live_xy) > 50  # the last drive's prism positions, drawn live
        assert any(isinstance(m, CalibrationFinished) for m in messages)
        assert app.calibration_job.rig.sink.stopped
        await wait_until(pilot, lambda: screen.query_one("#plot", PlotView).builds >= 1)
        report = str(screen.query_one("#report").render())
        assert "speed 0.100 m/s" in report
        assert "\n  kind: simulated-total-station\n" in report  # one item a line, not cut
        name = screen.query_one("#name")
        assert name.value.startswith("sim-nominal-")
        assert name.content_region.width > len(name.value)  # the whole name shows at 80x24
        screen.query_one("#name").value = "lab-short"
        await pilot.press("s")
        lib = tmp_path / "calibrations"
        await wait_until(pilot, lambda: app.options.calibration is not None, timeout=15)
        assert (lib / "lab-short.json").is_file() and (lib / "lab-short.png").is_file()
        # the confirmation, in the status bar (not a toast over the plots)
        assert app.status_text.startswith("saved as lab-short, the next lap session uses it")
        assert app.status_text.endswith(f"in {lib}")
        assert not app._notifications
        await wait_until(pilot, lambda: "saved as lab-short" in str(
            screen.query_one("#status-bar").render()))
        assert app.options.calibration.name == "lab-short"
        assert app.options.calibration_ref == str(lib / "lab-short.json")
        setup = setup_for_screens(app.options)  # what the next lap session gets
        assert setup.calibration is app.options.calibration
        assert setup.calibration_ref.endswith("lab-short.json")
        assert screen.result is None and screen.query_one("#save").disabled
        assert "lab-short" in [str(o.prompt) for o in screen.query_one("#library").options]


async def test_bad_plan_is_refused_then_a_result_discarded(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        screen = await open_calibration(app, pilot, speeds="fast", ps="70")
        assert "speeds" in str(screen.query_one("#plan-error").render())
        await pilot.press("r")
        assert not screen.running
        screen.query_one("#speeds").value = "10"
        await pilot.pause()
        assert "two other than 100" in str(screen.query_one("#plan-error").render())
        screen.query_one("#ps").value = "70, 130"
        await pilot.pause()
        assert str(screen.query_one("#plan-error").render()) == ""
        await pilot.press("r")
        await wait_until(pilot, lambda: not screen.running, timeout=20)
        assert screen.result is not None, screen.last_error
        await pilot.press("d")
        assert screen.result is None and app.options.calibration is None
        assert screen.query_one("#save").disabled
        assert not (tmp_path / "calibrations").exists()
        # real instruments without ports: refused with what to do, nothing is left running
        app.options.source = "geocom"
        await pilot.press("r")
        await wait_until(pilot, lambda: not screen.running, timeout=10)
        assert "cannot open the instruments" in screen.last_error
        assert "Connect screen" in screen.last_error


async def test_reposition_dialog_enter_continues_escape_aborts(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        screen = await open_calibration(app, pilot, ask=True)
        await pilot.press("r")
        await wait_until(pilot, lambda: isinstance(app.screen, RepositionDialog), timeout=10)
        first = app.screen
        assert first.request.drive == 1 and first.request.drives == 2
        text = str(first.query_one("#box").render())
        assert "E = 1.50 m" in text and "Enter" in text and "Esc" in text
        await pilot.press("enter")  # the dozer is in place: drive 1 runs
        await wait_until(pilot, lambda: isinstance(app.screen, RepositionDialog)
                         and app.screen is not first, timeout=15)
        assert app.screen.request.drive == 2
        assert screen.query_one("#fits", DataTable).row_count == 1
        await pilot.press("escape")  # abort instead of drive 2
        await wait_until(pilot, lambda: not screen.running, timeout=10)
        assert screen.result is None
        assert "aborted before drive 2 of 2" in screen.last_error
        assert "tracks stopped" in screen.last_error
        assert "aborted" in str(screen.query_one("#status").render())
        assert app.calibration_job.rig.sink.stopped
        assert not isinstance(app.screen, RepositionDialog)


async def test_abort_during_a_run(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        # the full default plan (44 drives): far longer than it takes to press x
        screen = await open_calibration(app, pilot, speeds="6, 10",
                                        ps="60, 70, 80, 90, 95, 105, 110, 120, 130, 140",
                                        repeats="2", extend=True)
        plan = str(screen.query_one("#plan").render())
        assert "44 drives" in plan and "(+150 for the library's curvature" in plan
        await pilot.press("r")
        await wait_until(pilot, lambda: screen.progress_messages >= 1, timeout=10)
        await pilot.press("x")
        await wait_until(pilot, lambda: not screen.running, timeout=10)
        assert screen.result is None
        assert "stopped by the operator" in screen.last_error
        assert app.calibration_job.rig.sink.stopped
        assert screen.query_one("#total-bar", ProgressBar).percentage < 1.0
        assert not screen.query_one("#run").disabled


async def test_emergency_stop_ends_a_calibration_from_any_screen(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        screen = await open_calibration(app, pilot, speeds="6, 10",
                                        ps="60, 70, 80, 90, 95, 105, 110, 120, 130, 140",
                                        repeats="2", extend=True)
        # real time x50: the drives take minutes, so the e-stop surely lands while they run
        screen.query_one("#clock").value = 50.0
        await pilot.pause()
        await pilot.press("r")
        await wait_until(pilot, lambda: screen.progress_messages >= 1, timeout=10)
        assert app.calibration_job.rig.clock.speed_factor == 50.0  # the clock chosen on this screen
        assert app.start_run() is False  # no laps while the calibration drives
        assert "calibration is running" in app.last_status
        await pilot.press("f5")  # another screen
        await pilot.press("ctrl+e")
        await wait_until(pilot, lambda: not screen.running, timeout=10)
        assert app.calibration_job.rig.sink.stopped
        assert "EMERGENCY STOP" in app.last_status
        assert screen.result is None
