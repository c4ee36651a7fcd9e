"""The message log: every status message of this app's life in full (the status bar shows the
newest in one line), newest last, with its time and severity. F8 opens and closes it."""

from __future__ import annotations

from rich.text import Text
from textual.binding import Binding

from .text_modal import TextModal

SEVERITY_STYLE = {"information": "", "warning": "yellow", "error": "bold red"}


def log_text(entries) -> Text:
    """(time "HH:MM:SS", severity, message) entries as lines, each message whole (wrapped)."""
    out = Text()
    out.append("Escape closes the log", style="bold reverse")
    out.append("   newest last\n")
    if not entries:
        out.append("no messages yet", style="dim")
    for stamp, severity, message in entries:
        out.append(f"{stamp} ", style="dim")
        mark = {"warning": "warning: ", "error": "ERROR: "}.get(severity, "")
        out.append(mark + message, style=SEVERITY_STYLE.get(severity, ""))
        out.append("\n")
    out.rstrip()
    return out


class MessageLogScreen(TextModal):
    BINDINGS = [Binding("f8", "dismiss", "Close", show=False)]
    BOX_ID, TEXT_ID = "log-box", "log"

    DEFAULT_CSS = """
    MessageLogScreen VerticalScroll { width: 100%; height: 100%; }
    """

    def text(self) -> Text:
        return log_text(self.app.message_log)

    def on_mount(self) -> None:
        self._shown = self.app.status_serial
        self.box.scroll_end(animate=False)
        self.set_interval(0.5, self._sync)

    def _sync(self) -> None:
        """Messages that come while the log is open are added (newest last)."""
        if self.app.status_serial != self._shown:
            self._shown = self.app.status_serial
            self.show_text()
            self.box.scroll_end(animate=False)
