"""Help: the keys of every screen."""

from __future__ import annotations

import textwrap

from rich.text import Text
from textual.binding import Binding

from .text_modal import TextModal

# (key, what it does) per screen; a heading row has an empty key. Two columns of these fit 80x24.
HELP_LEFT = [
    ("", "Everywhere"),
    ("ctrl+e", "EMERGENCY STOP (any screen)"),
    ("q", "quit (asks first in a run)"),
    ("F1 ?", "this help"),
    ("F8", "message log (each in full)"),
    ("F2 F3 F4", "connect, calibration, traj."),
    ("F5 F6 F7", "live, summary, sessions"),
    ("tab", "next field (shift+tab back)"),
    ("enter", "press the focused button"),
    ("", "Connect"),
    ("t / n", "test instruments / next"),
    ("", "Trajectory"),
    ("l", "file field (enter loads)"),
    ("escape", "leave a field"),
    ("n", "next: live"),
    ("", "Live"),
    ("s / x", "start / stop at next cycle"),
]
HELP_RIGHT = [
    ("", "Calibration"),
    ("r / x", "run the drives / abort"),
    ("s / d", "save the result / discard"),
    ("l", "to the library"),
    ("a", "use the highlighted one"),
    ("v / g", "next view / reload library"),
    ("", "Summary"),
    ("e", "lap 1 in / out"),
    ("o", "sessions"),
    ("p", "write the report (figures)"),
    ("", "Sessions"),
    ("o enter", "open in the summary"),
    ("space c", "mark / compare marked"),
    ("r", "close crashed sessions"),
    ("x / g", "export zip / reload"),
]
FOOTNOTE = ("SIGHUP (a dropped SSH link), SIGTERM, SIGINT: tracks stop, the session is\n"
            "closed as aborted. Run dozer-tui inside tmux or screen.")


TWO_COLUMNS_MIN_WIDTH = 80  # narrower, the table is one column (a row cut in two reads badly)


def help_text(columns: int = 2) -> Text:
    """The key table, Escape named first: two columns (at most 76 wide), or one (39 wide) with
    the right-hand screens under the left-hand ones."""
    def cell(row) -> Text:
        key, what = row
        if not key:
            return Text(f"{what:<37}", style="bold underline")
        return Text.assemble((f"{key:<10}", "bold"), f"{what:<27}")

    out = Text()
    out.append("Escape closes this help", style="bold reverse")
    out.append("   every action has a key\n" if columns == 2 else "\nevery action has a key\n")
    if columns == 2:
        for i in range(max(len(HELP_LEFT), len(HELP_RIGHT))):
            left = cell(HELP_LEFT[i]) if i < len(HELP_LEFT) else Text(" " * 37)
            right = cell(HELP_RIGHT[i]) if i < len(HELP_RIGHT) else Text("")
            out.append_text(left)
            out.append("  ")
            out.append_text(right)
            out.append("\n")
        out.append(FOOTNOTE, style="dim")
    else:
        for row in HELP_LEFT + HELP_RIGHT:
            out.append_text(cell(row))
            out.append("\n")
        out.append(textwrap.fill(" ".join(FOOTNOTE.split()), 37), style="dim")
    out.rstrip()
    return out


class HelpScreen(TextModal):
    BINDINGS = [Binding("f1", "dismiss", "Close", show=False)]
    TEXT_ID = "help-table"

    DEFAULT_CSS = """
    HelpScreen VerticalScroll { width: 80; max-width: 100%; height: auto; max-height: 100%; }
    """

    def text(self) -> Text:
        return help_text(2 if self.app.size.width >= TWO_COLUMNS_MIN_WIDTH else 1)

    def on_resize(self) -> None:
        self.show_text()
