"""Calibration: the plan of the circle drives (editable), driving it with progress, the drive
running drawn live, the fitted circles, the p(kappa) plot, and accept / save / load.

Threads: the drives run in a thread worker that calls `core.calibration_run.run_calibration` and
only ever `post_message`s (progress throttled to about 5 a second of wall time, every fitted drive,
the end). With real instruments the worker blocks on a `threading.Event` while the operator
carries the dozer to the next start pose; a modal dialog answers it.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timezone

from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, ScrollableContainer, VerticalScroll
from textual.screen import ModalScreen, Screen
from textual.widgets import (Button, Checkbox, DataTable, Footer, Input, Label, OptionList,
                             ProgressBar, Select, Static, TabbedContent, TabPane)
from textual.widgets.option_list import Option
from textual.worker import get_current_worker

from ..messages import (CalibrationFinished, CalibrationProgress, CalibrationSaved,
                        RepositionRequested)
from ..widgets.panels import TextPanel
from ..widgets.plot import PlotView, Series

COLOURS = ("red", "blue", "green", "magenta", "cyan")
NONE_ID = "__none__"
PROGRESS_PERIOD_S = 0.2  # at most ~5 progress messages a second of wall time
LIVE_PLOT_PERIOD_S = 0.7  # the running drive is redrawn about 1.5 times a second
FAST = "fast"  # clock choice: the simulator on a virtual clock, as fast as the CPU allows
FIT_COLUMNS = ("p", "v cm/s", "rep", "kind", "kappa 1/m", "R m", "rms mm", "s_r mm", "outl")


def calibration_run_available() -> bool:
    try:
        return importlib.util.find_spec("core.calibration_run") is not None
    except (ImportError, ValueError):
        return False


# ---- the plan ----------------------------------------------------------------------------------

def parse_numbers(text: str, what: str) -> tuple[float, ...]:
    """'6, 10' -> (6.0, 10.0); ValueError with a message for the operator."""
    parts = [t for t in text.replace(";", ",").replace(" ", ",").split(",") if t]
    try:
        values = tuple(float(t) for t in parts)
    except ValueError:
        raise ValueError(f"{what}: numbers separated by commas, got '{text}'") from None
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise ValueError(f"{what}: at least one positive number, got '{text}'")
    return values


def edited_config(cfg, speeds_cm_s: str, p_values: str, repeats: str):
    """The config with the operator's plan edits (speeds in cm/s); ValueError if one is bad."""
    speeds = tuple(sorted({v / 100.0 for v in parse_numbers(speeds_cm_s, "speeds")}))
    ps = parse_numbers(p_values, "p values")
    if any(p >= 200 for p in ps):
        raise ValueError("p values: below 200 (p = 100 drives straight)")
    if len({p for p in ps if p != 100}) < 2:  # a table needs two curvatures per speed
        raise ValueError("p values: at least two other than 100")
    try:
        n = int(repeats)
    except ValueError:
        raise ValueError(f"repeats: a whole number, got '{repeats}'") from None
    if not 1 <= n <= 10:
        raise ValueError("repeats: 1 to 10")
    cal = dataclasses.replace(cfg.calibration, speeds_mps=speeds, p_values=ps, repeats=n)
    return dataclasses.replace(cfg, calibration=cal)


def duration_text(seconds: float) -> str:
    minutes = int(round(seconds / 60.0))
    return f"{minutes // 60} h {minutes % 60:02d} min" if minutes >= 60 else f"{minutes} min"


def plan_text(cal_cfg, drives=None, kappa_range=None) -> str:
    """The plan in a few short lines: drives and duration, speeds, repeats, p values (with the
    extension to the library's curvatures), drive length, floor."""
    from core.calibration_run import SETTLE_S

    speeds = ", ".join(f"{v * 100:g}" for v in cal_cfg.speeds_mps)
    if drives is None:
        planned = sorted(cal_cfg.p_values)
        n = len(cal_cfg.speeds_mps) * len(planned) * cal_cfg.repeats
        head = f"[b]Plan[/b]  {n} drives"
    else:
        planned = sorted({d.p for d in drives})
        n = len(drives)
        driving_s = sum(d.duration_s + SETTLE_S for d in drives)
        head = f"[b]Plan[/b]  {n} drives, about {duration_text(driving_s)} of driving"
    repeats = f"{cal_cfg.repeats} repeat{'s' if cal_cfg.repeats != 1 else ''}"
    lines = [head, f" speeds {speeds} cm/s, {repeats}",
             f" p {', '.join(f'{p:g}' for p in planned)}"]
    added = [p for p in planned if p not in cal_cfg.p_values]
    if kappa_range is not None:
        extra = f"+{', '.join(f'{p:g}' for p in added)}" if added else "nothing added"
        lines.append(f"   ({extra} for the library's curvature "
                     f"{kappa_range[0]:+.2f}..{kappa_range[1]:+.2f} 1/m)")
    lines += [f" each >= {cal_cfg.min_heading_change_rad:.1f} rad and >= "
              f"{cal_cfg.min_path_length_m:.1f} m, plus moving the dozer",
              f" floor E {cal_cfg.floor_min_e_m:g}..{cal_cfg.floor_max_e_m:g} m, "
              f"N {cal_cfg.floor_min_n_m:g}..{cal_cfg.floor_max_n_m:g} m"]
    return "\n".join(lines)


def default_name(choices) -> str:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    where = f"sim-{choices.sim_profile}" if choices.simulated else choices.source
    return f"{where}-{stamp}"


# ---- plots -------------------------------------------------------------------------------------

def curve_series(cal, samples: int = 120) -> list[Series]:
    """Points, PCHIP and spline of every speed table (values from core.calibration)."""
    out = []
    for i, c in enumerate(cal.curves):
        col = COLOURS[i % len(COLOURS)]
        k0, k1 = c.kappa_range
        grid = [k0 + (k1 - k0) * j / (samples - 1) for j in range(samples)]
        v = f"{c.speed_mps * 100:.0f}cm/s"
        out.append(Series(grid, [float(p) for p in c.p_of_kappa(grid)], f"{v} PCHIP", col, "line"))
        spline = [float(p) for p in c.spline_p_of_kappa(grid)]
        out.append(Series(grid[::3], spline[::3], f"{v} spline", col, "scatter"))
        out.append(Series([float(k) for k in c.kappas], [float(p) for p in c.ps], f"{v} points",
                          col, "marker"))
    return out


def floor_series(cal_cfg) -> Series:
    e0, e1 = cal_cfg.floor_min_e_m, cal_cfg.floor_max_e_m
    n0, n1 = cal_cfg.floor_min_n_m, cal_cfg.floor_max_n_m
    return Series([e0, e1, e1, e0, e0], [n0, n0, n1, n1, n0], "floor", "white", "line")


def fitted_circle(result, samples: int = 90) -> Series | None:
    if result.centre_e_m is None or result.centre_n_m is None or not result.radius_prism_m:
        return None
    r, ce, cn = result.radius_prism_m, result.centre_e_m, result.centre_n_m
    angles = [2 * math.pi * j / samples for j in range(samples + 1)]
    return Series([ce + r * math.cos(a) for a in angles], [cn + r * math.sin(a) for a in angles],
                  "fitted circle", "green", "line")


def fit_row(r) -> tuple[str, ...]:
    def mm(x):
        return "-" if x is None or not math.isfinite(x) else f"{x * 1e3:.2f}"

    return (f"{r.p:g}", f"{r.speed_mps * 100:.0f}", str(r.repeat), r.kind,
            f"{r.kappa_1pm:+.4f}", "-" if r.radius_prism_m is None else f"{r.radius_prism_m:.3f}",
            mm(r.residual_rms_m), mm(r.sigma_r_m), str(r.outliers))


# ---- instruments and the operator --------------------------------------------------------------

@dataclass
class Rig:
    """What the drives run on. move(prism_pose): the simulator carries the plant there itself;
    None on hardware, where the operator does."""

    source: object
    sink: object
    clock: object
    move: Callable | None
    seed: int
    close: Callable[[], None] = lambda: None


def open_rig(choices, cfg, fast: bool) -> Rig:
    """Open the simulated or real instruments for a calibration (blocking: in the worker)."""
    from core.interfaces import RealClock, VirtualClock

    if choices.simulated:
        from ..commands.calibration import simulated_instruments

        source, sink, move, seed = simulated_instruments(cfg)
        clock = VirtualClock() if fast else RealClock(choices.speed_factor)
        return Rig(source, sink, clock, move, seed)
    from ..compose import build_instruments
    from .choices import build_setup

    setup = dataclasses.replace(build_setup(choices), cfg=cfg)
    inst = build_instruments(setup, RealClock())
    return Rig(inst.source, inst.sink, RealClock(), None, choices.seed, inst.close)


@dataclass
class RepositionRequest:
    """Handed from the worker to the dialog: where the dozer goes, and the operator's answer."""

    drive: int  # 1-based
    drives: int
    p: float
    speed_mps: float
    pose: tuple[float, float, float]  # prism E [m], N [m], heading [rad]
    answered: threading.Event = field(default_factory=threading.Event)
    go_on: bool = False

    def answer(self, go_on: bool) -> None:
        self.go_on = bool(go_on)
        self.answered.set()


class RepositionDialog(ModalScreen[bool]):
    """Asks the operator to carry the dozer to a drive's start pose: Enter done, Esc abort."""

    BINDINGS = [Binding("enter", "done", "Done, drive"), Binding("escape", "abort", "Abort")]

    DEFAULT_CSS = """
    RepositionDialog { align: center middle; }
    RepositionDialog #box { width: 64; max-width: 100%; height: auto; border: thick $warning;
                            background: $surface; padding: 0 1; }
    """

    def __init__(self, request: RepositionRequest) -> None:
        super().__init__()
        self.request = request

    def compose(self) -> ComposeResult:
        r = self.request
        e, n, heading = r.pose
        yield Static(
            f"[b]Drive {r.drive} of {r.drives}[/b]: p = {r.p:g} at {r.speed_mps * 100:.0f} cm/s\n\n"
            f"Put the dozer with its prism at\n  [b]E = {e:.2f} m, N = {n:.2f} m, heading "
            f"{math.degrees(heading):.0f} deg[/b]\n  (heading 0 = +E, counter-clockwise)\n"
            f"and make sure the total station has locked onto the prism.\n\n"
            f"[b]Enter[/b] when done (the drive starts)   [b]Esc[/b] to abort the calibration",
            id="box", markup=True)

    def action_done(self) -> None:
        self.dismiss(True)

    def action_abort(self) -> None:
        self.dismiss(False)


# ---- the screen ----------------------------------------------------------------------------------

class CalibrationScreen(Screen):
    BINDINGS = [Binding("r", "run", "Run"), Binding("x", "abort", "Abort"),
                Binding("s", "save", "Accept"), Binding("d", "discard", "Discard"),
                Binding("a", "accept", "Use lib."), Binding("v", "next_view", "View"),
                Binding("g", "reload", "Reload", show=False)]

    AUTO_FOCUS = "#run"

    DEFAULT_CSS = """
    CalibrationScreen #left { width: 38; }
    CalibrationScreen #plan { height: auto; padding: 0 1; }
    CalibrationScreen .row { height: 1; }
    CalibrationScreen .row Label { width: 14; padding: 0 1; }
    CalibrationScreen .row Input { width: 1fr; }
    CalibrationScreen .row Select { width: 1fr; }
    CalibrationScreen .row Button { width: 1fr; margin: 0 1 0 0; }
    CalibrationScreen #plan-error { height: auto; padding: 0 1; color: $error; display: none; }
    CalibrationScreen #plan-error.-shown { display: block; }
    CalibrationScreen #library { height: auto; max-height: 8; min-height: 3; }
    CalibrationScreen #note { height: auto; padding: 0 1; color: $text-muted; }
    CalibrationScreen #current { height: auto; padding: 0 1; }
    CalibrationScreen .head { padding: 0 1; margin-top: 1; }
    CalibrationScreen #status { height: auto; max-height: 3; padding: 0 1; }
    CalibrationScreen .bar { height: 1; }
    CalibrationScreen .bar Label { width: 8; padding: 0 1; }
    CalibrationScreen #views { width: 1fr; height: 1fr; }
    CalibrationScreen #live { width: 1fr; height: 1fr; min-height: 6; }
    CalibrationScreen #fits { width: 1fr; height: 8; }
    CalibrationScreen TabPane { padding: 0; }
    CalibrationScreen #report-box { height: 1fr; }
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.selected = None  # Calibration highlighted in the library
        self.selected_ref = ""
        self.result = None  # the new Calibration, until accepted or discarded
        self.running = False
        self.last_error = ""
        self.last_rig: Rig | None = None  # the instruments of the last run (tests look at it)
        self.progress_messages = 0
        self._abort = threading.Event()
        self._request: RepositionRequest | None = None
        self._dialog: RepositionDialog | None = None
        self.live_xy: list = []
        self._live_drive = 0
        self._live_dirty = False
        self._live_result = None  # the running drive's fit, drawn as a circle
        self._cfg = None  # the config with the plan edits, None while an edit is invalid
        self._kappa_cache: tuple[str, tuple[float, float]] | None = None
        self._plan_kr: tuple[float, float] | None = None

    def compose(self) -> ComposeResult:
        ascii = self.app.choices.ascii
        with Horizontal():
            with VerticalScroll(id="left"):
                yield Static("", id="plan", markup=True)
                with Horizontal(classes="row"):
                    yield Label("speeds cm/s")
                    yield Input(id="speeds", compact=True)
                with Horizontal(classes="row"):
                    yield Label("p values %")
                    yield Input(id="ps", compact=True)
                with Horizontal(classes="row"):
                    yield Label("repeats")
                    yield Input(id="repeats", compact=True, type="integer")
                yield Checkbox("extend p to the library", True, id="extend", compact=True)
                yield Checkbox("ask before each drive", False, id="ask", compact=True)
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
                with Horizontal(classes="row"):
                    yield Label("name")
                    yield Input(id="name", compact=True, placeholder="after a run")
                with Horizontal(classes="row"):
                    yield Button("Accept (s)", id="save", compact=True, variant="success",
                                 disabled=True)
                    yield Button("Discard (d)", id="discard", compact=True, disabled=True)
                yield Static("[b]Library[/b] (enter shows, a uses it)", classes="head",
                             markup=True)
                yield OptionList(id="library", compact=True)
                yield Static("", id="current")
                yield Static("", id="note")
            with TabbedContent(id="views"):
                with TabPane("Curves", id="tab-curves"):
                    yield PlotView(ascii=ascii, title="p [%] over curvature [1/m]", id="plot")
                with TabPane("Run", id="tab-run"):
                    yield Static("not started: press r to run the plan", id="status")
                    with Horizontal(classes="bar"):
                        yield Label("drive")
                        yield ProgressBar(total=100, show_eta=False, id="drive-bar")
                    with Horizontal(classes="bar"):
                        yield Label("total")
                        yield ProgressBar(total=100, show_eta=False, id="total-bar")
                    yield PlotView(ascii=ascii, title="drive: prism (E, N) [m]",
                                   equal_aspect=True, id="live")
                    yield DataTable(id="fits", zebra_stripes=True, cursor_type="row")
                with TabPane("Report", id="tab-report"):
                    with ScrollableContainer(id="report-box"):
                        yield TextPanel("no calibration yet", id="report")
        yield Footer()

    def on_mount(self) -> None:
        ch = self.app.choices
        self.query_one("#fits", DataTable).add_columns(*FIT_COLUMNS)
        clock = self.query_one("#clock", Select)
        from .choices import SPEED_FACTORS

        clock.set_options([("as fast as possible", FAST)]
                          + [(f"real time x{f:g}", f) for f in SPEED_FACTORS])
        clock.value = FAST
        try:
            from .choices import build_config

            cal = build_config(ch).calibration
            self.query_one("#speeds", Input).value = ", ".join(f"{v * 100:g}"
                                                               for v in cal.speeds_mps)
            self.query_one("#ps", Input).value = ", ".join(f"{p:g}" for p in cal.p_values)
            self.query_one("#repeats", Input).value = str(cal.repeats)
        except Exception as exc:
            self.query_one("#plan", Static).update(f"plan unavailable: {exc}")
        available = calibration_run_available()
        self.query_one("#run", Button).disabled = not available
        self.query_one("#note", Static).update(
            "" if available else "calibration drives are not available in this version")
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
        self._abort.set()  # the worker stops the tracks at its next poll
        if self._request is not None:
            self._request.answer(False)

    # ---- the plan ------------------------------------------------------------------------------

    def _refresh_source(self) -> None:
        """Real instruments: the operator always carries the dozer; the clock is the wall's."""
        sim = self.app.choices.simulated
        ask = self.query_one("#ask", Checkbox)
        if not sim:
            ask.value = True
        ask.disabled = not sim or self.running
        self.query_one("#clock-row").display = sim

    def _kappa_range(self) -> tuple[float, float] | None:
        """Curvatures of the trajectory library (built-ins and the chosen trajectory)."""
        from core.calibration_run import trajectory_kappa_range
        from core.trajectory import builtin_names, load_trajectory

        ch = self.app.choices
        key = f"{ch.trajectory}|{id(ch.trajectory_obj)}"
        if self._kappa_cache is None or self._kappa_cache[0] != key:
            trajs = [load_trajectory(n) for n in builtin_names()]
            try:
                trajs.append(ch.trajectory_obj if ch.trajectory_obj is not None
                             else load_trajectory(ch.trajectory))
            except Exception:
                pass  # a bad trajectory choice is reported on its own screen
            self._kappa_cache = (key, trajectory_kappa_range(trajs))
        return self._kappa_cache[1]

    def _refresh_plan(self) -> None:
        from core.calibration_run import plan_calibration

        from .choices import build_config

        plan, error = self.query_one("#plan", Static), self.query_one("#plan-error", Static)
        try:
            cfg = edited_config(build_config(self.app.choices),
                                self.query_one("#speeds", Input).value,
                                self.query_one("#ps", Input).value,
                                self.query_one("#repeats", Input).value)
            kr = self._kappa_range() if self.query_one("#extend", Checkbox).value else None
            drives = plan_calibration(cfg, kr)
        except Exception as exc:
            self._cfg = None
            error.update(str(exc))
            error.add_class("-shown")
            return
        self._cfg, self._plan_kr = cfg, kr
        error.update("")
        error.remove_class("-shown")
        plan.update(plan_text(cfg.calibration, drives, kr))
        floor = floor_series(cfg.calibration)
        if not self.running and not self.live_xy:
            self.query_one("#live", PlotView).set_series([floor])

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
        ch = self.app.choices
        clock_choice = self.query_one("#clock", Select).value
        fast = ch.simulated and clock_choice == FAST
        if ch.simulated and not fast:  # "real time xF" here, whatever the Connect screen says
            ch = dataclasses.replace(ch, speed_factor=float(clock_choice))
        ask = self.query_one("#ask", Checkbox).value or not ch.simulated
        self._set_running(True)
        self._abort.clear()
        self.live_xy, self._live_drive, self._live_dirty = [], 0, True
        self.progress_messages = 0
        self.query_one("#fits", DataTable).clear()
        self.query_one("#drive-bar", ProgressBar).update(progress=0)
        self.query_one("#total-bar", ProgressBar).update(progress=0)
        self.query_one("#status", Static).update("opening the instruments ...")
        self.query_one("#views", TabbedContent).active = "tab-run"
        self.query_one("#abort", Button).focus()  # enter or x aborts
        # the worker gets its own copy of the choices: the screens may change them meanwhile
        self._calibrate(dataclasses.replace(ch), self._cfg, self._plan_kr, fast, ask,
                        default_name(ch))

    def _set_running(self, running: bool) -> None:
        self.running = running
        self.query_one("#run", Button).disabled = running or not calibration_run_available()
        self.query_one("#abort", Button).disabled = not running
        for sel in ("#speeds", "#ps", "#repeats", "#extend", "#clock"):
            self.query_one(sel).disabled = running
        self._refresh_source()
        self._set_result_buttons()

    def _set_result_buttons(self) -> None:
        pending = self.result is not None and not self.running
        self.query_one("#save", Button).disabled = not pending
        self.query_one("#discard", Button).disabled = not pending

    def emergency_stop(self) -> None:
        """ctrl+e during a calibration: the tracks stop now (not at the worker's next check),
        then the calibration ends."""
        rig = self.last_rig
        if rig is not None:
            try:
                rig.sink.stop_tracks(rig.clock.now())
            except Exception:  # the worker's own stop follows in its finally
                pass
        self.action_abort()

    def action_abort(self) -> None:
        if not self.running:
            self.notify("no calibration is running", severity="warning")
            return
        self._abort.set()
        if self._request is not None:
            self._request.answer(False)
        self.query_one("#status", Static).update("aborting: stopping the tracks ...")

    @work(thread=True, exclusive=True, exit_on_error=False, group="calibration",
          description="calibration drives")
    def _calibrate(self, choices, cfg, kappa_range, fast: bool, ask: bool, name: str) -> None:
        from core.calibration_run import plan_calibration, run_calibration
        from core.interfaces import DozerError

        worker = get_current_worker()
        abort = self._abort

        def should_stop() -> bool:
            return abort.is_set() or worker.is_cancelled

        last_post = [-math.inf]
        held: list[dict] = []  # the newest update the throttle held back

        def progress(info: dict) -> None:
            now = time.monotonic()
            if "result" in info and held:
                # the drive's last positions, so a drive shorter than the throttle is drawn too
                self.post_message(CalibrationProgress(held.pop()))
            if "result" in info or now - last_post[0] >= PROGRESS_PERIOD_S:
                last_post[0] = now
                held.clear()
                self.post_message(CalibrationProgress(info))
            else:
                held[:] = [info]

        plan = plan_calibration(cfg, kappa_range)  # the one run_calibration drives
        try:
            rig = open_rig(choices, cfg, fast)
        except Exception as exc:
            self.post_message(CalibrationFinished(None, f"cannot open the instruments: {exc}"))
            return
        self.last_rig = rig
        reposition = rig.move
        if ask or reposition is None:
            calls = iter(plan)

            def reposition(pose) -> None:
                self._ask_operator(next(calls), len(plan), pose, rig.move, should_stop)

        try:
            cal = run_calibration(cfg, rig.source, rig.sink, rig.clock, reposition, name,
                                  kappa_range=kappa_range, progress=progress,
                                  should_stop=should_stop, seed=rig.seed)
        except DozerError as exc:
            self.post_message(CalibrationFinished(None, str(exc), aborted=should_stop()))
        except Exception as exc:  # a bug or a driver fault: the tracks were stopped by finally
            self.post_message(CalibrationFinished(None, f"calibration failed: {exc!r}"))
        else:
            self.post_message(CalibrationFinished(cal))
        finally:
            rig.close()

    def _ask_operator(self, drive, drives: int, pose, move, should_stop) -> None:
        """Worker thread: wait until the operator has put the dozer at `pose` (or aborted)."""
        from core.interfaces import DozerError

        req = RepositionRequest(drive.index + 1, drives, drive.p, drive.speed_mps, tuple(pose))
        self.post_message(RepositionRequested(req))
        while not req.answered.wait(0.1):
            if should_stop():
                break
        if not req.go_on:
            self._abort.set()
            raise DozerError(f"calibration aborted before drive {req.drive} of {drives}: the "
                             f"dozer was not put at its start pose; tracks stopped")
        if move is not None:
            move(pose)  # simulator rehearsal: the plant is carried there as the operator said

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
        self.query_one("#total-bar", ProgressBar).update(
            progress=100.0 * float(info.get("total_fraction", 0.0)))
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
        series = [floor_series(self._cfg.calibration)]
        if self.live_xy:
            series.append(Series([p[0] for p in self.live_xy], [p[1] for p in self.live_xy],
                                 f"drive {self._live_drive}", "cyan", "scatter"))
        circle = fitted_circle(self._live_result) if self._live_result is not None else None
        if circle is not None:
            series.append(circle)
        self.query_one("#live", PlotView).set_series(series)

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

    def _show_calibration(self, cal) -> None:
        from core.calibration import format_calibration

        self.query_one("#plot", PlotView).set_series(
            curve_series(cal), title=f"'{cal.name}': p [%] over curvature [1/m]")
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
        self._save(cal, self.app.choices.sessions_dir)

    @work(thread=True, exclusive=True, exit_on_error=False, group="calibration-save")
    def _save(self, cal, sessions_dir) -> None:
        from ..commands.calibration import save_with_figure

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
        self.notify(f"saved {message.path} (and .png); the next lap session uses it")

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

    def _use(self, cal, ref: str) -> None:
        """Make it the calibration of the next lap session (choices -> Setup)."""
        ch = self.app.choices
        ch.calibration, ch.calibration_ref = cal, ref
        self._show_current()
        warning = self._coverage_warning(cal)
        if warning:
            self.notify(warning, severity="warning", timeout=10)

    def _coverage_warning(self, cal) -> str:
        if cal is None:
            return ""
        from core.calibration import CalibrationError

        ch = self.app.choices
        try:
            from core.trajectory import load_trajectory

            traj = ch.trajectory_obj if ch.trajectory_obj is not None \
                else load_trajectory(ch.trajectory)
            k = traj.points(0.05)["curvature_1pm"]
            cal.check_covers(float(k.min()), float(k.max()), ch.speed_mps,
                             needed_by=f"trajectory '{traj.name}'")
        except CalibrationError as exc:
            return str(exc)
        except Exception:
            return ""
        return ""

    def _show_current(self) -> None:
        ch = self.app.choices
        self.query_one("#current", Static).update(
            f"in use: {ch.calibration_ref or 'none (ideal eq. 9, effective gauge)'}")

    def action_reload(self) -> None:
        lib = self.query_one("#library", OptionList)
        lib.clear_options()
        lib.add_option(Option("none: ideal eq. (9)", id=NONE_ID))
        try:
            from core.calibration import list_library
        except ImportError:
            self.query_one("#note", Static).update("calibrations are not available yet")
            return
        for name in list_library(self.app.choices.sessions_dir):
            lib.add_option(Option(name, id=name))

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
            from core.calibration import load_calibration, resolve_calibration

            path = resolve_calibration(name, self.app.choices.sessions_dir)
            cal = load_calibration(path)
        except Exception as exc:
            plot.set_series([], message=f"cannot load {name}: {exc}")
            self.selected = None
            return
        self.selected, self.selected_ref = cal, str(path)
        self._show_calibration(cal)

    def action_accept(self) -> None:
        lib = self.query_one("#library", OptionList)
        if lib.highlighted is None:
            self.notify("highlight a calibration in the library first", severity="warning")
            return
        self._use(self.selected, self.selected_ref)
        self.notify(f"calibration for the laps: {self.selected_ref or 'none (ideal eq. 9)'}")

    def action_next_view(self) -> None:
        tabs = self.query_one("#views", TabbedContent)
        order = ["tab-curves", "tab-run", "tab-report"]
        tabs.active = order[(order.index(tabs.active) + 1) % len(order)] \
            if tabs.active in order else order[0]
