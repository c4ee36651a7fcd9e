"""Summary: the paper's Table 2 for one session (per lap and segment type, measured and, in
simulation, true), a histogram of the deviations, and the Table 3 comparison of chosen sessions.

The tables are computed from the session's sample rows with the session's own lap choice
(core.session.session_summary, the one function the report and `sessions show` use): the manifest's
excluded laps until `e` toggles them, per session, never carried to another. `p` writes the report
with that choice. Table 3 is of the sessions compared (Sessions, c) and goes into the report only of
a session among them; opening another session clears it. The session is read in a thread worker.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from textual import work
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, ScrollableContainer
from textual.screen import Screen
from textual.widgets import Static

from core.analysis import format_comparison, format_rms_table
from core.session import (
    describe_left_out,
    guided_point_name,
    load_session,
    manifest_excluded_laps,
    mixed_points_note,
    session_summary,
)

from ..messages import ComparisonLoaded, ReportWritten, SessionLoaded
from ..widgets.footer import KeysFooter
from ..widgets.histogram import HistogramView
from ..widgets.panels import StatusBar, TextPanel


def table_text(summary: dict, title: str, which: str) -> str:
    """core.analysis.format_rms_table, or a plain note when no row is left to show."""
    table = summary.get(which) or {}
    if not table.get("laps"):
        laps = summary.get("laps") or []
        return (f"{title} [mm]\n  no rows to show: left out\n  {describe_left_out(summary)}"
                f"\n  of laps recorded: {', '.join(map(str, laps)) or 'none'}"
                + ("\n  (e takes them in)" if laps else ""))
    return format_rms_table(summary, title, which)


def comparison_label(manifest: dict, name: str, seconds: bool = False) -> str:
    pre = "ff" if manifest.get("precontrol", True) else "no-ff"
    filt = "kf" if manifest.get("filter", True) else "no-kf"
    traj = manifest.get("trajectory") or {}
    traj = traj.get("name", "") if isinstance(traj, dict) else str(traj)
    stamp = name[9:15] if len(name) >= 16 and name[8] == "T" and name[:8].isdigit() else ""
    # "HH:MM" of a timestamped name: sessions of one day differ there, not in the date; the
    # seconds only when asked for (two sessions of one minute), so that Table 3 fits 80 columns
    if not stamp.isdigit():
        when = name[:15]
    else:
        when = f"{stamp[:2]}:{stamp[2:4]}" + (f":{stamp[4:]}" if seconds else "")
    return f"{when} {traj} {pre}/{filt} {guided_point_name(manifest)}"


class SummaryScreen(Screen):
    BINDINGS = [Binding("e", "toggle_exclude", "Lap 1 in/out"),
                Binding("p", "report", "Report"),
                Binding("o", "sessions", "Sessions", show=False)]  # F7 in the footer

    DEFAULT_CSS = """
    SummaryScreen #tables { width: 3fr; max-width: 64; overflow-x: auto; overflow-y: auto;
                            scrollbar-size-vertical: 1; }
    SummaryScreen #tables TextPanel { width: auto; }
    SummaryScreen #hist { width: 1fr; min-width: 20; }
    SummaryScreen #head { height: auto; padding: 0 1; }
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.session = None
        self.path: Path | None = None
        # the lap choice of each session viewed: its path -> the laps left out (absent: the
        # manifest's); `e` changes the viewed session's only
        self.lap_choices: dict[Path, list[int]] = {}
        self.summary: dict | None = None
        self._shown_path: Path | None = None
        self._shown_compare: tuple = ()
        self.report_path: Path | None = None  # the last report.md written with p

    def compose(self) -> ComposeResult:
        with Horizontal():
            # both ways: Table 3 of several sessions is wider than 80 columns
            with ScrollableContainer(id="tables"):
                yield Static("[b]Summary[/b]: no session chosen yet (F7 sessions)", id="head",
                             markup=True)
                yield TextPanel("", id="measured")
                yield TextPanel("", id="true")
                yield TextPanel("", id="compare")
            yield HistogramView(ascii=self.app.options.ascii, title="deviations [mm]", id="hist")
        yield StatusBar(id="status-bar")
        yield KeysFooter()

    def on_screen_resume(self) -> None:
        # a screen pushed for the first time resumes before its children are mounted; on_mount
        # syncs it then
        if self.query("#head"):
            self._sync()

    def on_mount(self) -> None:
        self._sync()

    def _sync(self) -> None:
        app = self.app
        if app.summary_path is not None and app.summary_path != self._shown_path:
            self._shown_path = app.summary_path
            if app.compare_paths and Path(app.summary_path) not in map(Path, app.compare_paths):
                # the comparison was of other sessions: not silently carried into this one's
                app.compare_paths = []
                self.notify("comparison cleared: it was of other sessions (Sessions: space, c)")
            self.query_one("#head", Static).update(f"loading {app.summary_path.name} ...")
            self._load(app.summary_path)
        compare = tuple(app.compare_paths)
        if compare != self._shown_compare:
            self._shown_compare = compare
            if len(compare) >= 2:
                self.query_one("#compare", TextPanel).show("loading the comparison ...")
                self._load_comparison(list(compare))
            else:
                self.query_one("#compare", TextPanel).show(
                    "comparison: mark 2 or more sessions on the Sessions screen (F7, space), "
                    "then press c")

    @work(thread=True, exclusive=True, group="summary-load", exit_on_error=False)
    def _load(self, path: Path) -> None:
        try:
            self.post_message(SessionLoaded(path, load_session(path)))
        except Exception as exc:
            self.post_message(SessionLoaded(path, None, str(exc)))

    @work(thread=True, exclusive=True, group="compare-load", exit_on_error=False)
    def _load_comparison(self, paths: list[Path]) -> None:
        loaded, errors = [], []
        for path in paths:
            try:
                s = load_session(path)
                # the viewed session with its lap choice, the others with their manifests'
                summary = session_summary(s.samples, s.manifest, self.lap_choices.get(Path(path)))
                loaded.append((s.manifest, path.name, summary))
            except Exception as exc:
                errors.append(f"{Path(path).name}: {exc}")
        summaries = {}
        short = [comparison_label(m, name) for m, name, _ in loaded]
        for (manifest, name, summary), label in zip(loaded, short):
            if short.count(label) > 1:  # two of one minute: with the seconds
                label = comparison_label(manifest, name, seconds=True)
            while label in summaries:  # still alike: keep both rows
                label += "'"
            summaries[label] = summary
        note = mixed_points_note(guided_point_name(m) for m, _, _ in loaded)
        self.post_message(ComparisonLoaded(summaries, [note, *errors] if note else errors))

    def on_session_loaded(self, message: SessionLoaded) -> None:
        if message.session is None:
            self.query_one("#head", Static).update(f"[red]cannot open {message.path}: "
                                                   f"{message.error}[/red]")
            return
        self.session = message.session
        self.path = message.path
        self._show()

    def on_comparison_loaded(self, message: ComparisonLoaded) -> None:
        parts = []
        if message.summaries:
            parts.append(format_comparison(message.summaries, "rms_mm",
                                           "Table 3: measured RMS, all laps"))
            if any(s.get("true_rms_mm") for s in message.summaries.values()):
                parts.append(format_comparison(message.summaries, "true_rms_mm",
                                               "Table 3: true RMS (simulator), all laps"))
            parts.append("p puts this comparison into the report")
        parts += message.errors
        self.query_one("#compare", TextPanel).show("\n\n".join(parts))

    def excluded_laps(self) -> list[int]:
        """The viewed session's lap choice: the laps left out (its manifest's until `e`)."""
        if self.session is None:
            return []
        chosen = self.lap_choices.get(self.session.path)
        if chosen is not None:
            return list(chosen)
        # core's one place for the rule (manifest, then config, then lap 1)
        return [int(x) for x in manifest_excluded_laps(self.session.manifest)]

    def _show(self) -> None:
        s = self.session
        m = s.manifest
        excluded = self.excluded_laps()
        self.summary = session_summary(s.samples, m, excluded)
        point = guided_point_name(m)
        reason = f" ({m.get('exit_reason')})" if m.get("exit_reason") else ""
        self.query_one("#head", Static).update(
            f"[b]{s.path.name}[/b]\nstatus [b]{m.get('status')}[/b]{reason}\n"
            f"laps {m.get('laps_completed')}  samples {self.summary['samples']}  "
            f"point {point}\n"  # whole at 60
            f"left out: {describe_left_out(self.summary)} (e)")
        self.query_one("#measured", TextPanel).show(table_text(
            self.summary, f"Table 2: measured RMS of the {point}", "rms_mm"))
        if self.summary.get("true_rms_mm"):
            self.query_one("#true", TextPanel).show(table_text(
                self.summary, f"True RMS of the {point} (simulator), Table 2", "true_rms_mm"))
        else:
            self.query_one("#true", TextPanel).show("")
        dev = s.samples.get("lat_dev_mm")
        lap = s.samples.get("lap")
        hist = self.query_one("#hist", HistogramView)
        if dev is None or lap is None or not len(dev):
            hist.set_values([], message="no samples")
            return
        keep = (lap >= 1) & ~_isin(lap, self.summary["excluded_laps"])
        station = s.samples.get("station_m")
        if self.summary.get("run_in_m") is not None and station is not None:
            keep &= ~((lap == 1) & ~(station >= self.summary["run_in_m"]))
        if not keep.any():
            hist.set_values([], message="no samples in the laps that count")
            return
        hist.set_values(dev[keep])

    def action_toggle_exclude(self) -> None:
        if self.session is None:
            self.notify("no session loaded", severity="warning")
            return
        path = self.session.path
        default = [int(x) for x in manifest_excluded_laps(self.session.manifest)]
        self.lap_choices[path] = [] if self.excluded_laps() else (default or [1])
        self._show()
        if len(self.app.compare_paths) >= 2 and path in map(Path, self.app.compare_paths):
            self._shown_compare = ()  # Table 3 again, with this session's new choice
            self._sync()

    def action_report(self) -> None:
        """The session's report (figures and report.md) into <session>/report/, in a thread."""
        if self.session is None:
            self.notify("no session loaded", severity="warning")
            return
        path = self.session.path
        marked = [Path(p) for p in self.app.compare_paths]
        # Table 3 only of a comparison this session is in (shown below the tables)
        compare = [p for p in marked if p != path] if path in marked else []
        excluded = self.excluded_laps()
        with_what = f", compared with {len(compare)}" if compare else ""
        self.notify(f"writing the report of {path.name} (left out: "
                    f"{describe_left_out(self.summary or {'excluded_laps': excluded})}{with_what}) ...")
        self._write_report(path, compare, excluded)

    @work(thread=True, exclusive=True, group="summary-report", exit_on_error=False)
    def _write_report(self, path: Path, compare: list[Path], excluded: list[int]) -> None:
        from core.report import write_report  # matplotlib only when a report is asked for

        try:
            self.post_message(ReportWritten(write_report(path, compare,
                                                         excluded_laps=excluded).markdown))
        except Exception as exc:
            self.post_message(ReportWritten(None, str(exc)))

    def on_report_written(self, message: ReportWritten) -> None:
        self.report_path = message.path
        if message.path is None:
            self.notify(f"report not written: {message.error}", severity="error")
        else:
            self.notify(f"report written: {message.path}")

    def action_sessions(self) -> None:
        self.app.goto("sessions")


def _isin(lap, excluded):
    return np.isin(lap, excluded)
