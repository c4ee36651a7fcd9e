"""Calibration: the plan of the circle drives, the saved calibrations of the library, and the
chosen one's p(kappa) plot (table points, Hermite PCHIP and cubic-spline curves per speed)."""

from __future__ import annotations

import importlib.util

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.screen import Screen
from textual.widgets import Button, Footer, OptionList, Static
from textual.widgets.option_list import Option

from ..widgets.plot import PlotView, Series

COLOURS = ("red", "blue", "green", "magenta", "cyan")
NONE_ID = "__none__"


def calibration_run_available() -> bool:
    try:
        return importlib.util.find_spec("core.calibration_run") is not None
    except (ImportError, ValueError):
        return False


def plan_text(cal_cfg) -> str:
    speeds = ", ".join(f"{v * 100:.0f}" for v in cal_cfg.speeds_mps)
    ps = ", ".join(f"{p:g}" for p in cal_cfg.p_values)
    n = len(cal_cfg.speeds_mps) * len(cal_cfg.p_values) * cal_cfg.repeats
    return (f"[b]Plan[/b]  speeds {speeds} cm/s\n  p {ps}\n"
            f"  {cal_cfg.repeats} repeats: {n} drives, "
            f"each >= {cal_cfg.min_heading_change_rad:.1f} rad and >= "
            f"{cal_cfg.min_path_length_m:.1f} m\n  floor E {cal_cfg.floor_min_e_m:g}..."
            f"{cal_cfg.floor_max_e_m:g} m, N {cal_cfg.floor_min_n_m:g}..."
            f"{cal_cfg.floor_max_n_m:g} m")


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


class CalibrationScreen(Screen):
    BINDINGS = [Binding("a", "accept", "Use selected"), Binding("g", "reload", "Reload")]

    DEFAULT_CSS = """
    CalibrationScreen #left { width: 40; }
    CalibrationScreen #plan { height: auto; padding: 0 1; }
    CalibrationScreen #library { height: 1fr; min-height: 4; }
    CalibrationScreen #note { height: auto; padding: 0 1; color: $text-muted; }
    CalibrationScreen #current { height: auto; padding: 0 1; }
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.selected = None  # Calibration shown in the plot
        self.selected_ref = ""

    def compose(self) -> ComposeResult:
        with Horizontal():
            with VerticalScroll(id="left"):
                yield Static("", id="plan", markup=True)
                yield Static("[b]Library[/b] (enter shows, a uses it)", markup=True)
                yield OptionList(id="library", compact=True)
                yield Static("", id="current")
                yield Button("Run calibration drives", id="run", disabled=True, compact=True)
                yield Static("", id="note")
            with Vertical():
                yield PlotView(ascii=self.app.choices.ascii,
                               title="p [%] over curvature [1/m]", id="plot")
        yield Footer()

    def on_mount(self) -> None:
        try:
            from .choices import build_config

            plan = plan_text(build_config(self.app.choices).calibration)
            self.query_one("#plan", Static).update(plan)
        except Exception as exc:
            self.query_one("#plan", Static).update(f"plan unavailable: {exc}")
        available = calibration_run_available()
        self.query_one("#run", Button).disabled = not available
        self.query_one("#note", Static).update(
            "calibration drives: use `dozer-tui --batch --calibrate` for now"
            if not available else "")
        self.action_reload()
        self._show_current()

    def on_screen_resume(self) -> None:
        self._show_current()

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
        plot.set_series(curve_series(cal), title=f"'{cal.name}': p [%] over curvature [1/m]")

    @on(Button.Pressed, "#run")
    def _run(self) -> None:
        self.notify("core.calibration_run exists, but the TUI is not wired to it yet; use "
                    "`dozer-tui --batch --calibrate`", severity="warning")

    def action_accept(self) -> None:
        ch = self.app.choices
        lib = self.query_one("#library", OptionList)
        if lib.highlighted is None:
            self.notify("highlight a calibration first", severity="warning")
            return
        ch.calibration, ch.calibration_ref = self.selected, self.selected_ref
        self._show_current()
        self.notify(f"calibration: {self.selected_ref or 'none (ideal eq. 9)'}")
