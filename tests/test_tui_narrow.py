"""The TUI in a narrow or short terminal (60x20) and its last truncations at 80x24: the footer
keeps E-STOP and Quit, the Live numbers fit their column, the Connect result shows whole
identities, drive points off the floor are counted; and a speed factor that real instruments
cannot follow is said, not ignored."""

from __future__ import annotations

import functools
import textwrap
from types import SimpleNamespace

from textual.app import App
from textual.containers import Vertical
from textual.widgets import Static
from waits import wait_until_ui

from core.runner import RunnerSnapshot
from dozer_tui.options import RunOptions
from dozer_tui.tui.app import DozerApp
from dozer_tui.tui.messages import RunStarted
from dozer_tui.tui.widgets.panels import LiveNumbers
from dozer_tui.tui.widgets.plot import PlotView, Series

wait_until = functools.partial(wait_until_ui, timeout=10.0)


async def test_footer_keeps_estop_and_quit_at_60_columns(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(60, 20)) as pilot:
        for key, name in (("f3", "CalibrationScreen"), ("f7", "SessionsScreen"),
                          ("f5", "LiveScreen"), ("f6", "SummaryScreen")):
            await pilot.press(key)
            await wait_until(pilot, lambda name=name: type(app.screen).__name__ == name)
            # the footer as laid out: a group queried before a recompose is replaced, never drawn
            await wait_until(pilot, lambda: any(
                g.region.width > 0 for g in app.screen.query("KeysFooter .pinned")) and any(
                fk.key == "q" and fk.region.width > 0 for fk in app.screen.query("FooterKey")))
            keys = {fk.key: fk for fk in app.screen.query("FooterKey")}
            group = app.screen.query_one("KeysFooter .pinned")
            assert len(app.screen.query("KeysFooter .pinned")) == 1, name  # one set of keys
            assert group.region.right == 60 and group.region.y == 19, name  # docked right
            assert app.screen.query_one("KeysFooter").query("FooterKey").first().key != "q"
            for pinned in ("q", "ctrl+e"):  # whole, in the docked group: never cut
                assert keys[pinned].parent is group
                region = keys[pinned].region
                assert region.width == keys[pinned].outer_size.width > 0, (name, pinned)


def snapshot(**changes) -> RunnerSnapshot:
    values = dict(t_s=123.4, phase="running", lap=2, laps_total=4, segment="clothoid",
                  station_m=5.5, lat_dev_mm=-1.2, p=101.5, v_left_mps=0.101, v_right_mps=0.099,
                  meas_rate_hz=20.0, meas_age_s=0.04, lock_state="locked", filter_enabled=True,
                  precontrol=True, clipped=False,
                  lap_rms_mm={"straight": 1.1, "clothoid": 1.2, "circle": 1.3, "total": 1.25},
                  warnings=(), reason="")
    values.update(changes)
    return RunnerSnapshot(**values)


class NumbersApp(App):
    """The Live numbers in a column of `rows` rows, as at 60x20 (14 between runs, 17 during)."""

    def __init__(self, rows: int) -> None:
        super().__init__()
        self.rows = rows

    def compose(self):
        with Vertical(id="left") as left:
            left.styles.height = self.rows
            yield LiveNumbers(id="numbers")


async def test_live_numbers_fit_a_short_column_with_the_lap_rms_in_view():
    for rows, expect_filter in ((14, False), (17, True), (21, True)):
        app = NumbersApp(rows)
        async with app.run_test(size=(60, 24)) as pilot:
            numbers = app.query_one(LiveNumbers)
            await pilot.pause()
            numbers.show(snapshot())
            await pilot.pause()
            text = str(numbers.render())
            lines = text.rstrip("\n").splitlines()
            assert len(lines) <= rows and numbers.region.bottom <= rows, (rows, lines)
            assert lines[-1].split() == ["total", "1.25"]
            assert ("filter" in text) == expect_filter, rows
            assert all(len(line) <= 28 for line in lines)  # inside the 30-column panel
            if rows < 19:  # compact: a row for lap and segment, one for both speeds
                assert "2 of 4 clothoid" in text and "10.1 / 9.9" in text


async def test_connect_result_lines_are_whole_at_80_columns(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_until(pilot, lambda: type(app.screen).__name__ == "ConnectScreen")
        app.screen.on_connection_tested(SimpleNamespace(
            ok=True, lines=["total station: kind simulated-total-station, name software "
                            "simulator, port sim, firmware 1.0, serial 0001"]))
        await pilot.pause()
        result = app.screen.query_one("#result", Static)
        rows = [row for line in str(result.render()).splitlines()
                for row in textwrap.wrap(line, result.content_region.width)]
        assert rows[1].startswith("total station: kind simulated-total-station")
        assert result.content_region.height >= len(rows) and result.region.right <= 80


def test_drive_points_off_the_floor_are_clipped_and_counted():
    plot = PlotView(equal_aspect=True)
    box = (-2.5, 5.5, -1.5, 4.5)
    plot.set_series([Series([-9.0, 0.0, 1.0, 12.0], [0.0, 1.0, 1.0, 9.0], "drive", "cyan",
                            "scatter")], extent=box)
    text = plot._build(60, 16).plain
    assert plot.clipped == 2 and "2 clipped" in text


async def test_a_speed_factor_with_real_instruments_is_said_and_the_run_is_real_time(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path, speed_factor=5.0), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await wait_until(pilot, lambda: type(app.screen).__name__ == "ConnectScreen")
        assert "speed factor" not in app.status_text  # the simulator follows it
        app.screen.query_one("#src-geocom").value = True
        await wait_until(pilot, lambda: app.options.source == "geocom")
        assert "5x paces the simulator only" in app.status_text
        assert "real time" in app.status_text and app.status_severity == "warning"
        bar = app.screen.query_one("#status-bar", Static)
        await wait_until(pilot, lambda: "real time" in str(bar.render()))
        # the run starting on real instruments says it again, beside the session's name
        app.run_ctx = SimpleNamespace(setup=SimpleNamespace(simulated=False))
        app.on_run_started(RunStarted(tmp_path / "geocom-run"))
        assert app.status_text.startswith("run started: geocom-run; speed factor 5x")
        app.run_ctx = None
