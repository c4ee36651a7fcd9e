"""A modal of one text in a bordered scroll box, the frame of the help (F1) and the message log
(F8): Escape and q close it, and so does the key that opened it."""

from __future__ import annotations

from typing import ClassVar

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Static


class TextModal(ModalScreen):
    """Subclasses give `text()`, the ids of the box and the text, their size (CSS on
    `NAME VerticalScroll`) and, in BINDINGS, the key that opened them (Textual adds these
    bindings to the ones below)."""

    BOX_ID: ClassVar[str] = "text-box"
    TEXT_ID: ClassVar[str] = "text"

    BINDINGS = [Binding("escape", "dismiss", "Close"), Binding("q", "dismiss", "Close", show=False)]

    DEFAULT_CSS = """
    TextModal { align: center middle; }
    TextModal VerticalScroll { border: round $primary; background: $surface; padding: 0 1; }
    """

    def text(self) -> Text:
        raise NotImplementedError

    def compose(self) -> ComposeResult:
        with VerticalScroll(id=self.BOX_ID):
            yield Static(self.text(), id=self.TEXT_ID)

    def show_text(self) -> None:
        """The text drawn again (it changed, or the terminal did)."""
        self.query_one(f"#{self.TEXT_ID}", Static).update(self.text())

    @property
    def box(self) -> VerticalScroll:
        return self.query_one(f"#{self.BOX_ID}", VerticalScroll)
