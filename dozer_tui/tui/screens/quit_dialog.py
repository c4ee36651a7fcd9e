"""The modal question `q` asks while a run or a calibration is active: stop it and quit?"""

from __future__ import annotations

from textual.app import ComposeResult
from textual.binding import Binding
from textual.screen import ModalScreen
from textual.widgets import Static


class QuitDialog(ModalScreen[bool]):
    """y: stop the run and quit (True); n or Esc: carry on (False)."""

    BINDINGS = [Binding("y", "answer(True)", "Stop and quit"),
                Binding("n", "answer(False)", "Carry on"),
                Binding("escape", "answer(False)", "Carry on")]

    DEFAULT_CSS = """
    QuitDialog { align: center middle; }
    QuitDialog #box { width: 48; max-width: 100%; height: auto; border: thick $warning;
                      background: $surface; padding: 0 1; }
    """

    def compose(self) -> ComposeResult:
        yield Static("[b]A run is active.[/b]\n\nStop the run and quit?\n\n"
                     "[b]y[/b] stop the tracks and quit   [b]n[/b] carry on", id="box", markup=True)

    def action_answer(self, stop: bool) -> None:
        self.dismiss(stop)
