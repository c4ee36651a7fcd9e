"""Text panels: the warning line, the live numbers, the RMS tables."""

from __future__ import annotations

import math

from rich.text import Text
from textual.content import Content
from textual.widgets import Checkbox, Static


class WarningLine(Static):
    """One line: quiet when all is well, red and reversed while a warning is active."""

    DEFAULT_CSS = """
    WarningLine { height: 1; width: 1fr; padding: 0 1; background: $panel; }
    WarningLine.-alarm { background: red; color: white; text-style: bold; }
    """

    def show(self, text: str, alarm: bool) -> None:
        """One line of fixed height: no layout pass (that would re-render every widget of the
        screen, the plots too); nothing at all when the line did not change."""
        if (text, alarm) == getattr(self, "_shown", None):
            return
        self._shown = (text, alarm)
        self.set_class(alarm, "-alarm")
        self.update(Text(text), layout=False)


def _num(value, fmt: str, unit: str = "") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{format(value, fmt)}{unit}"


# the rows a short column gives up first, when even the compact table does not fit (60x20)
DROP_FIRST = ("filter", "p", "sim time")


def lap_rms_heading(snap) -> str:
    """The lap panel's heading: which lap its RMS is of, finished or in progress."""
    lap = getattr(snap, "lap_rms_lap", 0)
    if not lap:
        return "lap RMS [mm]"
    return f"lap {lap} RMS [mm]" + (" done" if getattr(snap, "lap_rms_finished", False) else "")


class LiveNumbers(Static):
    """The numbers of one runner snapshot (core.runner.RunnerSnapshot), as a small table.

    A column too short for the table (60x20) gets a compact one: related numbers share a row
    (lap and segment, both speeds, the measurement's rate and age, filter and pre-control), and
    if even that does not fit, the rows of DROP_FIRST go, so that the lap RMS stays in view."""

    DEFAULT_CSS = """
    LiveNumbers { width: 30; height: auto; padding: 0 1; }
    """

    def show(self, snap, extra: dict | None = None, length_m: float | None = None) -> None:
        """length_m: the trajectory's length, the station a completed run ended at."""
        if snap is None:
            self._update_same_height(Text("no run yet\n\npress s to start", style="dim"))
            return
        lap_rms = snap.lap_rms_mm or {}
        lap, station = snap.lap, snap.station_m
        if snap.phase == "completed" and lap > snap.laps_total:
            # the last cycle crossed the finish: the runner counts the lap after it
            lap = snap.laps_total
            station = length_m if length_m is not None else station
        rms = [(f"  {seg:<10}", _num(lap_rms.get(seg), ".2f"))
               for seg in ("straight", "clothoid", "circle", "total")]
        extra_rows = list((extra or {}).items())
        rows = self._full_rows(snap, lap, station) + extra_rows
        room = self.parent.size.height if self.parent is not None else 0  # 0: not laid out yet
        if room and len(rows) + 1 + len(rms) > room:
            rows = self._compact_rows(snap, lap, station) + extra_rows
            for label in DROP_FIRST:
                if len(rows) + 1 + len(rms) <= room:
                    break
                rows = [row for row in rows if row[0] != label]
        text = Text()
        for k, v in rows:
            text.append(f"{k:<12}", style="bold")
            text.append(f"{v}\n")
        text.append(lap_rms_heading(snap) + "\n", style="bold underline")
        for k, v in rms:
            text.append(f"{k}{v}\n")
        text.rstrip()  # no empty row below the table: it would cost the short column a row
        self._update_same_height(text)

    @staticmethod
    def _full_rows(snap, lap: int, station) -> list[tuple[str, str]]:
        return [
            ("phase", snap.phase),
            ("lap", f"{lap} of {snap.laps_total}"),
            ("segment", snap.segment or "-"),
            ("station", _num(station, ".2f", " m")),
            ("lat. dev.", _num(snap.lat_dev_mm, "+.1f", " mm")),
            ("p", _num(snap.p, ".1f")),
            ("v left", _num(snap.v_left_mps * 100, ".1f", " cm/s")),
            ("v right", _num(snap.v_right_mps * 100, ".1f", " cm/s")),
            ("meas. rate", _num(snap.meas_rate_hz, ".1f", " Hz")),
            ("meas. age", _num(snap.meas_age_s, ".2f", " s")),
            ("lock", snap.lock_state),
            ("filter", "on" if snap.filter_enabled else "off"),
            ("pre-control", "on" if snap.precontrol else "off"),
            ("sim time", _num(snap.t_s, ".1f", " s")),
        ]

    @staticmethod
    def _compact_rows(snap, lap: int, station) -> list[tuple[str, str]]:
        """The rows of _full_rows in 10 rows (values of at most 16 characters)."""
        on = {True: "on", False: "off"}
        return [
            ("phase", snap.phase),
            ("lap", f"{lap} of {snap.laps_total} {snap.segment or ''}".rstrip()),
            ("station", _num(station, ".2f", " m")),
            ("lat. dev.", _num(snap.lat_dev_mm, "+.1f", " mm")),
            ("p", _num(snap.p, ".1f")),
            ("v L/R cm/s", f"{_num(snap.v_left_mps * 100, '.1f')} / "
                           f"{_num(snap.v_right_mps * 100, '.1f')}"),
            ("meas.", f"{_num(snap.meas_rate_hz, '.1f', ' Hz')}, "
                      f"{_num(snap.meas_age_s, '.2f', ' s')}"),
            ("lock", snap.lock_state),
            ("filter", f"{on[bool(snap.filter_enabled)]}, pre-c. {on[bool(snap.precontrol)]}"),
            ("sim time", _num(snap.t_s, ".1f", " s")),
        ]

    def _update_same_height(self, text: Text) -> None:
        """A layout pass (it re-renders every widget of the screen, the plots too) only when the
        number of lines changed: refreshing the numbers at 5 Hz then costs this widget alone."""
        lines = text.plain.count("\n")
        self.update(text, layout=lines != getattr(self, "_lines", None))
        self._lines = lines


class TextPanel(Static):
    """Preformatted text (the paper-style tables from core.analysis), shown as given."""

    DEFAULT_CSS = """
    TextPanel { height: auto; width: auto; padding: 0 1; }
    """

    def show(self, text: str) -> None:
        self.update(Text(text))


def fit_line(text: str, width: int) -> str:
    """`text` in `width` cells: whole if it fits, else its start and its end with "…" between,
    so that a path's file name (a message's end) survives with the message's head."""
    if len(text) <= width:
        return text
    if width < 8:
        return text[:max(width - 1, 0)] + "…"
    tail = max((width - 1) * 2 // 5, 1)
    return text[:width - 1 - tail] + "…" + text[-tail:]


class StatusBar(Static):
    """The app's newest status message (`DozerApp.status_text`), one line above the footer;
    a message too long is cut in its middle (`fit_line`), whole in the log (F8).

    It polls the app (a counter, four times a second) instead of being pushed to, so that a
    message set from any thread or while another screen is current shows when this one is."""

    DEFAULT_CSS = """
    StatusBar { height: 1; width: 1fr; padding: 0 1; background: $boost; color: $text-muted; }
    StatusBar.-warning { color: $warning; }
    StatusBar.-error { color: $error; text-style: bold; }
    """

    def on_mount(self) -> None:
        self._shown = -1
        self._sync()
        self.set_interval(0.25, self._sync)

    def _sync(self) -> None:
        app = self.app
        serial = getattr(app, "status_serial", 0)
        if serial == self._shown:
            return
        self._shown = serial
        severity = getattr(app, "status_severity", "information")
        self.set_class(severity == "warning", "-warning")
        self.set_class(severity == "error", "-error")
        self._fit()

    def on_resize(self) -> None:
        self._fit()

    def _fit(self) -> None:
        width = self.content_size.width or self.app.size.width - 2
        text = fit_line(getattr(self.app, "status_text", ""), width)
        self.update(Text(text, no_wrap=True, overflow="ellipsis"))


class StateCheckbox(Checkbox):
    """A checkbox whose state reads in text, `[x]` or `[ ]`, not by colour alone."""

    @property
    def _button(self) -> Content:
        style = self.get_visual_style("toggle--label")
        return Content.assemble(("[x]" if self.value else "[ ]", style))
