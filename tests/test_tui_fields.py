"""Fields checked where they are typed (issue 20, item 7), the colours of the segment types, and
the legend true to the drawing (item 8): pilots at 80x24 on the virtual clock."""

from __future__ import annotations

from waits import wait_until_ui as wait_until  # noqa: E402

from dozer_tui.options import RunOptions
from dozer_tui.tui.app import DozerApp


def text(app, selector: str) -> str:
    return str(app.screen.query_one(selector).render())


async def test_seed_out_of_range_is_marked_on_connect_and_never_reaches_trajectory(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path, seed=7), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_until(pilot, lambda: type(app.screen).__name__ == "ConnectScreen")
        seed = app.screen.query_one("#seed")
        seed.value = "-3"
        await wait_until(pilot, lambda: "seed -3 is out of range [0, " in text(app, "#field-error"))
        assert seed.has_class("-invalid")
        assert app.options.seed == 7  # not kept
        await pilot.press("t")
        assert "NOT READY" in text(app, "#result") and "simulator ready" not in text(app, "#result")
        await pilot.press("n")  # refused: the error stays on its own screen
        assert type(app.screen).__name__ == "ConnectScreen"
        assert "seed -3" in app.status_text
        assert not app.start_run()  # nor can a run start with it
        assert "seed -3" in app.status_text and "Connect" in app.status_text
        seed.value = ""  # emptied: marked, the old seed is not silently kept
        await wait_until(pilot, lambda: "seed: empty" in text(app, "#field-error"))
        seed.value = "12"
        await wait_until(pilot, lambda: app.options.seed == 12)
        assert not seed.has_class("-invalid")
        assert not app.screen.query_one("#field-error").display
        assert app.field_errors == {}
        await pilot.press("n")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "TrajectoryScreen")
        await wait_until(pilot, lambda: "length" in text(app, "#info"))
        assert "command line" not in text(app, "#info")


async def test_laps_zero_is_marked_not_replaced(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path, laps=3), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f4")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "TrajectoryScreen")
        laps = app.screen.query_one("#laps")
        laps.value = "0"
        await wait_until(pilot, lambda: "laps 0 is out of range [1, 10000]" in text(app, "#field-error"))
        assert laps.has_class("-invalid")
        assert app.options.laps == 3  # not silently 1
        speed = app.screen.query_one("#speed")
        speed.value = "0.9"
        await wait_until(pilot, lambda: "above the most, 0.25 m/s" in text(app, "#field-error"))
        laps.value = "2"
        speed.value = "0.12"
        await wait_until(pilot, lambda: app.options.laps == 2 and app.options.speed_mps == 0.12)
        assert app.field_errors == {}


def test_one_palette_for_the_plots_and_the_report():
    from core.palette import SEGMENT_COLOURS
    from core.report import figures
    from core.trajectory import load_trajectory
    from dozer_tui.tui.screens.trajectory import segment_series

    series = segment_series(load_trajectory("oval").points(0.05))
    assert {s.label: s.color for s in series} == SEGMENT_COLOURS
    assert figures.segment_colour("straight") == SEGMENT_COLOURS["straight"] == "#0072B2"
    assert len(set(SEGMENT_COLOURS.values())) == 3


async def test_trajectory_legend_names_what_it_draws(tmp_path):
    from dozer_tui.tui.widgets.plot import PlotView

    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f4")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "TrajectoryScreen")
        plot = app.screen.query_one("#preview", PlotView)
        await wait_until(pilot, lambda: plot.builds >= 1)
        shown = plot.render()
        assert "blue" not in str(shown) and "green" not in str(shown)
        for kind, colour in (("straight", "#0072B2"), ("circle", "#CC79A7")):
            assert kind in shown.plain
            at = shown.plain.index(kind)
            # the glyph before the label is drawn in the segment type's colour
            styles = [str(span.style) for span in shown.spans if span.start < at <= span.end + 2]
            assert any(colour.lower() in st.lower() for st in styles), styles


# ---- messages that survive 80 columns (item 5) ---------------------------------------------------

async def test_a_long_path_keeps_its_end_on_the_status_bar_and_the_log_holds_it_whole(tmp_path):
    from dozer_tui.tui.screens.message_log import MessageLogScreen

    path = "/home/lab/projects/dozer/sessions/2026-12-24T07-00-00Z-sim-nominal-oval/report.md"
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_until(pilot, lambda: type(app.screen).__name__ == "ConnectScreen")
        app.notify("a warning first", severity="warning")
        app.notify(f"report written: {path}")
        await wait_until(pilot, lambda: "report.md" in text(app, "#status-bar"))
        shown = text(app, "#status-bar")
        assert shown.startswith("report written: /") and shown.endswith("oval/report.md")
        assert len(shown) <= 78
        await pilot.press("f8")
        await wait_until(pilot, lambda: isinstance(app.screen, MessageLogScreen))
        log = " ".join(text(app, "#log").split())
        assert path in log.replace(" ", "") or path in log
        assert log.index("a warning first") < log.index("report written")  # newest last
        app.notify("while the log is open")
        await wait_until(pilot, lambda: "while the log is open" in text(app, "#log"))
        await pilot.press("escape")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "ConnectScreen")


def test_the_live_header_keeps_the_status_and_keys_before_a_long_note():
    from types import SimpleNamespace

    from dozer_tui.tui.screens.live import LiveScreen

    snap = SimpleNamespace(phase="running", lap=1, laps_total=2, effective_factor=50.4,
                           speed_factor=50.0)
    note = "warning: sessions/2026-x is damaged (manifest.json unreadable); left as it is " * 2
    head = LiveScreen.header_text(snap, [note])
    assert head == "running: lap 1 of 2 | sim 50x  x stop, ^e e-stop"  # never above 50x
    snap.effective_factor = 31.26
    assert "sim 31.3x of 50x" in LiveScreen.header_text(snap, [])
    snap.phase = "settling"
    head = LiveScreen.header_text(snap, [note])
    assert head.startswith("settling: lap 1 of 2 | sim 31.3x of 50x  x stop, ^e e-stop | ")


async def test_a_two_alignment_landxml_keeps_the_typed_path_for_the_name(tmp_path):
    from test_landxml import _other_tool_file

    one = _other_tool_file()
    body = one[one.index("<Alignment name"):one.index("</Alignments>")]
    path = tmp_path / "two.xml"
    path.write_text(one.replace("</Alignments>", body.replace('name="Haul road"', 'name="Ramp"')
                                + "</Alignments>"))
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f4")
        await wait_until(pilot, lambda: "length" in text(app, "#info"))
        field = app.screen.query_one("#path")
        field.value = str(path)
        await pilot.press("l", "enter")
        await wait_until(pilot, lambda: "2 alignments" in text(app, "#info"))
        assert field.value == str(path)  # kept: only the alignment's name is missing
        app.screen.query_one("#alignment").value = "Ramp"
        app.screen.query_one("#alignment").focus()
        await pilot.press("enter")
        await wait_until(pilot, lambda: app.options.trajectory == str(path))
        assert app.options.alignment == "Ramp"


async def test_the_drive_table_keeps_rms_mm_whole_at_80_columns(tmp_path):
    from dozer_tui.tui.screens.calibration.plan import FIT_COLUMNS, radius_text

    assert [radius_text(r) for r in (0.8123, 12.345, 123.45, 4567.8)] == [
        "0.812", "12.35", "123.5", "4568"]
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f3")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "CalibrationScreen")
        app.screen.query_one("#views").active = "tab-run"
        table = app.screen.query_one("#fits")
        for _ in range(12):  # more rows than the table's height: its scroll bar shows
            table.add_row("57.5", "10", "+0.0123", radius_text(123.456), "12.34", "1.23", "0",
                          "1", "circle")
        await pilot.pause(0.3)
        header = table.render_lines(table.region.reset_offset)[0].text
        assert "rms mm" in header, header
        assert FIT_COLUMNS.index("rms mm") < FIT_COLUMNS.index("s_r mm")


def test_calibration_progress_by_drives_done_and_expected_durations():
    from core.calibration.drives import plan_calibration
    from dozer_tui.tui.screens.calibration.plan import edited_config, plan_text, total_fraction

    # the core's fraction of planned maxima said 92 % after the first of two drives
    assert total_fraction({"drive": 2, "drives": 2, "drive_fraction": 0.0,
                           "total_fraction": 0.92}) == 0.5
    assert total_fraction({"drive": 1, "drives": 2, "drive_fraction": 0.5}) == 0.25
    cfg = edited_config(RunOptions().to_config(), "10", "70,130", "1")
    head = plan_text(cfg.calibration, plan_calibration(cfg, None)).splitlines()[0]
    assert "2 drives, about 4 min of driving (at most 28 min)" in head


async def test_a_damaged_session_folder_warns_on_the_status_bar_not_in_the_live_header(tmp_path):
    bad = tmp_path / "20260101T000000Z_bad"
    bad.mkdir()
    (bad / "manifest.json").write_text("{not json")
    app = DozerApp(RunOptions(sessions_dir=tmp_path, laps=1, speed_mps=0.2, speed_factor=5.0),
                   install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        app.goto("live")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "LiveScreen")
        await pilot.press("s")
        await wait_until(pilot, lambda: app.runner is not None
                         and app.runner.snapshot().phase == "running", timeout=20)
        await wait_until(pilot, lambda: "running: lap" in text(app, "#warn"))
        assert "damaged" not in text(app, "#warn")
        assert any("damaged" in line for _, severity, line in app.message_log
                   if severity == "warning")
        app.stop_run()
        await wait_until(pilot, lambda: app.runner.wait(0), timeout=20)
        await wait_until(pilot, lambda: app.run_ctx.closed, timeout=10)
