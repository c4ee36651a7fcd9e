"""The Calibration screen: the plan of the circle drives (editable), a `services.CalibrationJob`
driving it with progress, the running drive drawn live, the fitted circles, the p(kappa) plot,
and accept / save / load.

Threads: the job runs in its own thread and reaches the screen only through `post_message`
(progress throttled to about 5 a second of wall time, every fitted drive, the end). With real
instruments the job waits while the operator carries the dozer to the next start pose; a modal
dialog answers its `RepositionRequest`. The app holds the job, so its stops reach it.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path

from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, ScrollableContainer, VerticalScroll
from textual.screen import Screen
from textual.widgets import (
    Button,
    Checkbox,
    DataTable,
    Input,
    Label,
    OptionList,
    ProgressBar,
    Select,
    Static,
    TabbedContent,
    TabPane,
)

from core.calibration import Calibration, default_calibration_name, format_calibration
from core.calibration.drives import plan_calibration
from core.config import Config
from dozer_tui.options import SPEED_FACTORS
from dozer_tui.services import CalibrationJob, open_calibration_rig, save_with_figure

from ...messages import CalibrationFinished, CalibrationProgress, CalibrationSaved, RepositionRequested
from ...widgets.footer import KeysFooter
from ...widgets.panels import StateCheckbox, StatusBar, TextPanel
from ...widgets.plot import PlotView, Series
from .dialog import RepositionDialog
from .library import NONE_ID, coverage_warning, library_options, load_entry
from .plan import FIT_COLUMNS, edited_config, fit_row, library_kappa_range, plan_text, total_fraction
from .plots import curve_series, fitted_circle, floor_extent, floor_series

PROGRESS_PERIOD_S = 0.2  # at most ~5 progress messages a second of wall time
LIVE_PLOT_PERIOD_S = 0.7  # the running drive is redrawn about 1.5 times a second
FAST = "fast"  # clock choice: the simulator on a virtual clock, as fast as the CPU allows
CURVES_SHORT_TITLE = "p [%] / kappa"  # the curves plot's title when it is narrow (60 columns)


class ThrottledProgress:
    """A job's progress callback that passes at most one update per `period_s` of wall time to
    `post`, and every fitted drive; the newest update held back goes out just before a fit, so
    a drive shorter than the period is drawn too."""

    def __init__(self, post: Callable[[dict], None], period_s: float = PROGRESS_PERIOD_S) -> None:
        self.post, self.period_s = post, period_s
        self._last = -math.inf
        self._held: dict | None = None

    def __call__(self, info: dict) -> None:
        now = time.monotonic()
        fitted = "result" in info
        if fitted and self._held is not None:
            self.post(self._held)
        if fitted or now - self._last >= self.period_s:
            self._last = now
            self._held = None
            self.post(info)
        else:
            self._held = info


class CalibrationScreen(Screen):
    # r, x, s and d are named on their buttons ("Run (r)"): the footer keeps its room for the
    # app's keys at 80 columns (widgets.footer)
    BINDINGS = [Binding("r", "run", "Run", show=False), Binding("x", "abort", "Abort", show=False),
                Binding("s", "save", "Save", show=False),
                Binding("d", "discard", "Discard", show=False),
                Binding("l", "library", "Library"), Binding("a", "accept", "Use"),
                Binding("v", "next_view", "View"),
                Binding("g", "reload", "Reload", show=False)]

    AUTO_FOCUS = "#run"

    DEFAULT_CSS = """
    CalibrationScreen #left { width: 44; }
    CalibrationScreen .above { padding: 0; }
    CalibrationScreen Input.wide { width: 1fr; margin: 0 0 0 1; }
    CalibrationScreen .row.short Label { width: 6; }
    CalibrationScreen #plan { height: auto; padding: 0 1; }
    CalibrationScreen .row { height: 1; }
    CalibrationScreen .row Label { width: 14; padding: 0 1; }
    CalibrationScreen .row Input { width: 1fr; }
    CalibrationScreen .row Select { width: 1fr; }
    CalibrationScreen .row Button { width: 1fr; margin: 0 1 0 0; }
    CalibrationScreen #plan-error { height: auto; padding: 0 1; color: $error; display: none; }
    CalibrationScreen #plan-error.-shown { display: block; }
    CalibrationScreen #library { height: auto; max-height: 8; min-height: 3; }
    CalibrationScreen #current { height: auto; padding: 0 1; }
    CalibrationScreen .head { padding: 0 1; margin-top: 1; }
    CalibrationScreen #status { height: auto; max-height: 3; padding: 0 1; }
    CalibrationScreen .bar { height: 1; }
    CalibrationScreen .bar Label { width: 8; padding: 0 1; }
    CalibrationScreen #views { width: 1fr; height: 1fr; }
    CalibrationScreen #live { width: 1fr; height: 1fr; min-height: 6; }
    CalibrationScreen #fits { width: 1fr; height: 8; scrollbar-size-vertical: 1; }
    CalibrationScreen TabPane { padding: 0; }
    CalibrationScreen #report-box { height: 1fr; }
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.selected = None  # Calibration highlighted in the library
        self.selected_ref = ""
        self.result: Calibration | None = None  # the new one, until accepted or discarded
        self.running = False
        self.last_error = ""
        self.progress_messages = 0
        self._dialog: RepositionDialog | None = None
        self.live_xy: list = []
        self._live_drive = 0
        self._live_dirty = False
        self._live_result = None  # the running drive's fit, drawn as a circle
        self._cfg: Config | None = None  # the config with the plan edits, None while one is bad
        self._kappa_cache: tuple[str, tuple[float, float]] | None = None
        self._plan_kr: tuple[float, float] | None = None

    def compose(self) -> ComposeResult:
        ascii = self.app.options.ascii
        with Horizontal():
            with VerticalScroll(id="left", can_focus=False):
                yield Static("", id="plan", markup=True)
                with Horizontal(classes="row"):
                    yield Label("speeds cm/s")
                    yield Input(id="speeds", compact=True)
                yield Label(" p values %, comma-separated", classes="above")
                yield Input(id="ps", compact=True, classes="wide")
                with Horizontal(classes="row"):
                    yield Label("repeats")
                    yield Input(id="repeats", compact=True, type="integer")
                yield StateCheckbox("extend p to the library", True, id="extend", compact=True)
                yield StateCheckbox("ask before each drive", False, id="ask", compact=True)
                with Horizontal(classes="row", id="clock-row"):
                    yield Label("sim. clock")
                    yield Select([("as fast as possible", FAST)], value=FAST, id="clock",
                                 allow_blank=False, compact=True)
                yield Static("", id="plan-error")
                with Horizontal(classes="row"):
                    yield Button("Run (r)", id="run", compact=True, variant="primary")
                    yield Button("Abort (x)", id="abort", compact=True, variant="error",
                                 disabled=True)
                yield Static("[b]Result[/b]", classes="head", markup=True)
                with Horizontal(classes="row short"):
                    yield Label("name")
                    yield Input(id="name", compact=True, placeholder="after a run")
                with Horizontal(classes="row"):
                    yield Button("Accept (s)", id="save", compact=True, variant="success",
                                 disabled=True)
                    yield Button("Discard (d)", id="discard", compact=True, disabled=True)
                yield Static("[b]Library[/b]  l: to it, a: use it", classes="head",
                             markup=True)
                yield OptionList(id="library", compact=True)
                yield Static("", id="current")
            with TabbedContent(id="views"):
                with TabPane("Curves", id="tab-curves"):
                    yield PlotView(ascii=ascii, title="p [%] over curvature [1/m]",
                                   short_title=CURVES_SHORT_TITLE, id="plot")
                with TabPane("Run", id="tab-run"):
                    yield Static("not started: press r to run the plan", id="status")
                    with Horizontal(classes="bar"):
                        yield Label("drive")
                        yield ProgressBar(total=100, show_eta=False, id="drive-bar")
                    with Horizontal(classes="bar"):
                        yield Label("total")
                        yield ProgressBar(total=100, show_eta=False, id="total-bar")
                    yield PlotView(ascii=ascii, title="drive: prism (E, N) [m]",
                                   short_title="prism (E, N) [m]",
                                   equal_aspect=True, id="live")
                    yield DataTable(id="fits", zebra_stripes=True, cursor_type="row")
                with TabPane("Report", id="tab-report"):
                    with ScrollableContainer(id="report-box"):
                        yield TextPanel("no calibration yet", id="report")
        yield StatusBar(id="status-bar")
        yield KeysFooter()

    def on_mount(self) -> None:
        ch = self.app.options
        self.query_one("#fits", DataTable).add_columns(*FIT_COLUMNS)
        clock = self.query_one("#clock", Select)
        clock.set_options([("as fast as possible", FAST)]
                          + [(f"real time x{f:g}", f) for f in SPEED_FACTORS])
        clock.value = FAST
        try:
            cal = ch.to_config().calibration
            self.query_one("#speeds", Input).value = ", ".join(f"{v * 100:g}"
                                                               for v in cal.speeds_mps)
            self.query_one("#ps", Input).value = ",".join(f"{p:g}" for p in cal.p_values)
            self.query_one("#repeats", Input).value = str(cal.repeats)
        except Exception as exc:
            self.query_one("#plan", Static).update(f"plan unavailable: {exc}")
        self.set_interval(LIVE_PLOT_PERIOD_S, self._redraw_live)
        self.action_reload()
        self._refresh_source()
        self._refresh_plan()
        self._show_current()

    def on_screen_resume(self) -> None:
        self._refresh_source()
        self._refresh_plan()
        self._show_current()

    def on_unmount(self) -> None:
        job = self.app.calibration_job
        if job is not None:
            job.abort()  # the job stops the tracks at its next check

    # ---- the plan ------------------------------------------------------------------------------

    def _refresh_source(self) -> None:
        """Real instruments: the operator always carries the dozer; the clock is the wall's."""
        sim = self.app.options.simulated
        ask = self.query_one("#ask", Checkbox)
        if not sim:
            ask.value = True
        ask.disabled = not sim or self.running
        self.query_one("#clock-row").display = sim

    def _kappa_range(self) -> tuple[float, float] | None:
        """Curvatures of the trajectory library (built-ins and the chosen trajectory)."""
        ch = self.app.options
        key = f"{ch.trajectory}|{id(ch.trajectory_obj)}"
        if self._kappa_cache is None or self._kappa_cache[0] != key:
            self._kappa_cache = (key, library_kappa_range(ch))
        return self._kappa_cache[1]

    def _refresh_plan(self) -> None:
        plan, error = self.query_one("#plan", Static), self.query_one("#plan-error", Static)
        try:
            cfg = edited_config(self.app.options.to_config(),
                                self.query_one("#speeds", Input).value,
                                self.query_one("#ps", Input).value,
                                self.query_one("#repeats", Input).value)
            kr = self._kappa_range() if self.query_one("#extend", Checkbox).value else None
            drives = plan_calibration(cfg, kr)
        except Exception as exc:
            self._cfg = None
            error.update(str(exc))
            error.add_class("-shown")
            self._mark_plan_field(getattr(exc, "field", ""))
            return
        self._mark_plan_field("")
        self._cfg, self._plan_kr = cfg, kr
        error.update("")
        error.remove_class("-shown")
        plan.update(plan_text(cfg.calibration, drives, kr, cfg.lab))
        floor = floor_series(cfg.lab)
        if not self.running and not self.live_xy:
            self.query_one("#live", PlotView).set_series([floor],
                                                         extent=floor_extent(cfg.lab))

    def _mark_plan_field(self, failing: str) -> None:
        """The plan field whose value fails marked as Textual marks a failed validation."""
        for field in ("speeds", "ps", "repeats"):
            self.query_one(f"#{field}", Input).set_class(field == failing, "-invalid")

    @on(Input.Changed, "#speeds, #ps, #repeats")
    @on(Checkbox.Changed, "#extend")
    def _plan_edited(self) -> None:
        if not self.running:
            self._refresh_plan()

    # ---- the run ---------------------------------------------------------------------------------

    @on(Button.Pressed, "#run")
    def _run_pressed(self) -> None:
        self.action_run()

    @on(Button.Pressed, "#abort")
    def _abort_pressed(self) -> None:
        self.action_abort()

    def action_run(self) -> None:
        if self.running:
            self.notify("the calibration is already running (x aborts it)", severity="warning")
            return
        if self.app.run_active:
            self.notify("a lap run is active: stop it first (F5, x)", severity="warning")
            return
        self._refresh_plan()
        if self._cfg is None:
            self.notify(f"fix the plan first: {self.query_one('#plan-error', Static).render()}",
                        severity="error")
            return
        if self.result is not None:
            self.notify("the unsaved calibration was discarded", severity="warning")
            self.result = None
        # the job gets its own copy of the options: the screens may change them meanwhile
        options = dataclasses.replace(self.app.options)
        clock_choice = self.query_one("#clock", Select).value
        # "real time xF" here, whatever the Connect screen says; None: as fast as possible
        speed_factor = None if clock_choice == FAST else float(clock_choice)
        cfg = self._cfg
        job = CalibrationJob(
            cfg, default_calibration_name(f"sim-{options.sim_profile}" if options.simulated
                                          else options.source),
            lambda path: open_calibration_rig(options, cfg, speed_factor, path), self._plan_kr,
            ask=self.query_one("#ask", Checkbox).value or not options.simulated,
            progress=ThrottledProgress(lambda info: self.post_message(CalibrationProgress(info))),
            reposition=lambda request: self.post_message(RepositionRequested(request)),
            finished=lambda job: self.post_message(
                CalibrationFinished(job.result, job.error, job.aborted)),
            sessions_dir=options.sessions_dir,
            total_station=options.total_station, box_port=options.box_port or None)
        if not self.app.start_calibration(job):
            return
        self._set_running(True)
        self.live_xy, self._live_drive, self._live_dirty = [], 0, True
        self.progress_messages = 0
        self.query_one("#fits", DataTable).clear()
        self.query_one("#drive-bar", ProgressBar).update(progress=0)
        self.query_one("#total-bar", ProgressBar).update(progress=0)
        self.query_one("#status", Static).update("opening the instruments ...")
        self.query_one("#views", TabbedContent).active = "tab-run"
        self.query_one("#abort", Button).focus()  # enter or x aborts

    def _set_running(self, running: bool) -> None:
        self.running = running
        self.query_one("#run", Button).disabled = running
        self.query_one("#abort", Button).disabled = not running
        for sel in ("#speeds", "#ps", "#repeats", "#extend", "#clock"):
            self.query_one(sel).disabled = running
        self._refresh_source()
        self._set_result_buttons()

    def _set_result_buttons(self) -> None:
        pending = self.result is not None and not self.running
        self.query_one("#save", Button).disabled = not pending
        self.query_one("#discard", Button).disabled = not pending

    def action_abort(self) -> None:
        job = self.app.calibration_running()
        if job is None:
            self.notify("no calibration is running", severity="warning")
            return
        job.abort()
        self.query_one("#status", Static).update("aborting: stopping the tracks ...")

    def on_reposition_requested(self, message: RepositionRequested) -> None:
        req = message.request
        if req.answered.is_set():
            return
        self._request = req
        self.query_one("#status", Static).update(
            f"drive {req.drive}/{req.drives}: waiting for the dozer at E {req.pose[0]:.2f}, "
            f"N {req.pose[1]:.2f} m")
        self._dialog = RepositionDialog(req)
        self.app.bell()
        self.app.push_screen(self._dialog, callback=self._reposition_answered)

    def _reposition_answered(self, go_on: bool | None) -> None:
        req, self._request, self._dialog = self._request, None, None
        if req is not None:
            req.answer(bool(go_on))

    def on_calibration_progress(self, message: CalibrationProgress) -> None:
        info = message.info
        self.progress_messages += 1
        drive_pct = 100.0 * float(info.get("drive_fraction", 0.0))
        self.query_one("#drive-bar", ProgressBar).update(progress=drive_pct)
        self.query_one("#total-bar", ProgressBar).update(progress=100.0 * total_fraction(info))
        self.query_one("#status", Static).update(info.get("message", ""))
        if info.get("drive") != self._live_drive:
            self._live_drive, self.live_xy, self._live_result = info.get("drive"), [], None
        if "xy" in info:
            self.live_xy = info["xy"]
            self._live_dirty = True
        if "result" in info:
            r = info["result"]
            table = self.query_one("#fits", DataTable)
            table.add_row(*fit_row(r), key=str(info["drive"]))
            table.move_cursor(row=table.row_count - 1)
            self._live_result = r
            self._live_dirty = True

    def _redraw_live(self) -> None:
        if not self._live_dirty or self._cfg is None:
            return
        self._live_dirty = False
        series = [floor_series(self._cfg.lab)]
        if self.live_xy:
            series.append(Series([pt[0] for pt in self.live_xy], [pt[1] for pt in self.live_xy],
                                 f"drive {self._live_drive}", "cyan", "scatter"))
        circle = fitted_circle(self._live_result) if self._live_result is not None else None
        if circle is not None:
            series.append(circle)
        self.query_one("#live", PlotView).set_series(
            series, extent=floor_extent(self._cfg.lab))

    def on_calibration_finished(self, message: CalibrationFinished) -> None:
        if self._dialog is not None and self.app.screen is self._dialog:
            self._dialog.dismiss(False)
        self._request = self._dialog = None
        self._redraw_live()
        status = self.query_one("#status", Static)
        if message.calibration is None:
            self.result = None
            self.last_error = message.error
            self._set_running(False)
            what = "aborted" if message.aborted else "failed"
            status.update(f"[b]{what}[/b]: {message.error}")
            self.query_one("#run", Button).focus()
            self.notify(f"calibration {what}: {message.error}",
                        severity="warning" if message.aborted else "error", timeout=10)
            return
        cal = message.calibration
        self.result, self.last_error = cal, ""
        self._set_running(False)
        self.query_one("#drive-bar", ProgressBar).update(progress=100)
        self.query_one("#total-bar", ProgressBar).update(progress=100)
        status.update(f"done: {len(cal.drives)} drives fitted; s accepts and saves, d discards")
        self.query_one("#name", Input).value = cal.name
        self._show_calibration(cal)
        self.query_one("#views", TabbedContent).active = "tab-curves"
        self.query_one("#save", Button).focus()  # enter or s accepts
        self.notify(f"calibration done: {len(cal.drives)} drives; s accepts, d discards")

    def _show_calibration(self, cal: Calibration) -> None:
        self.query_one("#plot", PlotView).set_series(
            curve_series(cal), title=f"'{cal.name}': p [%] over curvature [1/m], speeds in cm/s",
            short_title=CURVES_SHORT_TITLE)
        self.query_one("#report", TextPanel).show(format_calibration(cal))

    # ---- accept, discard, load -------------------------------------------------------------------

    @on(Button.Pressed, "#save")
    def _save_pressed(self) -> None:
        self.action_save()

    @on(Button.Pressed, "#discard")
    def _discard_pressed(self) -> None:
        self.action_discard()

    def action_save(self) -> None:
        if self.result is None or self.running:
            self.notify("no new calibration to accept: run one first (r)", severity="warning")
            return
        name = self.query_one("#name", Input).value.strip() or self.result.name
        cal = self.result if name == self.result.name else dataclasses.replace(self.result,
                                                                               name=name)
        self.query_one("#save", Button).disabled = True
        self._save(cal, self.app.options.sessions_dir)

    @work(thread=True, exclusive=True, exit_on_error=False, group="calibration-save")
    def _save(self, cal: Calibration, sessions_dir) -> None:
        try:
            path = save_with_figure(cal, sessions_dir)
        except Exception as exc:
            self.post_message(CalibrationSaved(None, None, str(exc)))
        else:
            self.post_message(CalibrationSaved(cal, path))

    def on_calibration_saved(self, message: CalibrationSaved) -> None:
        if message.calibration is None:
            self._set_result_buttons()
            self.notify(f"not saved: {message.error}", severity="error", timeout=10)
            return
        self.result = None
        self._set_result_buttons()
        self._use(message.calibration, str(message.path))
        self.action_reload()
        path = message.path
        # the name and what follows first, the folder last: a cut line keeps the folder's end
        saved = f"saved as {message.calibration.name}, the next lap session uses it"
        self.query_one("#status", Static).update(f"{saved}; in {Path(path).parent}")
        self.notify(f"{saved}; json and png in {Path(path).parent}")

    def action_discard(self) -> None:
        if self.result is None or self.running:
            self.notify("no new calibration to discard", severity="warning")
            return
        name, self.result = self.result.name, None
        self._set_result_buttons()
        self.query_one("#plot", PlotView).set_series([], message=f"'{name}' was discarded")
        self.query_one("#report", TextPanel).show("no calibration yet")
        self.query_one("#status", Static).update(f"'{name}' discarded")
        self.notify(f"calibration '{name}' discarded")

    def _use(self, cal: Calibration | None, ref: str) -> None:
        """Make it the calibration of the next lap session (options -> Setup)."""
        ch = self.app.options
        ch.calibration, ch.calibration_ref = cal, ref
        self._show_current()
        warning = coverage_warning(cal, ch)
        if warning:
            self.notify(warning, severity="warning", timeout=10)

    def _show_current(self) -> None:
        ref = self.app.options.calibration_ref
        # the name, as the library lists it: a whole path was cut at 80 columns
        self.query_one("#current", Static).update(
            f"in use: {Path(ref).stem if ref else 'none (ideal eq. 9, effective gauge)'}")

    def action_reload(self) -> None:
        lib = self.query_one("#library", OptionList)
        lib.clear_options()
        lib.add_options(library_options(self.app.options.sessions_dir))

    @on(OptionList.OptionSelected, "#library")
    @on(OptionList.OptionHighlighted, "#library")
    def _show(self, event) -> None:
        name = event.option.id
        plot = self.query_one("#plot", PlotView)
        self.query_one("#views", TabbedContent).active = "tab-curves"
        if name == NONE_ID:
            self.selected, self.selected_ref = None, ""
            plot.set_series([], message="no calibration: the ideal eq. (9) map is used")
            return
        try:
            cal, ref = load_entry(name, self.app.options.sessions_dir)
        except Exception as exc:
            plot.set_series([], message=f"cannot load {name}: {exc}")
            self.selected = None
            return
        self.selected, self.selected_ref = cal, ref
        self._show_calibration(cal)

    def action_accept(self) -> None:
        lib = self.query_one("#library", OptionList)
        if lib.highlighted is None:
            self.notify("highlight a calibration in the library first", severity="warning")
            return
        self._use(self.selected, self.selected_ref)
        self.notify(f"calibration for the laps: {self.selected_ref or 'none (ideal eq. 9)'}")

    def action_library(self) -> None:
        """`l`: to the library (below the plan at 80x24), its first entry highlighted."""
        lib = self.query_one("#library", OptionList)
        lib.focus()
        if lib.highlighted is None and lib.option_count:
            lib.highlighted = 0
        lib.scroll_visible()

    def action_next_view(self) -> None:
        tabs = self.query_one("#views", TabbedContent)
        order = ["tab-curves", "tab-run", "tab-report"]
        tabs.active = order[(order.index(tabs.active) + 1) % len(order)] \
            if tabs.active in order else order[0]
