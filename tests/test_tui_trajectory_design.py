"""The Trajectory screen loads files as the command line does: the LandXML alignment by name, the
fit residual limit of the config, and it shows the elements and the fit's residuals."""

from __future__ import annotations

import functools

from test_trajectory_design import _surveyed, two_alignments
from textual.widgets import DataTable, Input
from tuihelp import on_trajectory_screen
from waits import wait_until_ui

from dozer_tui.options import RunOptions

wait_until = functools.partial(wait_until_ui, timeout=10.0)


async def test_landxml_by_name_then_a_fitted_file_with_its_residuals(tmp_path):
    two, survey = two_alignments(tmp_path), _surveyed(tmp_path, "oval")
    strict = tmp_path / "strict.toml"
    strict.write_text("[run]\nmax_fit_residual_m = 0.0001\n")
    options = RunOptions(sessions_dir=tmp_path, trajectory=str(two), alignment="B")
    async with on_trajectory_screen(options) as (app, pilot, text):
        assert "8 elements, LandXML alignment 'B'" in text()
        assert app.screen.query_one("#alignment", Input).value == "B"
        app.screen.query_one("#path", Input).value = str(survey)
        app.screen.query_one("#path").focus()
        await pilot.press("enter")
        await wait_until(pilot, lambda: "fitted" in text())
        assert "8 elements, fitted to the file's points" in text()
        assert "fit RMS 0.2" in text() and "mm (line " in text()
        assert (options.trajectory, options.alignment) == (str(survey), "")  # no alignment for it
        table = app.screen.query_one("#segments", DataTable)
        rows = len(options.trajectory_obj.segment_table())  # 9: the start splits an arc
        assert table.row_count == rows and table.region.bottom <= 22  # all above the footer
        width = app.screen.query_one("#info").content_region.width
        assert all(len(line) <= width for line in text().splitlines()), text()
        # the residual limit of the config file refuses the same file, as `--batch` would
        options.config_file = str(strict)
        await pilot.press("enter")
        await wait_until(pilot, lambda: "cannot load" in text())
        assert "(limit 0.1 mm" in text(), text()
