"""A plot widget that draws with plotext and caches the text it built.

`PlotextPlot` rebuilds the whole figure on every render; this widget builds only when it is given
new series or its size changes, so a screen can refresh numbers at 5 Hz while the plot costs one
plotext build per data update (1-2 Hz). Plotext's module API is global state: builds happen on the
UI thread only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import plotext as plt
from rich.text import Text
from textual.widget import Widget

ASCII_MARKERS = {"line": ".", "scatter": "o", "marker": "X"}


@dataclass(frozen=True)
class Series:
    """One thing to draw. kind: line, scatter, marker (a few big points) or bar."""

    x: Sequence[float]
    y: Sequence[float]
    label: str = ""
    color: str = "blue"
    kind: str = "line"


def thin(x: Sequence[float], y: Sequence[float], max_points: int) -> tuple[list, list]:
    """Every k-th point (and the last), at most about `max_points`: a display decimation."""
    n = min(len(x), len(y))
    if n <= max_points or max_points < 2:
        return list(x[:n]), list(y[:n])
    step = -(-n // max_points)
    idx = list(range(0, n, step))
    if idx[-1] != n - 1:
        idx.append(n - 1)
    return [x[i] for i in idx], [y[i] for i in idx]


class PlotView(Widget):
    """Renders the series it was last given; `ascii` uses plain characters instead of braille."""

    DEFAULT_CSS = """
    PlotView { width: 1fr; height: 1fr; min-height: 6; }
    """

    def __init__(self, *, ascii: bool = False, title: str = "", xlabel: str = "", ylabel: str = "",
                 equal_aspect: bool = False, id: str | None = None,
                 classes: str | None = None) -> None:
        super().__init__(id=id, classes=classes)
        self.ascii = ascii
        self.title = title
        self.xlabel = xlabel
        self.ylabel = ylabel
        self.equal_aspect = equal_aspect
        self._series: list[Series] = []
        self._limits: tuple | None = None
        self._cache: Text | None = None
        self._cache_size: tuple[int, int] | None = None
        self.builds = 0  # how often plotext ran (tests and the bench look at it)
        self.message = "no data yet"

    def set_series(self, series: Sequence[Series], *, title: str | None = None,
                   limits: tuple[float, float, float, float] | None = None,
                   message: str = "no data yet") -> None:
        """New data: rebuilt at the next render. limits: (xmin, xmax, ymin, ymax) or None."""
        self._series = list(series)
        if title is not None:
            self.title = title
        self._limits = limits
        self.message = message
        self._cache = None
        self.refresh()

    def render(self) -> Text:
        w, h = self.size.width, self.size.height
        if w < 10 or h < 4:
            return Text("")
        if self._cache is None or self._cache_size != (w, h):
            self._cache = self._build(w, h)
            self._cache_size = (w, h)
        return self._cache

    def _build(self, w: int, h: int) -> Text:
        if not any(len(s.x) for s in self._series):
            return Text(f"{self.title}\n\n  {self.message}", style="dim")

        self.builds += 1
        plt.clf()
        plt.plotsize(w, h)
        plt.theme("clear")
        max_points = 2 * w  # about two samples per column; braille has 2 dots per column
        for s in self._series:
            if not len(s.x):
                continue
            label = s.label or None
            if s.kind == "bar":
                plt.bar(list(s.x), list(s.y), color=s.color, label=label,
                        marker="#" if self.ascii else "sd", width=0.9)
                continue
            x, y = thin(s.x, s.y, max_points)
            if s.kind == "line":
                plt.plot(x, y, color=s.color, label=label,
                         marker=ASCII_MARKERS["line"] if self.ascii else "braille")
            elif s.kind == "scatter":
                plt.scatter(x, y, color=s.color, label=label,
                            marker=ASCII_MARKERS["scatter"] if self.ascii else "braille")
            else:
                plt.scatter(x, y, color=s.color, label=label,
                            marker=ASCII_MARKERS["marker"] if self.ascii else "X")
        limits = self._limits or (self._equal_limits(w, h) if self.equal_aspect else None)
        if limits is not None:
            plt.xlim(limits[0], limits[1])
            plt.ylim(limits[2], limits[3])
        if self.title:
            plt.title(self.title)
        if self.xlabel:
            plt.xlabel(self.xlabel)
        if self.ylabel:
            plt.ylabel(self.ylabel)
        try:
            return Text.from_ansi(plt.build())
        except Exception as exc:  # plotext can fail on degenerate data; never crash a screen
            return Text(f"{self.title}\n  (plot failed: {exc})", style="dim")

    def _equal_limits(self, w: int, h: int):
        """Axis limits with about the same metres per cell across and up (a cell is ~1:2)."""
        xs = [v for s in self._series for v in s.x]
        ys = [v for s in self._series for v in s.y]
        if not xs or not ys:
            return None
        x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        plot_w, plot_h = max(w - 10, 1), max(h - 5, 1)
        per_col = max((x1 - x0) / plot_w, (y1 - y0) / (2 * plot_h), 1e-6) * 1.05
        half_x, half_y = per_col * plot_w / 2, per_col * plot_h
        return cx - half_x, cx + half_x, cy - half_y, cy + half_y
