"""Help: the keys of every screen."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Static

HELP_TEXT = """\
[b]dozer-tui keys[/b]  (every action works from the keyboard)

[b]Everywhere[/b]
  ctrl+e      EMERGENCY STOP: tracks stop now, the run ends (works on every screen)
  F2 connect  F3 calibration  F4 trajectory  F5 live  F6 summary  F7 sessions
  F1 or ?     this help            q / ctrl+q / ctrl+c   quit (asks first during a run)
  tab / shift+tab   next / previous field;  enter presses a button

[b]Connect[/b]    t test the instruments   n next (trajectory)
[b]Calibration[/b]  r run the drives   x abort   s accept and save   d discard   v next view
            enter show a saved calibration   a use it   g reload the library
[b]Trajectory[/b]  l load a point file   n next (live); laps, speed, pre-control, filter
[b]Live[/b]       s start   x stop (at the next cycle)   ctrl+e emergency stop
[b]Summary[/b]    e include / exclude lap 1   o sessions
[b]Sessions[/b]   o or enter open   space mark   c compare marked   r recover crashed
            x export to zip   g reload

A dropped SSH connection (SIGHUP), SIGTERM and SIGINT stop the tracks and close the session as
aborted. Run dozer-tui inside tmux or screen so that a dropped connection does not end the run.

escape closes this help."""


class HelpScreen(ModalScreen):
    BINDINGS = [Binding("escape", "dismiss", "Close"), Binding("q", "dismiss", "Close", show=False),
                Binding("f1", "dismiss", "Close", show=False)]

    DEFAULT_CSS = """
    HelpScreen { align: center middle; }
    HelpScreen VerticalScroll { width: 96%; height: 92%; border: round $primary;
                                background: $surface; padding: 0 1; }
    """

    def compose(self) -> ComposeResult:
        with VerticalScroll():
            yield Static(HELP_TEXT, markup=True)
