"""The Textual app: screens, app-wide keys (emergency stop on every screen), the run's life cycle,
and the one safe stop that keys, quitting and signals (SIGINT, SIGTERM, SIGHUP) all go through.

Threads: the runner owns its control thread (`Runner.start_thread`); opening instruments and the
session happens in a thread worker; the UI polls `Runner.snapshot()` and notices the end of the
run itself, so the control thread never calls into Textual. A calibration is a
`services.CalibrationJob` in a thread of its own, held here so that every stop reaches it.
"""

from __future__ import annotations

import asyncio
import logging
import os
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from textual import work
from textual.app import App
from textual.binding import Binding

from core.interfaces import Clock, PacedClock, RealClock
from core.session import SessionWriter
from core.session.log import LogEntry, LogTap
from dozer_tui.assembly import prepare_run
from dozer_tui.instruments import Instruments
from dozer_tui.options import RunOptions, Setup, setup_for_screens
from dozer_tui.services import CalibrationJob

from .messages import RunFailedToStart, RunFinished, RunStarted
from .quiet import QuietCollector
from .screens.calibration import CalibrationScreen
from .screens.connect import ConnectScreen
from .screens.help import HelpScreen
from .screens.live import LiveScreen
from .screens.message_log import MessageLogScreen
from .screens.quit_dialog import QuitDialog
from .screens.sessions import SessionsScreen
from .screens.summary import SummaryScreen
from .screens.trajectory import TrajectoryScreen

if TYPE_CHECKING:
    from core.runner import Runner

SAFE_STOP_WAIT_S = 15.0
# While the app runs, a thread that wants the GIL gets it within this time (Python's default is
# 5 ms): the control loop, woken for its cycle, then does not wait for a redraw's next switch
# point. Measured with the Live screen at 10 Hz in real time (bench --only tui): p99 lateness
# 18 ms at 5 ms, 6 ms at 1 ms, against 5 ms without a UI.
UI_SWITCH_INTERVAL_S = 0.001
QUIET_TICK_S = 0.02  # how often the run's garbage collections look for a quiet slot (.quiet)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


@dataclass
class RunContext:
    runner: Runner
    writer: SessionWriter
    inst: Instruments
    setup: Setup
    end_posted: bool = False
    closed: bool = False

    @property
    def session_path(self) -> Path:
        return Path(self.writer.path)


def outside_multiplexer() -> bool:
    return not (os.environ.get("TMUX") or os.environ.get("STY"))


MULTIPLEXER_WARNING = ("dozer-tui is not running inside tmux or screen: a dropped SSH connection "
                       "will stop the run (tracks stopped, session closed as aborted). "
                       "Start it as `tmux new -s dozer dozer-tui` to keep runs alive.")


class DozerApp(App):
    TITLE = "dozer-tui"
    SUB_TITLE = "lateral control of a tracked model dozer"
    ENABLE_COMMAND_PALETTE = False  # every action has a key; the footer needs the room

    # Keyboard focus, one look on every widget: the accent behind it and bold underlined text,
    # so that it reads without colour too (Textual's own marks of a compact field are a 5 %
    # lighter background). A button looks focused only when it is: the primary one is marked
    # by its bold label, not by a colour that looks like focus.
    CSS = """
    Input.-textual-compact:focus { background: $accent 45%; text-style: bold underline; }
    Input.-textual-compact.-invalid { background: $error 35%; }
    Input.-textual-compact.-invalid:focus { background: $error 60%; text-style: bold underline; }
    Select:focus > SelectCurrent { background: $accent 45%; text-style: bold underline; }
    ToggleButton:focus > .toggle--label { background: $accent 45%; color: $text;
                                          text-style: bold underline; }
    RadioSet:focus > RadioButton.-selected > .toggle--label { background: $accent 45%;
                                                               text-style: bold underline; }
    Button.-textual-compact, Button.-textual-compact.-primary,
    Button.-textual-compact.-success { background: $panel; color: $text; }
    Button.-textual-compact.-primary, Button.-textual-compact.-success { text-style: bold; }
    Button.-textual-compact:focus { background: $accent; color: $text;
                                    text-style: bold underline reverse; }
    DataTable:focus, OptionList:focus, ScrollableContainer:focus { background-tint: $accent 15%; }
    DataTable:focus > .datatable--cursor { text-style: bold underline; }
    Tabs:focus .-active { text-style: bold underline reverse; }
    """

    SCREENS = {"connect": ConnectScreen, "calibration": CalibrationScreen,
               "trajectory": TrajectoryScreen, "live": LiveScreen, "summary": SummaryScreen,
               "sessions": SessionsScreen}

    # The footer lists the screen's keys first, then the shown ones of these, pinned at the right
    # edge (widgets.footer.PINNED_ACTIONS): an 80-column footer never cuts them off.
    BINDINGS = [
        Binding("ctrl+e", "estop", "E-STOP", priority=True),
        Binding("q", "quit", "Quit"),
        Binding("f1", "help", "Help"),
        Binding("question_mark", "help", "Help", show=False),
        Binding("f8", "message_log", "Log"),
        Binding("f2", "goto('connect')", "screens", key_display="F2-F7"),
        Binding("f3", "goto('calibration')", "Calibration", show=False),
        Binding("f4", "goto('trajectory')", "Trajectory", show=False),
        Binding("f5", "goto('live')", "Live", show=False),
        Binding("f6", "goto('summary')", "Summary", show=False),
        Binding("f7", "goto('sessions')", "Sessions", show=False),
        Binding("ctrl+q", "quit", "Quit", show=False, priority=True),
        Binding("ctrl+c", "quit", "Quit", show=False, priority=True),
    ]

    def __init__(self, options: RunOptions | None = None, *, install_signals: bool = True,
                 first_screen: str = "connect", log_level: int = logging.WARNING) -> None:
        super().__init__()
        self.log_level = log_level  # the drivers' and the engine's records on the status bar
        self.options = options or RunOptions()
        self.install_signals = install_signals
        self.first_screen = first_screen
        self.run_ctx: RunContext | None = None
        self.calibration_job: CalibrationJob | None = None  # the newest, running or ended
        self.summary_path: Path | None = None
        self.compare_paths: list[Path] = []
        self.progress_lines: deque[str] = deque(maxlen=50)  # appended by the control thread
        self.last_status = ""
        # the status bar's line (widgets.panels.StatusBar polls status_serial)
        self.status_text = ""
        self.status_severity = "information"
        self.status_serial = 0
        # every message in full, newest last ((time, severity, text)): the log screen (F8)
        self.message_log: deque[tuple[str, str, str]] = deque(maxlen=1000)
        # the fields whose typed value fails its range ("Connect (F2): seed" -> why; see
        # widgets.fields): a run does not start while one fails
        self.field_errors: dict[str, str] = {}
        self.signals_received: list[str] = []
        self._signals: list[int] = []
        self._starting = threading.Event()
        self._stopping = False
        self.quiet_gc = QuietCollector()  # a run's garbage collections, after its cycles
        # Set by run_app (a real terminal) only: a signal stop ends the process even if Textual
        # cannot restore a terminal that went away. Never in tests.
        self.hard_exit_after_s: float | None = None

    # ---- state the screens read -------------------------------------------------------------

    @property
    def runner(self) -> Runner | None:
        return self.run_ctx.runner if self.run_ctx is not None else None

    @property
    def run_active(self) -> bool:
        return self.run_ctx is not None and not self.run_ctx.runner.wait(0)

    # ---- life cycle -------------------------------------------------------------------------

    def on_mount(self) -> None:
        self._switch_interval_s = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval_s, UI_SWITCH_INTERVAL_S))
        self.push_screen(self.first_screen)
        self._log_tap = LogTap(self.show_log, self.log_level)
        self.set_interval(0.2, self._watch_run)
        self.set_interval(QUIET_TICK_S, self.quiet_gc.tick)
        if self.install_signals:
            loop = asyncio.get_running_loop()
            for sig in STOP_SIGNALS:
                try:
                    loop.add_signal_handler(sig, self.on_stop_signal, sig)
                    self._signals.append(sig)
                except (ValueError, RuntimeError, NotImplementedError):
                    pass  # not the main thread, or no signals on this platform
        if outside_multiplexer():
            self.notify(MULTIPLEXER_WARNING, severity="warning", timeout=10)
        self._warm_up()

    @work(thread=True, group="warm-up", exit_on_error=False)
    def _warm_up(self) -> None:
        """Import the engine (filterpy: over a second) before the operator presses start."""
        import core.runner  # noqa: F401

    def on_unmount(self) -> None:
        sys.setswitchinterval(self._switch_interval_s)
        self._log_tap.close()
        self.quiet_gc.stop()
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            return
        for sig in self._signals:
            try:
                loop.remove_signal_handler(sig)
            except (ValueError, RuntimeError):
                pass
        self._signals.clear()

    def on_stop_signal(self, signum: int) -> None:
        """SIGINT / SIGTERM / SIGHUP: safe stop, then exit (runs on the UI loop, not in C)."""
        name = signal.Signals(signum).name
        self.signals_received.append(name)
        # the README: exit status 1 when a run did not complete, a signal's stop too
        self.run_worker(self.safe_stop(f"stopped by signal {name}", return_code=1),
                        group="safe-stop", exit_on_error=False)

    async def safe_stop(self, reason: str, return_code: int = 0, exit_app: bool = True) -> None:
        """The one way out while a run may be active: tracks stop now, the runner closes the
        session (status aborted), the instruments are released, then the app exits. `q` asks
        first (QuitDialog); a signal and ctrl+e do not."""
        if self._stopping:
            return
        self._stopping = True
        deadline = time.monotonic() + SAFE_STOP_WAIT_S
        job = self.calibration_running()
        if job is not None:
            job.emergency_stop()
            await asyncio.to_thread(job.wait, SAFE_STOP_WAIT_S)  # tracks stopped, ports released
        while self._starting.is_set() and time.monotonic() < deadline:
            await asyncio.sleep(0.02)  # instruments still opening: let that finish first
        ctx = self.run_ctx
        if ctx is not None:
            if not ctx.runner.wait(0):
                self.notify("stopping the tracks and closing the session ...", severity="warning")
                ctx.runner.estop(reason)
                done = await asyncio.to_thread(ctx.runner.wait, SAFE_STOP_WAIT_S)
                if not done:
                    self.last_status = "the control loop did not finish in time"
            res = ctx.runner.result
            if res is not None:  # what the terminal shows after exit
                self.last_status = f"run {res.status}: {res.reason}; session {ctx.session_path}"
            await self._close_instruments(ctx)
        if exit_app:
            if self.hard_exit_after_s is not None:
                self._start_exit_watchdog(return_code)
            self.exit(return_code=return_code)
        else:
            self._stopping = False

    def _start_exit_watchdog(self, return_code: int) -> None:
        """After a hang-up the terminal is gone and Textual can block for ever restoring it
        (measured: its output queue fills while the tty is dead). The session is closed by now,
        so if the process has not ended a few seconds later, end it."""
        def guard() -> None:
            time.sleep(self.hard_exit_after_s)
            os._exit(return_code)

        threading.Thread(target=guard, name="exit-watchdog", daemon=True).start()

    def ensure_stopped(self, reason: str = "the app ended") -> None:
        """After `run()` returned (even by an exception): a still-running loop is stopped."""
        job = self.calibration_running()
        if job is not None:
            job.emergency_stop()
            job.wait(SAFE_STOP_WAIT_S)
        ctx = self.run_ctx
        if ctx is None:
            return
        if not ctx.runner.wait(0):
            ctx.runner.estop(reason)
            ctx.runner.wait(SAFE_STOP_WAIT_S)
        if not ctx.closed:
            ctx.closed = True
            ctx.inst.close()

    async def _close_instruments(self, ctx: RunContext) -> None:
        if not ctx.closed:
            ctx.closed = True
            await asyncio.to_thread(ctx.inst.close)

    def notify(self, message: str, *, title: str = "", severity="information",
               timeout: float | None = None, markup: bool = True) -> None:
        """Status messages go to the status bar; only errors (the e-stop among them) also pop
        up as a toast, so that toasts never sit over the plots for what needs no attention."""
        self.status_text = str(message)
        self.status_severity = severity
        self.status_serial += 1
        self.message_log.append((time.strftime("%H:%M:%S"), severity, self.status_text))
        if severity == "error":
            super().notify(message, title=title, severity=severity, timeout=timeout,
                           markup=markup)

    def show_log(self, entry: LogEntry) -> None:
        """A record of a driver or the engine, from any thread: the status bar's line. Only
        attributes are set (the bar polls them), so the thread that logged never waits."""
        self.status_text = entry.line()
        self.status_severity = ("error" if entry.severe else
                                "warning" if entry.level == "warning" else "information")
        self.status_serial += 1

    # ---- actions ------------------------------------------------------------------------------

    def goto(self, name: str) -> None:
        if isinstance(self.screen, (HelpScreen, MessageLogScreen)):
            self.pop_screen()
        if self.screen is not self.get_screen(name):
            self.switch_screen(name)

    def action_goto(self, name: str) -> None:
        self.goto(name)

    def action_help(self) -> None:
        if isinstance(self.screen, MessageLogScreen):
            self.pop_screen()
        if not isinstance(self.screen, HelpScreen):
            self.push_screen(HelpScreen())

    def action_message_log(self) -> None:
        """F8: every message in full (the status bar shows the newest in one line)."""
        if isinstance(self.screen, HelpScreen):
            self.pop_screen()
        if not isinstance(self.screen, MessageLogScreen):
            self.push_screen(MessageLogScreen())

    def calibration_running(self) -> CalibrationJob | None:
        """The calibration job if its drives are running, else None."""
        job = self.calibration_job
        return job if job is not None and job.running else None

    def start_calibration(self, job: CalibrationJob) -> bool:
        """Start the calibration drives, unless a lap run is active or the app is closing."""
        if self._stopping or self.calibration_running() is not None:
            return False
        if self.run_active or self._starting.is_set():
            self.notify("a lap run is active: stop it first (F5, x)", severity="warning")
            return False
        self.calibration_job = job
        job.start()
        return True

    def action_estop(self) -> None:
        job = self.calibration_running()
        if job is not None:
            job.emergency_stop()
            self.last_status = "EMERGENCY STOP: tracks stopped, the calibration ends"
            self.notify(self.last_status, severity="error", timeout=8)
            return
        if not self.run_active:
            self.notify("E-STOP: no run is active", severity="warning")
            return
        self.run_ctx.runner.estop("emergency stop by the operator")
        self.last_status = "EMERGENCY STOP: tracks stopped"
        self.notify("EMERGENCY STOP: tracks stopped, the run ends", severity="error", timeout=8)

    async def action_quit(self) -> None:
        if self.run_active or self._starting.is_set() or self.calibration_running():
            if not isinstance(self.screen, QuitDialog):
                self.push_screen(QuitDialog(), callback=self._quit_answered)
        else:
            self._stopping = True  # a RunFinished still queued must not switch screens now
            self.exit()

    def _quit_answered(self, stop: bool | None) -> None:
        """The answer of the QuitDialog: a run ended by quitting exits 1 (not completed)."""
        if stop:
            self.run_worker(self.safe_stop("quit by the operator", return_code=1),
                            group="safe-stop", exit_on_error=False)

    def show_summary(self, path: Path) -> None:
        self.summary_path = Path(path)
        self.goto("summary")

    # ---- the run --------------------------------------------------------------------------------

    def start_run(self, clock: Clock | None = None) -> bool:
        """Build the setup from the options and start the run (instruments open in a worker).
        clock: the run's clock (the bench's real-time measurement); None chooses it."""
        if self._stopping:
            return False
        if self.calibration_running():
            self.last_status = "a calibration is running: finish or abort it first (F3, x)"
            self.notify(self.last_status, severity="warning")
            return False
        if self.run_active or self._starting.is_set():
            self.notify("a run is already active", severity="warning")
            return False
        if self.field_errors:
            where, why = next(iter(self.field_errors.items()))
            self.last_status = f"cannot start: {why} (on {where.split(':')[0]})"
            self.notify(self.last_status, severity="error", timeout=10)
            return False
        try:
            setup = setup_for_screens(self.options)
        except Exception as exc:
            self.last_status = f"cannot start: {exc}"
            self.notify(self.last_status, severity="error", timeout=10)
            return False
        # the simulator in lockstep: virtual time paced against the wall clock, so a busy UI or
        # host slows the run down instead of letting the plant drive on without control
        if clock is None:
            clock = (PacedClock(self.options.speed_factor)
                     if setup.simulated and setup.box_port is None else RealClock())
        self.progress_lines.clear()
        self.last_status = "opening the session and the instruments ..."
        self._starting.set()
        self._prepare_and_start(setup, clock)
        return True

    @work(thread=True, exclusive=True, group="run-start", exit_on_error=False)
    def _prepare_and_start(self, setup: Setup, clock: Clock) -> None:
        try:
            try:
                runner, writer, inst = prepare_run(setup, clock,
                                                   progress=self.progress_lines.append)
            except Exception as exc:
                self.post_message(RunFailedToStart(str(exc)))
                return
            if self._stopping:
                writer.close("aborted", "the app was closing before the run started")
                inst.close()
                self.post_message(RunFailedToStart("the app was closing"))
                return
            self.run_ctx = RunContext(runner, writer, inst, setup)
            self.quiet_gc.start(runner)  # before the first cycle: none may meet a collection
            runner.start_thread()
            self.post_message(RunStarted(Path(writer.path)))
        finally:
            self._starting.clear()

    def stop_run(self) -> None:
        if not self.run_active:
            self.notify("no run is active", severity="warning")
            return
        self.run_ctx.runner.request_stop("stopped by the operator")
        self.notify("stopping at the next control cycle ...")

    def on_run_started(self, message: RunStarted) -> None:
        opening = list(self.progress_lines)  # what opening said, kept whole in the log
        for line in opening:
            if not line.startswith("warning:"):
                self.message_log.append((time.strftime("%H:%M:%S"), "information", line))
        self.last_status = f"running: session {message.session_path.name}"
        ctx = self.run_ctx
        note = "" if ctx is None or ctx.setup.simulated else self.options.real_time_note()
        if note:  # a factor chosen for the simulator, then real instruments on Connect
            self.notify(f"run started: {message.session_path.name}; {note}", severity="warning")
        else:
            self.notify(f"run started: {message.session_path.name}")
        for line in opening:  # a damaged session folder's: on the status bar, not the header
            if line.startswith("warning:"):
                self.notify(line.removeprefix("warning: "), severity="warning")

    def on_run_failed_to_start(self, message: RunFailedToStart) -> None:
        self.last_status = f"could not start: {message.reason}"
        self.notify(self.last_status, severity="error", timeout=10)

    def _watch_run(self) -> None:
        ctx = self.run_ctx
        if ctx is None or ctx.end_posted or not ctx.runner.wait(0):
            return
        ctx.end_posted = True
        self.quiet_gc.stop()
        res = ctx.runner.result
        status = res.status if res is not None else "aborted"
        reason = res.reason if res is not None else "the control loop ended without a result"
        laps = res.laps_completed if res is not None else 0
        self.post_message(RunFinished(status, reason, ctx.session_path, laps))

    async def on_run_finished(self, message: RunFinished) -> None:
        ctx = self.run_ctx
        if ctx is not None:
            await self._close_instruments(ctx)
        # the same words as the safe stop's, which this message may arrive after
        self.last_status = f"run {message.status}: {message.reason}; session {message.session_path}"
        # a toast only for an end nobody asked for (lost lock, a safety stop, a write error): an
        # operator's stop or e-stop has had its own, and the status bar says how the run ended
        unasked = message.status not in ("completed", "stopped") and "operator" not in message.reason
        self.notify(f"run {message.status}: {message.reason}",
                    severity="error" if unasked else "information", timeout=8)
        if not self._stopping:
            self.compare_paths = []  # Table 3 of marked sessions is not about this new run
            self.show_summary(message.session_path)


# ---- entry points ------------------------------------------------------------------------------

def _locale_is_utf8() -> bool:
    for var in ("LC_ALL", "LC_CTYPE", "LANG"):
        value = os.environ.get(var)
        if value:
            return "utf-8" in value.lower() or "utf8" in value.lower()
    return False


def run_app(options: RunOptions, log_level: int = logging.WARNING) -> int:
    """`dozer-tui` without --batch. Returns the exit status (1 after a signal stop, as the README says)."""
    if outside_multiplexer():
        print(f"dozer-tui: warning: {MULTIPLEXER_WARNING}", file=sys.stderr, flush=True)
    if not options.ascii and not _locale_is_utf8():
        print("dozer-tui: warning: the locale is not UTF-8; if plots show diamonds or boxes, "
              "start with --ascii", file=sys.stderr, flush=True)
    app = DozerApp(options, log_level=log_level)
    app.hard_exit_after_s = 2.0
    try:
        app.run(mouse=options.mouse)
    finally:
        app.ensure_stopped()
    if app.last_status:
        print(f"dozer-tui: {app.last_status}", file=sys.stderr)
    return int(app.return_code or 0)
