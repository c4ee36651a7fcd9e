"""The Calibration screen's curves at 80x24 (issue 20): every legend entry whole (it was cut to
"X 6c…"), and each curve its own colour and glyph (the PCHIP and the spline of one speed shared
their colour)."""

from __future__ import annotations

import functools
from pathlib import Path

from waits import wait_until_ui

from core.calibration import load_calibration
from dozer_tui.options import RunOptions
from dozer_tui.tui.app import DozerApp
from dozer_tui.tui.screens.calibration.plots import curve_series
from dozer_tui.tui.widgets.plot import PlotView

wait_until = functools.partial(wait_until_ui, timeout=10.0)
CALIBRATION = (Path(__file__).parent / "fixtures" / "golden" / "oval-stress-calibrated-s2"
               / "calibration.json")


def test_each_curve_has_its_own_colour_and_glyph():
    series = curve_series(load_calibration(CALIBRATION))
    curves = [s for s in series if s.kind in ("line", "scatter")]
    assert len(curves) == 4  # two speeds, a PCHIP and a spline each
    assert len({s.color for s in curves}) == len(curves)
    assert len({(s.color, s.kind, s.marker) for s in series}) == len(series)
    assert all("cm/s" in s.label for s in series)  # the unit, where the short title drops it


async def test_the_curves_legend_is_whole_at_80x24(tmp_path):
    cal = load_calibration(CALIBRATION)
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f3")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "CalibrationScreen")
        app.screen._show_calibration(cal)
        plot = app.screen.query_one("#plot", PlotView)
        await wait_until(pilot, lambda: plot.builds >= 1 and plot.region.width > 0)
        text = plot.render()
        lines = text.plain.splitlines()
        assert plot.region.right <= 80 and plot.region.width < 40  # beside the plan, narrow
        top = lines[:lines.index(next(line for line in lines if "┌" in line))]
        assert "…" not in "".join(top), top
        for s in curve_series(cal):
            assert any(s.label in line for line in top), (s.label, top)
        # in the legend, each glyph in its curve's colour: two PCHIP lines, two spline dots
        legend_end = sum(len(line) + 1 for line in top)
        glyph_colours: dict[str, set] = {}
        for span in text.spans:
            if span.start < legend_end and span.end - span.start <= 2:
                glyph_colours.setdefault(text.plain[span.start], set()).add(str(span.style))
        assert len(glyph_colours["━"]) == 2 and len(glyph_colours["•"]) == 2, glyph_colours
        assert not glyph_colours["━"] & glyph_colours["•"]
