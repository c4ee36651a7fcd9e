"""Labels whole at 80x24 and 60x20 (issue 14, second pass): the plot titles and legends beside
the canvas when it is small, the Live settings line, the Trajectory segment table, the help in
one column, the calibration in use by name, an equal-aspect plot in a few rows, the Summary's
head and histogram at 60 columns. Asserted on the
rendered text of each widget; no run is driven (the slow full-run test covers Live after one)."""

from __future__ import annotations

import functools
import textwrap
from pathlib import Path

from test_tui_screens import _fake_session
from textual.widgets import DataTable, Static
from waits import wait_until_ui

from dozer_tui.options import RunOptions
from dozer_tui.tui.app import DozerApp
from dozer_tui.tui.widgets.histogram import HistogramView
from dozer_tui.tui.widgets.plot import PlotView, Series

wait_until = functools.partial(wait_until_ui, timeout=10.0)


def lines_of(widget) -> list[str]:
    return str(widget.render()).splitlines()


async def _on(app, pilot, key: str, name: str):
    await pilot.press(key)
    await wait_until(pilot, lambda: type(app.screen).__name__ == name)
    return app.screen


async def test_live_plots_at_60x20_keep_title_and_legend_off_the_data(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(60, 20)) as pilot:
        live = await _on(app, pilot, "f5", "LiveScreen")
        track, dev = live.query_one("#map", PlotView), live.query_one("#dev", PlotView)
        x = [0.1 * i for i in range(200)]
        track.set_series([Series(x, [0.0] * 200, "reference", "blue", "line"),
                          Series(x, [0.01] * 200, "driven", "red", "line"),
                          Series([1.0], [0.0], "dozer", "green", "marker")])
        y = [0.5 * (-1) ** i for i in range(200)]
        y[50] = 30.0
        dev.set_series([Series(x, y, "", "red", "line")])
        await wait_until(pilot, lambda: track.builds >= 1 and dev.builds >= 1)
        lines = lines_of(track)
        assert lines[0].strip() == "track (E, N) [m]"
        assert all(f" {label}" in " " + lines[1] for label in ("reference", "driven", "dozer"))
        canvas = [line for line in lines if "│" in line or "┤" in line]
        assert canvas and not any(w in line for line in canvas
                                  for w in ("reference", "driven", "dozer"))
        lines = lines_of(dev)
        assert lines[0] == "dev. [mm] / t [s]  1 clipped"  # plotext dropped the long title
        assert dev.clipped == 1
        ticks = [line.split("┤")[0].strip() for line in lines if "┤" in line]
        assert len(ticks) >= 2 and "30" not in ticks  # two ticks at least; the spike clipped


async def test_live_settings_are_a_whole_line_of_their_own_between_runs(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        live = await _on(app, pilot, "f5", "LiveScreen")
        settings = live.query_one("#settings", Static)
        await wait_until(pilot, lambda: "calibration" in str(settings.render()))
        text = str(settings.render())
        assert text == "next run: " + app.options.describe()  # every word of it
        rows = textwrap.wrap(text, settings.content_region.width)
        assert settings.region.height == len(rows) == 2  # wrapped, none of it cut off
        assert settings.region.width == 80  # the whole width, not under the numbers
        assert settings.region.bottom <= live.query_one("#body").region.y


async def test_trajectory_segment_table_and_info_fit_beside_the_settings_at_80x24(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        traj = await _on(app, pilot, "f4", "TrajectoryScreen")
        table = traj.query_one("#segments", DataTable)
        await wait_until(pilot, lambda: table.row_count == 8)
        labels = [str(c.label) for c in table.columns.values()]
        assert labels == ["#", "kind", "at m", "len m", "kappa0", "kappa1"]
        assert table.virtual_size.width <= table.scrollable_content_region.width
        info = traj.query_one("#info", Static)
        assert all(len(line) <= info.content_region.width for line in lines_of(info))
        assert "kappa0/1: curvature at start/end [1/m]" in lines_of(info)


async def test_help_at_60_columns_is_one_column_of_whole_rows(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(60, 20)) as pilot:
        await _on(app, pilot, "f1", "HelpScreen")
        table = app.screen.query_one("#help-table", Static)
        lines = [line.rstrip() for line in lines_of(table)]
        assert lines[0] == "Escape closes this help"
        assert "r / x     run the drives / abort" in lines  # a row not cut in two
        assert all(len(line) <= table.content_region.width for line in lines)


async def test_calibration_in_use_reads_as_its_name(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        cal = await _on(app, pilot, "f3", "CalibrationScreen")
        app.options.calibration_ref = str(tmp_path / "calibrations" / "sim-nominal-20261215T1.json")
        cal._show_current()
        assert str(cal.query_one("#current", Static).render()) == "in use: sim-nominal-20261215T1"


def test_an_equal_aspect_plot_in_a_few_rows_spans_about_its_extent():
    plot = PlotView(equal_aspect=True)
    plot._extent = (-2.0, 5.0, -2.0, 3.0)  # the calibration floor, 7 x 5 m
    x0, x1, y0, y1 = plot._equal_limits(40, 7)  # 2 rows of canvas
    assert x0 >= -4.0 and x1 <= 7.0 and y0 >= -4.0 and y1 <= 5.0
    x0, x1, y0, y1 = plot._equal_limits(40, 20)  # room enough: metres alike across and up
    assert abs((x1 - x0) / 30 - (y1 - y0) / 30) < 0.01


async def test_summary_head_and_histogram_rows_whole_at_60x20(tmp_path):
    w = _fake_session(tmp_path, "one")
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(60, 20)) as pilot:
        app.show_summary(Path(w.path))
        await wait_until(pilot, lambda: getattr(app.screen, "summary", None) is not None)
        head = app.screen.query_one("#head", Static)
        lines = lines_of(head)
        assert "left out: lap 1 (e)" in lines  # a line of its own, not split at "(e"
        assert all(len(line) <= head.content_region.width for line in lines[1:])
        hist = app.screen.query_one("#hist", HistogramView)
        rows = lines_of(hist)
        assert rows[0].startswith("deviations [mm]")
        assert all(len(row) <= hist.content_region.width for row in rows)
