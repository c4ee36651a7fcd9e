"""The modal dialog that asks the operator to carry the dozer to a drive's start pose."""

from __future__ import annotations

import math

from textual.app import ComposeResult
from textual.binding import Binding
from textual.screen import ModalScreen
from textual.widgets import Static

from dozer_tui.services import RepositionRequest


class RepositionDialog(ModalScreen[bool]):
    """Shows where the dozer goes for `request`: Enter done (True), Esc abort (False)."""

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
