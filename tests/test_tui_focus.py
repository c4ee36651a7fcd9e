"""Keyboard focus (issue 20, item 6) and the footer's pinned keys, with pilots at 80x24."""

from __future__ import annotations

from waits import wait_until_ui as wait_until  # noqa: E402

from dozer_tui.options import RunOptions
from dozer_tui.tui.app import DozerApp


def footer_keys(app) -> list[str]:
    from textual.widgets._footer import FooterKey

    return [f"{k.key_display} {k.description}" for k in app.screen.query(FooterKey)]


async def test_a_focused_checkbox_keeps_its_label_and_state(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f4")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "TrajectoryScreen")
        for box_id, label in (("#precontrol", "[x] Pre-control"), ("#filter", "[x] Kalman")):
            box = app.screen.query_one(box_id)
            box.focus()
            await pilot.pause()
            line = box.render_lines(box.region.reset_offset)[0].text
            assert label in line, line  # was an empty bordered box
            style = box.get_component_rich_style("toggle--label")
            assert style.underline and style.bold  # focus reads without colour too


async def test_focus_marks_differ_from_rest_and_the_primary_button_is_not_always_focused(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f4")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "TrajectoryScreen")
        laps, nxt = app.screen.query_one("#laps"), app.screen.query_one("#next")
        rest_input, rest_button = laps.rich_style, nxt.rich_style
        laps.focus()
        await pilot.pause()
        assert laps.rich_style.underline and laps.rich_style.bgcolor != rest_input.bgcolor
        assert not rest_button.underline  # the primary button unfocused: no focus look
        nxt.focus()
        await pilot.pause()
        assert nxt.rich_style.underline and nxt.rich_style != rest_button


async def test_focus_is_restored_per_screen(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_until(pilot, lambda: type(app.screen).__name__ == "ConnectScreen")
        await pilot.press("tab", "tab")
        assert app.focused.id == "seed"
        await pilot.press("f4")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "TrajectoryScreen")
        await pilot.press("tab", "tab", "tab", "tab", "tab", "tab")  # past the road-to-model fields
        assert app.focused.id == "load"
        await pilot.press("f2")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "ConnectScreen")
        assert app.focused.id == "seed"
        await pilot.press("f4")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "TrajectoryScreen")
        assert app.focused.id == "load"


async def test_no_hidden_tab_stops_on_connect(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_until(pilot, lambda: type(app.screen).__name__ == "ConnectScreen")
        seen = []
        for _ in range(6):
            seen.append(app.focused.id)
            await pilot.press("tab")
        assert seen == ["source", "profile", "seed", "factor", "test", "next"]
        assert app.focused.id == "source"  # round again, no stop on the form itself


async def test_trajectory_footer_pins_estop_and_quit_right_even_with_a_dropdown_open(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f4")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "TrajectoryScreen")
        await wait_until(pilot, lambda: bool(footer_keys(app)))
        keys = footer_keys(app)
        assert keys[-2:] == ["^e E-STOP", "q Quit"], keys  # docked right, after the screen's
        app.screen.query_one("#shape").focus()
        await pilot.press("enter")  # the dropdown opens: q types to search there
        await wait_until(pilot, lambda: app.screen.query_one("#shape").expanded)
        await wait_until(pilot, lambda: footer_keys(app)[-1:] == ["^q Quit"])
        assert "^e E-STOP" in footer_keys(app)


async def test_switching_back_to_the_simulator_replaces_the_real_instruments_note(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path, speed_factor=10.0), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_until(pilot, lambda: type(app.screen).__name__ == "ConnectScreen")
        app.screen.query_one("#source").focus()
        await pilot.press("down", "enter")
        await wait_until(pilot, lambda: app.options.source == "geocom")
        assert "real time" in app.status_text
        await pilot.press("up", "enter")
        await wait_until(pilot, lambda: app.options.source == "sim")
        assert app.status_text == "source: simulator, speed factor 10x"


def test_the_help_lists_the_message_log():
    from dozer_tui.tui.screens.help import help_text

    assert "F8" in help_text(2).plain and "message log" in help_text(2).plain
