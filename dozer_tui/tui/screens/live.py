"""Live: start / stop, the numbers of the running lap (5 Hz), the track map and the lateral
deviation (redrawn about 1.5 times a second), and warnings that stand out. During a run both
wait for the quiet slot just after a control cycle (see TICK_S).

Everything comes from `Runner.snapshot()`, polled with timers; the control thread never waits on
this screen.
"""

from __future__ import annotations

import time

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.screen import Screen
from textual.widgets import Static

# AFTER_CYCLE_SLOT_S: importable from here as before
from ..quiet import AFTER_CYCLE_SLOT_S, MAX_DEFER_S, in_quiet_slot  # noqa: F401
from ..widgets.footer import KeysFooter
from ..widgets.panels import LiveNumbers, StatusBar, WarningLine
from ..widgets.plot import PlotView, Series

NUMBERS_PERIOD_S = 0.2  # 5 Hz
PLOT_PERIOD_S = 0.7  # about 1.5 Hz
# While a run is active the redraws wait for the quiet time just after a control cycle
# (dozer_tui.tui.quiet), so a redraw holding the GIL never lands on the control thread's wake-up. A
# tick shorter than the slot sees every slot; without cycles (lost lock, stale data) the redraws
# go ahead after MAX_DEFER_S.
TICK_S = 0.02


class LiveScreen(Screen):
    BINDINGS = [Binding("s", "start", "Start"), Binding("x", "stop", "Stop")]

    DEFAULT_CSS = """
    LiveScreen #body { height: 1fr; }
    LiveScreen #left { width: 30; }
    LiveScreen #settings { height: auto; padding: 0 1; color: $text-muted; }
    LiveScreen #settings.-hidden { display: none; }
    LiveScreen #map { height: 3fr; }
    LiveScreen #dev { height: 2fr; }
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._ref: tuple[list, list] | None = None
        self._ref_runner = None
        self._settings_shown: str | None = None
        self.plot_updates = 0

    def compose(self) -> ComposeResult:
        ascii = self.app.options.ascii
        yield WarningLine("", id="warn")
        # the whole width: under the numbers it was cut at 80x24 once a run had filled them
        yield Static("", id="settings")
        with Horizontal(id="body"):
            with Vertical(id="left"):
                yield LiveNumbers(id="numbers")
            with Vertical(id="plots"):
                yield PlotView(ascii=ascii, title="track (E, N) [m]", equal_aspect=True, id="map")
                yield PlotView(ascii=ascii, title="lateral deviation [mm] over time [s]",
                               short_title="dev. [mm] / t [s]", sticky_y=True, id="dev")
        yield StatusBar(id="status-bar")
        yield KeysFooter()

    def on_mount(self) -> None:
        self._numbers_due = self._plots_due = 0.0
        self._plot_turn = "dev"  # the plot redrawn last: the map comes first
        self.set_interval(TICK_S, self._tick)
        self.refresh_numbers()

    def _tick(self) -> None:
        if not self.is_current:  # hidden: on_screen_resume catches up (and at the app's exit
            return               # the widgets of a screen in the background are gone first)
        now = time.monotonic()
        due = [k for k, t in (("numbers", self._numbers_due), ("plots", self._plots_due))
               if now >= t]
        if not due:
            return
        first_due = min(self._numbers_due, self._plots_due)
        if now - first_due < MAX_DEFER_S and not self._in_quiet_slot():
            return
        if "numbers" in due:
            self._numbers_due = now + NUMBERS_PERIOD_S
            self.refresh_numbers()
        if "plots" in due:
            # one plot per slot, the two in turn: a slot then holds one plotext build (tens of
            # ms), not two, and each plot still redraws every PLOT_PERIOD_S
            self._plots_due = now + PLOT_PERIOD_S / 2
            self._plot_turn = "dev" if self._plot_turn == "map" else "map"
            self.refresh_plots((self._plot_turn,))

    def _in_quiet_slot(self) -> bool:
        """No run active, or the last control cycle ended less than a slot ago (wall time)."""
        runner = self.app.runner
        return runner is None or not self.app.run_active or in_quiet_slot(runner)

    def on_screen_resume(self) -> None:
        self.refresh_numbers()
        self.refresh_plots()

    # ---- actions ---------------------------------------------------------------------------

    def action_start(self) -> None:
        self.app.start_run()

    def action_stop(self) -> None:
        self.app.stop_run()

    # ---- polling ---------------------------------------------------------------------------

    def refresh_numbers(self) -> None:
        app = self.app
        runner = app.runner
        warn = self.query_one("#warn", WarningLine)
        shown = self.query_one("#settings", Static)
        shown.set_class(app.run_active, "-hidden")  # the next run's settings, between runs
        settings = "next run: " + app.options.describe()
        if settings != self._settings_shown:  # an update is a layout pass: only on a change
            self._settings_shown = settings
            shown.update(settings)
        if runner is None:
            self.query_one("#numbers", LiveNumbers).show(None)
            warn.show(app.last_status or "idle: press s to start, ctrl+e is the emergency stop",
                      alarm=False)
            return
        snap = runner.snapshot()
        self.query_one("#numbers", LiveNumbers).show(snap, length_m=runner.traj.length_m)
        warnings = list(snap.warnings)
        if snap.phase == "running" and self._behind(snap):
            warnings.append(f"the simulation runs at {snap.effective_factor:.1f}x, below the chosen "
                            f"{snap.speed_factor:g}x: the host cannot keep up (the control is not "
                            "affected, the run only takes longer); a lower factor is steadier (F2)")
        if warnings:
            warn.show(" | ".join(warnings), alarm=True)
        elif snap.phase in ("completed", "stopped", "aborted"):
            warn.show(f"{snap.phase}: {snap.reason}", alarm=snap.phase == "aborted")
        else:
            warn.show(self.header_text(snap, list(app.progress_lines)), alarm=False)

    @classmethod
    def header_text(cls, snap, progress: list[str]) -> str:
        """The run's status first (phase, lap, the simulation's pace), the keys next, and only
        then, before the lap has begun, the newest note of opening the run: a long note (a
        damaged session folder's) is cut at the end, never the status (in full: F8)."""
        head = (f"{snap.phase}: lap {max(snap.lap, 1)} of {snap.laps_total}"
                f"{cls._factor_text(snap)}  x stop, ^e e-stop")
        if progress and snap.phase != "running":
            head += f" | {progress[-1]}"
        return head

    @staticmethod
    def _factor_text(snap) -> str:
        """The paced simulation's effective factor against its maximum ("" on real time); a
        measured pace at or above the maximum (the pacing holds it there: what is above is
        the measurement's jitter) reads as the maximum."""
        if snap.effective_factor is None or snap.speed_factor is None:
            return ""
        if round(snap.effective_factor, 1) >= snap.speed_factor:
            return f" | sim {snap.speed_factor:g}x"
        return f" | sim {snap.effective_factor:.1f}x of {snap.speed_factor:g}x"

    @staticmethod
    def _behind(snap) -> bool:
        """A paced simulation well below its chosen factor (after the first seconds)."""
        return (snap.effective_factor is not None and snap.speed_factor is not None
                and snap.t_s > 5.0 and snap.effective_factor < 0.7 * snap.speed_factor)

    def _chosen_trajectory(self):
        """The trajectory chosen on its screen if no run is active and it is not the last run's
        (then the old run's map is stale), else None."""
        app, runner = self.app, self.app.runner
        chosen = app.options.trajectory_obj
        if app.run_active or chosen is None or chosen is runner.traj:
            return None
        same = chosen.name == runner.traj.name and chosen.length_m == runner.traj.length_m
        return None if same else chosen

    def refresh_plots(self, parts: tuple[str, ...] = ("map", "dev")) -> None:
        """Give the plots of `parts` ("map", "dev") the newest data."""
        runner = self.app.runner
        if runner is None or not self.is_current:
            return
        chosen = self._chosen_trajectory()
        if chosen is not None:  # the next run's shape, without the old run's path and trace
            pts = chosen.points(0.05)
            self.query_one("#map", PlotView).set_series(
                [Series([float(v) for v in pts["e_m"]], [float(v) for v in pts["n_m"]],
                        "reference", "blue", "line")])
            self.query_one("#dev", PlotView).set_series(
                [], message=f"'{chosen.name}' chosen: press s to start")
            self._ref_runner = None
            return
        snap = runner.snapshot()
        if self._ref_runner is not runner:
            pts = runner.traj.points(0.05)
            self._ref = ([float(v) for v in pts["e_m"]], [float(v) for v in pts["n_m"]])
            self._ref_runner = runner
        if "map" in parts:
            series = [Series(*self._ref, "reference", "blue", "line")]
            if snap.path_e:
                series.append(Series(snap.path_e, snap.path_n, "driven", "red", "line"))
                if snap.dozer_pose is not None:
                    pos = ([snap.dozer_pose[0]], [snap.dozer_pose[1]])
                else:
                    pos = ([snap.path_e[-1]], [snap.path_n[-1]])
                series.append(Series(*pos, "dozer", "green", "marker"))
            self.query_one("#map", PlotView).set_series(series)
        dev = self.query_one("#dev", PlotView)
        if "dev" in parts and snap.dev_t:
            dev.set_series([Series(snap.dev_t, snap.dev_mm, "", "red", "line")])
        self.plot_updates += 1
