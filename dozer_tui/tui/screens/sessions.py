"""Sessions: the saved sessions in a table; open one into the Summary, mark several for the
comparison, recover crashed ones, export one to a zip."""

from __future__ import annotations

import re
from pathlib import Path

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.screen import Screen
from textual.widgets import DataTable, Static

from core.analysis import format_cell as _fmt
from core.session import export_session, list_sessions, recover_crashed

from ..widgets.footer import KeysFooter
from ..widgets.panels import StatusBar

PARTIAL = "*"  # after an RMS: the run did not complete its laps, the RMS holds a partial lap
LEGEND = (f"{PARTIAL} RMS of an unfinished run (partial lap); crashed?: its process gone, r "
          "closes it; calib.: ideal eq. (9) or the library's (n 12-24 08:14: nominal sim., UTC)")


# (words in the exit reason, the outcome word), first match wins; a completed run is "done"
OUTCOME_WORDS = (("emergency", "e-stop"), ("quit", "quit"), ("sighup", "hang-up"),
                 ("signal", "signal"), ("lost the prism", "lost lock"), ("stale", "stale"),
                 ("by the operator", "stopped"), ("cannot be written", "disk"),
                 ("process ended without closing", "crashed"), ("crash", "crashed"),
                 ("lateral deviation", "deviation"), ("heading error", "heading"),
                 ("left the", "off floor"), ("took longer than", "too long"))
OUTCOME_WIDTH = 9


def outcome(row: dict) -> str:
    """How the session ended, in one word that fits its column: "done" for a completed one (its
    laps, an open path's end, a calibration's drives), the cause of any other end ("e-stop",
    "quit", "lost lock", "crashed", ...), else its status; the detail line holds the reason whole."""
    status = status_cell(row)
    if status == "completed":
        return "done"
    if status.endswith("(samples.csv cut short)"):
        return "cut short"
    if status in ("running", "crashed?", "damaged"):
        return status
    reason = str(row.get("exit_reason") or "").lower()
    for words, word in OUTCOME_WORDS:
        if words in reason:
            return word
    return status[:OUTCOME_WIDTH]


CALIBRATION_WIDTH = 13  # the calib. column: with the others, a row fits 80 columns
# a default library name (core.calibration.store): sim-<profile>-<UTC yyyymmddTHHMMSS>Z
DEFAULT_CALIBRATION_NAME = re.compile(r"sim-(\w)\w*-\d{4}(\d\d)(\d\d)T(\d\d)(\d\d)\d\dZ")
CALIBRATION_KIND = "(calibration)"  # core.session.catalog's trajectory of a calibration session


def short_calibration(desc) -> str:
    """The calibration a session used (or made), short: "ideal" for eq. (9), else the library
    name; a default name as profile initial and UTC date and time ("n 12-17 08:39", as the date
    column writes it), any other cut to the column with an ellipsis (the detail line names it
    whole)."""
    if not desc:
        return "-"
    desc = str(desc)
    if desc.startswith("none"):
        return "ideal"
    name = Path(desc).stem
    default = DEFAULT_CALIBRATION_NAME.fullmatch(name)
    if default:
        profile, month, day, hh, mm = default.groups()
        return f"{profile} {month}-{day} {hh}:{mm}"
    return name if len(name) <= CALIBRATION_WIDTH else name[:CALIBRATION_WIDTH - 1] + "…"


NAME_WIDTH = 23  # the session column: with the others and a scroll bar, 80 columns
STAMP = re.compile(r"\d{8}T\d{6}Z_?")  # a session folder's name starts with its UTC stamp


def short_name(row: dict) -> str:
    """A session's name without its stamp (the date column) and the simulator's "sim-" prefix:
    "oval_nominal_ff_kf_s1", a label as given, "calibration" for a calibration session; cut in
    the middle when longer than the column, so that its start (trajectory or label) and its end
    (seed, a folder's _2) both stay."""
    if row.get("trajectory") == CALIBRATION_KIND:
        return "calibration"
    name = str(row.get("name") or "")
    stamp = STAMP.match(name)
    rest = (name[stamp.end():] if stamp else name).replace("_sim-", "_") or name
    if len(rest) <= NAME_WIDTH:
        return rest
    head = (NAME_WIDTH - 1) // 2 + 1
    return rest[:head] + "…" + rest[len(rest) - (NAME_WIDTH - 1 - head):]


def laps_cell(row: dict) -> str:
    """Laps driven, or a calibration session's drives ("44 dr")."""
    laps = _fmt(row.get("laps"))
    return f"{laps} dr" if row.get("trajectory") == CALIBRATION_KIND and laps != "-" else laps


def detail(row: dict) -> str:
    """Everything the columns shorten, whole: the folder's name, how and why it ended, what ran
    and the calibration (the line under the table, for the highlighted session)."""
    if row.get("trajectory") == CALIBRATION_KIND:
        what = f"made calibration {row.get('calibration') or '-'}"
    else:
        ctrl = ", ".join(("pre-control" if row.get("precontrol") else "no pre-control",
                          "filter" if row.get("filter") else "no filter"))
        what = (f"{_fmt(row.get('trajectory'))}, {ctrl}, calibration "
                f"{row.get('calibration') or '-'}")
    return (f"{row.get('name')}: {status_cell(row)}, {row.get('exit_reason') or '-'}; {what}")


def rms_cell(row: dict, key: str) -> str:
    value = _fmt(row.get(key))
    if value != "-" and row.get("status") not in ("completed", "running"):
        value += PARTIAL
    return value


def status_cell(row: dict) -> str:
    if row.get("status") == "running" and row.get("writer_alive") is False:
        return "crashed?"
    return _fmt(row.get("status"))


def _cell(text: str) -> str:
    """A table cell or header: its text after the one space that separates the columns."""
    return f" {text}"


class SessionsScreen(Screen):
    # r (recover) is named in the legend line, not the footer: at 80 columns the footer keeps
    # its room for the app's keys (widgets.footer)
    BINDINGS = [Binding("enter", "open", "Open", show=False), Binding("o", "open", "Open"),
                Binding("space", "mark", "Mark", key_display="spc"),
                Binding("c", "compare", "Compare"),
                Binding("r", "recover", "Recover", show=False), Binding("x", "export", "Zip"),
                Binding("g", "reload", "Reload", show=False)]

    DEFAULT_CSS = """
    SessionsScreen #where { height: auto; padding: 0 1; }
    SessionsScreen #detail { height: auto; padding: 0 1; }
    SessionsScreen #legend { height: auto; padding: 0 1; color: $text-muted; }
    SessionsScreen DataTable { height: 1fr; }
    SessionsScreen DataTable > .datatable--cursor { background: $accent; color: $text;
                                                     text-style: bold; }
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.rows: list[dict] = []
        self.marked: set[str] = set()
        self._compared = False  # the marks became the app's comparison (c)

    def compose(self) -> ComposeResult:
        yield Static("", id="where")
        # one space between columns (each cell starts with it, see _cell), not DataTable's two:
        # every column fits 80 columns, a scroll bar beside them
        yield DataTable(id="table", cursor_type="row", zebra_stripes=True, cell_padding=0)
        yield Static("", id="detail")
        yield Static(LEGEND, id="legend")
        yield StatusBar(id="status-bar")
        yield KeysFooter()

    def on_mount(self) -> None:
        t = self.query_one(DataTable)
        t.add_column(_cell("*"), key="mark")
        # narrow, to fit 80 columns (the date is UTC, RMS in mm); the detail line has the rest
        t.add_columns(*map(_cell, ("date", "session", "calib.", "outcome", "laps", "RMS",
                                   "true")))
        self.action_reload()

    def on_screen_resume(self) -> None:
        self.action_reload()

    def action_reload(self) -> None:
        directory = self.app.options.sessions_dir
        if self._compared and not self.app.compare_paths:  # the comparison was cleared
            self.marked.clear()
            self._compared = False
        try:
            self.rows = list_sessions(directory)
        except Exception as exc:
            self.rows = []
            self.query_one("#where", Static).update(f"[red]{exc}[/red]")
            return
        t = self.query_one(DataTable)
        cursor = t.cursor_row
        t.clear()
        for r in self.rows:
            created = str(r.get("created_utc") or "")[5:16].replace("T", " ")
            t.add_row(*map(_cell, ("*" if r["name"] in self.marked else "", created,
                                   short_name(r), short_calibration(r.get("calibration")),
                                   outcome(r), laps_cell(r),
                                   rms_cell(r, "total_rms_mm"),
                                   rms_cell(r, "true_total_rms_mm"))), key=r["name"])
        if self.rows:
            t.move_cursor(row=min(max(cursor, 0), len(self.rows) - 1))
        compared = len(self.app.compare_paths)
        marks = (f"; Table 3 of {compared} (*)" if compared
                 else f"; {len(self.marked)} marked, c compares" if self.marked else "")
        self.query_one("#where", Static).update(
            f"[b]Sessions[/b] in {directory}: {len(self.rows)}  (UTC, mm; "
            f"ff pre-control, kf filter{marks})")
        self._show_detail()

    def on_data_table_row_highlighted(self, event: DataTable.RowHighlighted) -> None:
        self._show_detail()

    def _show_detail(self) -> None:
        row = self._current()
        self.query_one("#detail", Static).update(Text(detail(row)) if row else "")

    def _current(self) -> dict | None:
        t = self.query_one(DataTable)
        if not self.rows or t.cursor_row < 0 or t.cursor_row >= len(self.rows):
            return None
        return self.rows[t.cursor_row]

    def on_data_table_row_selected(self, event: DataTable.RowSelected) -> None:
        self.action_open()

    def action_open(self) -> None:
        row = self._current()
        if row is None:
            self.notify("no session to open", severity="warning")
            return
        if row.get("status") == "damaged":
            self.notify(f"{row['name']} is damaged: {row.get('exit_reason')}", severity="error",
                        timeout=8)
            return
        self.app.show_summary(Path(row["path"]))

    def action_mark(self) -> None:
        row = self._current()
        if row is None:
            return
        name = row["name"]
        self.marked ^= {name}
        mark = _cell("*" if name in self.marked else "")
        self.query_one(DataTable).update_cell(name, "mark", mark)

    def action_compare(self) -> None:
        paths = [Path(r["path"]) for r in self.rows if r["name"] in self.marked]
        if len(paths) < 2:
            self.notify("mark 2 or more sessions with space first", severity="warning")
            return
        self.app.compare_paths = paths
        self._compared = True
        self.app.goto("summary")

    def action_recover(self) -> None:
        damaged: list = []
        try:
            done = recover_crashed(self.app.options.sessions_dir, damaged=damaged)
        except Exception as exc:
            self.notify(f"recovery failed: {exc}", severity="error")
            return
        self.notify(f"closed {len(done)} crashed session(s)" if done
                    else "no crashed sessions (running ones of live processes are left alone)")
        for path, why in damaged:
            self.notify(f"{Path(path).name} left as it is: {why}", severity="error", timeout=8)
        self.action_reload()

    def action_export(self) -> None:
        row = self._current()
        if row is None:
            return
        path = Path(row["path"])
        try:
            out = export_session(path, path.parent / f"{path.name}.zip")
        except Exception as exc:
            self.notify(f"export failed: {exc}", severity="error")
            return
        self.notify(f"exported to {out}")
