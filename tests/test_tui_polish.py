"""The TUI at 80x24 as a new user meets it (issue 14): footer and help, the status bar, plot
ticks and ranges, the Live numbers after a run, the Trajectory and Calibration fields, the
Sessions columns. What can be seen in text is asserted on widget state and rendered text."""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import pytest
from test_tui_screens import _fake_session
from textual.widgets import Input
from textual.widgets._footer import FooterKey
from waits import wait_until_ui

from dozer_tui.options import RunOptions
from dozer_tui.tui.app import DozerApp
from dozer_tui.tui.screens.calibration.plots import floor_extent
from dozer_tui.tui.screens.help import HelpScreen
from dozer_tui.tui.screens.sessions import short_calibration
from dozer_tui.tui.widgets.histogram import HistogramView, bar, histogram_rows
from dozer_tui.tui.widgets.plot import PlotView, Series, StickyRange, nice_step, nice_ticks

wait_until = functools.partial(wait_until_ui, timeout=10.0)

SCREENS = {"f2": ("ConnectScreen", "t"), "f3": ("CalibrationScreen", "l"),
           "f4": ("TrajectoryScreen", "l"), "f5": ("LiveScreen", "s"),
           "f6": ("SummaryScreen", "e"), "f7": ("SessionsScreen", "o")}


def text_of(app, selector: str) -> str:
    return str(app.screen.query_one(selector).render())


# ---- plots: pure parts --------------------------------------------------------------------------

def test_ticks_are_round_1_2_5_steps():
    assert nice_ticks(-4.1, 5.6, 5)[1] == ["-4", "-2", "0", "2", "4"]
    assert nice_ticks(-0.05, 1.58, 3)[1] == ["0.0", "0.5", "1.0", "1.5"]
    ticks, labels = nice_ticks(-9.811602634536271, 9.811602634536271, 3)
    assert labels == ["-5", "0", "5"]
    for span in (0.037, 1.3, 47.0, 2600.0):
        step = nice_step(span, 5)
        mantissa = step / 10 ** math.floor(math.log10(step))
        assert round(mantissa, 9) in (1.0, 2.0, 5.0)


def test_the_y_range_moves_only_when_the_data_leave_it():
    r = StickyRange()
    first = r.update([-3.0, 1.0, 2.5, 4.0] * 10)
    assert first[0] <= -3.0 and first[1] >= 4.0
    for wobble in ([-2.0, 3.0] * 10, [-2.9, 3.9] * 10, [-1.5, 2.0] * 10):
        assert r.update(wobble) == first  # inside and not much smaller: no change
    assert r.changes == 1
    grown = r.update([-3.0, 9.0] * 10)
    assert grown[1] >= 9.0 and r.changes == 2
    # one 18 mm outlier among small deviations: the range follows the bulk, the point is clipped
    r = StickyRange()
    values = [0.5 * ((-1) ** i) for i in range(200)] + [18.0]
    lo, hi = r.update(values)
    assert hi < 18.0
    clipped, outside = r.clip(values)
    assert outside == 1 and max(clipped) == hi


def test_histogram_rows_show_small_counts_and_count_the_outliers():
    values = [0.1 * ((i % 21) - 10) for i in range(2000)] + [25.0, -30.0]
    edges, counts, below, above = histogram_rows(values, 12)
    assert (below, above) == (1, 1)  # the two outliers, left out of the bins and counted
    assert len(counts) <= 12 and edges[0] < -1.0 and edges[-1] > 1.0 and edges[-1] < 5.0
    assert any(abs(a + b) < 1e-9 for a, b in zip(edges[:-1], edges[1:]))  # a bin on zero
    assert bar(0, 1000, 14, False) == ""  # an empty bin: an empty row
    assert bar(2, 1000, 14, False) == "▏" and bar(2, 1000, 14, True) == "."  # a sliver
    assert bar(1000, 1000, 14, False) == "█" * 14


async def test_plots_clip_and_count_outliers_and_use_one_ascii_glyph_per_series(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path, ascii=True), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f5")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "LiveScreen")
        dev = app.screen.query_one("#dev", PlotView)
        t = [0.1 * i for i in range(300)]
        y = [0.8 * ((-1) ** i) for i in range(300)]
        y[150] = 20.0
        dev.set_series([Series(t, y, "", "red", "line")])
        await wait_until(pilot, lambda: dev.builds >= 1)
        text = str(dev.render())
        assert dev.clipped == 1 and "1 clipped" in text
        assert "20.0" not in text and "." in text  # ticks: no long floats
        track = app.screen.query_one("#map", PlotView)
        track.set_series([Series([0, 1, 2, 3], [0, 1, 0, 1], "reference", "blue", "line"),
                          Series([0, 1, 2, 3], [0.1, 0.9, 0.1, 0.9], "driven", "red", "line")])
        await wait_until(pilot, lambda: track.builds >= 1)
        legend = str(track.render())
        ref_glyph, driven_glyph = (legend[:legend.index(label)].rstrip()[-1]
                                   for label in ("reference", "driven"))
        assert ref_glyph != driven_glyph and {ref_glyph, driven_glyph} <= set(".+")


def test_the_drive_plot_spans_the_floor_not_the_data():
    from core.config import Config

    box = floor_extent(Config().lab)
    plot = PlotView(equal_aspect=True)
    plot.set_series([Series([-9.0, 12.0], [-2.0, 3.0], "drive", "cyan", "scatter")], extent=box)
    e0, e1, n0, n1 = plot._equal_limits(44, 14)
    assert e0 <= box[0] and e1 >= box[1] and n0 <= box[2] and n1 >= box[3]
    assert e0 > -9.0 and e1 < 12.0  # the data beyond the floor do not widen it


# ---- footer, help, status bar -------------------------------------------------------------------

async def test_footer_shows_the_screens_keys_first_and_quit_at_80_columns(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        for key, (name, first) in SCREENS.items():
            await pilot.press(key)
            await wait_until(pilot, lambda name=name: type(app.screen).__name__ == name)
            await pilot.pause()
            keys = [fk for fk in app.screen.query(FooterKey)]
            await wait_until(pilot, lambda keys=keys: all(fk.region.width for fk in keys))
            assert keys[0].key == first, (name, [k.key for k in keys])
            quit_key = next(fk for fk in keys if fk.key == "q")
            assert quit_key.region.right <= 80, name
            assert "F2-F7" in [fk.key_display for fk in keys]


async def test_help_is_a_two_column_table_that_fits_80x24(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f1")
        await wait_until(pilot, lambda: isinstance(app.screen, HelpScreen))
        lines = str(app.screen.query_one("#help-table").render()).splitlines()
        assert lines[0].startswith("Escape closes this help")
        assert len(lines) <= 22 and max(len(line) for line in lines) <= 76
        assert any("Everywhere" in line and "Calibration" in line for line in lines)
        box = app.screen.query_one("VerticalScroll")
        assert box.region.bottom <= 24 and box.region.right <= 80
        assert box.max_scroll_y == 0  # everything shows, nothing to scroll
        await pilot.press("escape")
        await wait_until(pilot, lambda: not isinstance(app.screen, HelpScreen))


async def test_the_help_and_the_log_are_one_frame_closed_by_escape_q_or_their_key(tmp_path):
    """Both are a TextModal (one bordered scroll box): the same keys close them."""
    from dozer_tui.tui.screens.message_log import MessageLogScreen
    from dozer_tui.tui.screens.text_modal import TextModal

    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        for key, screen in (("f1", HelpScreen), ("f8", MessageLogScreen)):
            assert issubclass(screen, TextModal)
            for close in ("escape", "q", key):
                await pilot.press(key)
                await wait_until(pilot, lambda: isinstance(app.screen, screen))  # noqa: B023
                box = app.screen.box
                assert box.styles.border_top[0] == "round" and box.region.bottom <= 24
                await pilot.press(close)
                await wait_until(pilot, lambda: not isinstance(app.screen, TextModal))


async def test_status_messages_go_to_the_status_bar_and_errors_also_toast(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f5")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "LiveScreen")
        app._notifications.clear()  # the not-in-tmux notice at start
        await pilot.press("ctrl+e")  # nothing running: worth a line, not a toast
        await wait_until(pilot, lambda: "E-STOP: no run is active" in text_of(app, "#status-bar"))
        assert not app._notifications
        app.notify("the session files cannot be written", severity="error")
        await wait_until(pilot, lambda: len(app._notifications) == 1)
        await wait_until(pilot, lambda: "cannot be written" in text_of(app, "#status-bar"))


# ---- a whole (short) run: Live after completion, Trajectory locked meanwhile --------------------

@pytest.mark.slow
async def test_live_after_a_completed_run_and_the_trajectory_locked_during_it(tmp_path):
    other = _fake_session(tmp_path, "old")
    # 55 s simulated at 6x: about 9 s, time enough to look at the locked screen meanwhile
    options = RunOptions(sessions_dir=tmp_path, laps=1, speed_mps=0.2, speed_factor=6.0)
    app = DozerApp(options, install_signals=False, first_screen="live")
    async with app.run_test(size=(80, 24)) as pilot:
        app.compare_paths = [Path(other.path), Path(other.path)]  # an old Table 3
        await pilot.press("s")
        await wait_until(pilot, lambda: app.run_active)
        await pilot.press("f4")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "TrajectoryScreen")
        traj = app.screen
        await wait_until(pilot, lambda: traj.locked)
        assert traj.query_one("#shape").disabled and traj.query_one("#laps").disabled
        assert "locked" in text_of(app, "#locked")
        await pilot.press("l")  # refused, said so: the field stays out of reach
        assert not isinstance(app.focused, Input)
        assert "a run is active" in app.status_text
        traj.query_one("#shape").value = "eight"  # even if it were changed, nothing follows
        await pilot.pause()
        assert app.options.trajectory == "oval" and traj.query_one("#shape").value == "oval"
        await wait_until(pilot, lambda: type(app.screen).__name__ == "SummaryScreen"
                         and app.screen.summary is not None, timeout=30)
        assert app.compare_paths == []  # Table 3 of earlier sessions cleared for the new run
        await pilot.press("f5")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "LiveScreen")
        numbers = text_of(app, "#numbers")
        assert "lap         1 of 1" in numbers and "completed" in numbers
        assert "station     11.00 m" in numbers  # the oval's end, not 0.00 after the finish
        assert text_of(app, "#warn").startswith("completed: 1 laps driven")
        # after the run: unlocked; choosing another shape clears the old run from the Live plots
        await pilot.press("f4")
        await wait_until(pilot, lambda: not app.screen.locked)
        app.screen.query_one("#shape").value = "eight"
        await wait_until(pilot, lambda: app.options.trajectory == "eight")
        await pilot.press("f5")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "LiveScreen")
        dev = app.screen.query_one("#dev", PlotView)
        await wait_until(pilot, lambda: "'eight' chosen" in str(dev.render()))
        track = app.screen.query_one("#map", PlotView)
        assert [s.label for s in track._series] == ["reference"]


# ---- Trajectory fields --------------------------------------------------------------------------

async def test_trajectory_file_field_keys_escape_and_a_failed_load(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f4")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "TrajectoryScreen")
        await wait_until(pilot, lambda: "length" in text_of(app, "#info"))
        await pilot.press("l")
        field = app.screen.query_one("#path", Input)
        assert app.focused is field
        await pilot.press(*"nq.csv")  # n and q are screen / app keys elsewhere
        assert field.value == "nq.csv" and app.is_running
        assert type(app.screen).__name__ == "TrajectoryScreen"
        await pilot.press("enter")
        await wait_until(pilot, lambda: "cannot load nq.csv" in text_of(app, "#info"))
        assert "still active: oval" in text_of(app, "#info")
        assert app.options.trajectory == "oval"
        # the typed path stays to be corrected (issue 20: a LandXML file of two alignments
        # needs the name added, not the path typed again); the info names the active shape
        assert field.value == "nq.csv"
        await pilot.press("escape")
        assert not isinstance(app.focused, Input)
        await pilot.press("n")  # the screen's keys work again
        await wait_until(pilot, lambda: type(app.screen).__name__ == "LiveScreen")


# ---- Calibration --------------------------------------------------------------------------------

async def test_calibration_library_key_and_checkbox_states_in_text(tmp_path):
    from core.calibration import Calibration, CurvePoint, SpeedCurve, save_to_library

    curve = SpeedCurve(0.1, tuple(CurvePoint(k, p, 0.01, 2, 0.0)
                                  for k, p in ((-1.0, 60.0), (0.0, 100.0), (1.2, 150.0))))
    save_to_library(Calibration("lab2", "2026-01-01T00:00:00Z", {}, {}, (0.1,), (), (curve,)),
                    tmp_path)
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f3")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "CalibrationScreen")
        ask = app.screen.query_one("#ask")
        assert str(ask.render()).startswith("[ ] ask before each drive")
        ask.value = True
        await pilot.pause()
        assert str(ask.render()).startswith("[x] ask before each drive")
        ps = app.screen.query_one("#ps", Input)
        assert ps.value.endswith(",140") and ps.content_region.width > len(ps.value)  # whole
        await pilot.press("l")  # one key to the library, below the fold at 80x24
        lib = app.screen.query_one("#library")
        assert app.focused is lib and lib.highlighted == 0
        await wait_until(pilot, lambda: lib.region.bottom <= 24 and lib.region.height > 0)
        await pilot.press("down", "a")
        assert app.options.calibration is not None and app.options.calibration.name == "lab2"


# ---- Sessions -----------------------------------------------------------------------------------

async def test_sessions_columns_partial_rms_and_a_dead_writer(tmp_path):
    done = _fake_session(tmp_path, "done")
    aborted = _fake_session(tmp_path, "cut", status="aborted")
    dead = _fake_session(tmp_path, "dead")
    for path, cal, reason in ((done.path, "/lab/calibrations/lab2.json", "3 laps driven"),
                              (aborted.path, "none: ideal eq. (9)", "emergency stop by the op"),
                              (dead.path, "none: ideal eq. (9)", "")):
        m = json.loads((Path(path) / "manifest.json").read_text())
        m.update(calibration=cal, exit_reason=reason)
        if path == dead.path:
            m.update(status="running", process={"pid": 999999999, "host": m["process"]["host"]})
        (Path(path) / "manifest.json").write_text(json.dumps(m))
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f7")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "SessionsScreen")
        table = app.screen.query_one("DataTable")
        labels = [str(c.label).strip() for c in table.columns.values()]
        assert {"calib.", "outcome", "true"} <= set(labels)
        col = {label: i for i, label in enumerate(labels)}
        by_label = {str(table.get_row(r["name"])[col["session"]]).strip():
                    [str(v).strip() for v in table.get_row(r["name"])] for r in app.screen.rows}
        assert by_label["done"][col["calib."]] == "lab2"
        assert by_label["done"][col["outcome"]] == "done"
        assert by_label["cut"][col["outcome"]] == "e-stop"
        assert by_label["cut"][col["RMS"]].endswith("*")  # a partial lap's RMS, marked
        assert not by_label["done"][col["RMS"]].endswith("*")
        assert by_label["dead"][col["outcome"]] == "crashed?"
        assert "* RMS of an unfinished run" in text_of(app, "#legend")
        # the whole row fits 80 columns, a scroll bar beside it: the true column is not cut
        widths = [c.get_render_width(table) for c in table.columns.values()]
        assert sum(widths) <= 78
    # a default library name in 13 columns, another cut visibly
    assert short_calibration("/x/calibrations/sim-nominal-20261215T101112Z.json") == "n 12-15 10:11"
    assert short_calibration("floor-B-after-track-change") == "floor-B-afte…"
    assert short_calibration("lab2") == "lab2"


# ---- Summary ------------------------------------------------------------------------------------

async def test_summary_histogram_and_table_3_at_80x24(tmp_path):
    a = _fake_session(tmp_path, "first")
    b = _fake_session(tmp_path, "second", rms_scale=2.0)
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        app.compare_paths = [Path(a.path), Path(b.path)]
        app.show_summary(Path(a.path))
        await wait_until(pilot, lambda: getattr(app.screen, "summary", None) is not None)
        hist = app.screen.query_one("#hist", HistogramView)
        await wait_until(pilot, lambda: len(hist.values) > 0)
        text = str(hist.render())
        assert text.splitlines()[0].startswith("deviations [mm]")  # the title, at 80 columns
        assert hist.clipped + sum(histogram_rows(hist.values, 20)[1]) == 120  # laps 2, 3
        labels = [r.split()[0] for r in text.splitlines()[1:] if "outside" not in r]
        assert all(len(x) <= 5 for x in labels)  # round bin values, no -9.811602634536271
        assert any(float(x) == 0 for x in labels)  # a bin centred on zero
        assert all(len(r) <= hist.content_region.width for r in text.splitlines())
        head = text_of(app, "#head")
        assert all(len(line) <= 54 for line in head.splitlines())  # (e) not split over lines
        await wait_until(pilot, lambda: "Table 3" in text_of(app, "#compare"))
        panel = app.screen.query_one("#compare")
        width = max(len(line) for line in text_of(app, "#compare").splitlines())
        await wait_until(pilot, lambda: panel.size.width >= width)  # whole, scrolled sideways
        tables = app.screen.query_one("#tables")
        assert tables.max_scroll_x > 0 or width <= tables.content_region.width
