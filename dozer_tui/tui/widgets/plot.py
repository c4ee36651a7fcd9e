"""A plot widget that draws with plotext and caches the text it built.

`PlotextPlot` rebuilds the whole figure on every render; this widget builds only when it is given
new series or its size changes, so a screen can refresh numbers at 5 Hz while the plot costs one
plotext build per data update (1-2 Hz). Plotext's module API is global state: builds happen on the
UI thread only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import plotext as plt
from rich.text import Text
from textual.widget import Widget

from core.palette import rgb

# --ascii: one glyph per series, in order, so that reference and driven never look alike
ASCII_GLYPHS = (".", "+", "o", "x", "*", "%", "=")
ASCII_MARKER = "@"  # kind "marker": the dozer, a drive's start
# an equal-aspect plot spans at most this many times the data's extent along either axis
MAX_ASPECT_STRETCH = 2.0


def plotext_colour(colour: str):
    """A Series colour as plotext takes it: a name as it is, "#RRGGBB" as (r, g, b)."""
    return rgb(colour) if colour.startswith("#") else colour


@dataclass(frozen=True)
class Series:
    """One thing to draw. kind: line, scatter, marker (a few big points) or bar; color: a
    plotext colour name or "#RRGGBB" (core.palette's)."""

    x: Sequence[float]
    y: Sequence[float]
    label: str = ""
    color: str = "blue"
    kind: str = "line"
    marker: str = ""  # a plotext marker instead of the kind's (not with --ascii: one glyph each)


def nice_step(span: float, target_ticks: int = 5) -> float:
    """The 1-2-5 step (times a power of ten) whose tick count over `span` is nearest
    `target_ticks`."""
    if not math.isfinite(span) or span <= 0:
        return 1.0
    mag = 10.0 ** math.floor(math.log10(span / max(target_ticks, 1)))
    steps = [m * mag for m in (1.0, 2.0, 5.0, 10.0, 20.0)]
    return min(steps, key=lambda st: (abs(span / st - target_ticks), -st))


def nice_ticks(lo: float, hi: float, target_ticks: int = 5) -> tuple[list[float], list[str]]:
    """Round tick positions inside [lo, hi] (1-2-5 steps, at least two) and their labels, all
    with the same number of decimals."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [], []
    step = nice_step(hi - lo, target_ticks)
    while True:
        first = math.ceil(lo / step - 1e-9)
        ticks = [(first + i) * step for i in range(int(math.floor(hi / step + 1e-9)) - first + 1)]
        if len(ticks) >= 2:
            break
        step = nice_step(step / 2.5, 1)  # the next 1-2-5 step down: an axis needs two ticks
    decimals = max(0, -int(math.floor(math.log10(step) + 1e-9)))
    labels = [f"{0.0 if abs(t) < step * 1e-6 else t:.{decimals}f}" for t in ticks]
    return ticks, labels


def edge_ticks(lo: float, hi: float) -> tuple[list[float], list[str]]:
    """Ticks at the two limits only (round numbers from nice_limits), with as few decimals as
    show them: in a canvas of two or three rows plotext keeps one label of three inner ones."""
    decimals = next((d for d in range(4) if abs(round(lo, d) - lo) < 1e-9
                     and abs(round(hi, d) - hi) < 1e-9), 4)
    return [lo, hi], [f"{v:.{decimals}f}" for v in (lo, hi)]


def nice_limits(lo: float, hi: float, target_ticks: int = 5) -> tuple[float, float]:
    """[lo, hi] widened outwards to whole steps of nice_step."""
    if hi <= lo:
        pad = max(abs(lo) * 0.1, 1.0)
        lo, hi = lo - pad, hi + pad
    step = nice_step(hi - lo, target_ticks)
    return math.floor(lo / step) * step, math.ceil(hi / step) * step


class StickyRange:
    """A y range that stays put while the data stay inside it.

    The range follows the bulk of the data (the 1st..99th percentiles, so that a single outlier
    does not flatten the trace), widened by `margin` and rounded outwards to nice steps. It moves
    only when that bulk leaves the range, or fills less than `shrink_below` of it (hysteresis).
    Points outside the range are clipped to its edge and counted by `clip`."""

    def __init__(self, margin: float = 0.2, shrink_below: float = 0.25,
                 min_span: float = 1.0) -> None:
        self.margin, self.shrink_below, self.min_span = margin, shrink_below, min_span
        self.limits: tuple[float, float] | None = None
        self.changes = 0  # how often the range moved (tests look at it)

    def update(self, values: Sequence[float]) -> tuple[float, float] | None:
        v = np.asarray(values, dtype=float)
        v = v[np.isfinite(v)]
        if not v.size:
            return self.limits
        lo, hi = (float(x) for x in np.percentile(v, [1, 99])) if v.size >= 20 \
            else (float(v.min()), float(v.max()))
        if self.limits is not None:
            cur_lo, cur_hi = self.limits
            inside = cur_lo <= lo and hi <= cur_hi
            span = max(hi - lo, self.min_span)
            if inside and span >= self.shrink_below * (cur_hi - cur_lo):
                return self.limits
        span = max(hi - lo, self.min_span)
        mid = (lo + hi) / 2
        half = span * (0.5 + self.margin)
        self.limits = nice_limits(mid - half, mid + half)
        self.changes += 1
        return self.limits

    def clip(self, values: Sequence[float]) -> tuple[list[float], int]:
        """The values clipped to the range, and how many were outside it."""
        if self.limits is None:
            return list(values), 0
        lo, hi = self.limits
        v = np.asarray(values, dtype=float)
        outside = int(np.count_nonzero((v < lo) | (v > hi)))
        return np.clip(v, lo, hi).tolist(), outside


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

    def __init__(self, *, ascii: bool = False, title: str = "", short_title: str = "",
                 xlabel: str = "", ylabel: str = "",
                 equal_aspect: bool = False, sticky_y: bool = False, id: str | None = None,
                 classes: str | None = None) -> None:
        super().__init__(id=id, classes=classes)
        self.ascii = ascii
        # sticky_y: the y range of StickyRange, outliers clipped and counted in the legend
        self.y_range = StickyRange() if sticky_y else None
        self.clipped = 0  # points clipped at the last build
        self.title = title
        self.short_title = short_title  # for a plot narrower than the title
        self.xlabel = xlabel
        self.ylabel = ylabel
        self.equal_aspect = equal_aspect
        self._series: list[Series] = []
        self._limits: tuple | None = None
        self._extent: tuple | None = None
        self._cache: Text | None = None
        self._cache_size: tuple[int, int] | None = None
        self.builds = 0  # how often plotext ran (tests and the bench look at it)
        self.message = "no data yet"

    def set_series(self, series: Sequence[Series], *, title: str | None = None,
                   limits: tuple[float, float, float, float] | None = None,
                   extent: tuple[float, float, float, float] | None = None,
                   message: str = "no data yet", short_title: str = "") -> None:
        """New data: rebuilt at the next render. limits: (xmin, xmax, ymin, ymax) or None.
        extent: a box (same order) that equal-aspect limits must cover, whatever the data (the
        calibration floor); points beyond it are clipped to it and counted. A new title comes
        with its own short_title (or none)."""
        self._series = list(series)
        self._extent = extent
        if title is not None:
            self.title, self.short_title = title, short_title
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
            return Text(f"{self.fitted_title(w)}\n\n  {self.message}", style="dim")

        self.builds += 1
        series = self._series
        ylim = None
        self.clipped = 0
        if self.y_range is not None:
            ylim = self.y_range.update([v for s in series if s.kind != "bar" for v in s.y])
            clipped = []
            for s in series:
                y, n = self.y_range.clip(s.y)
                self.clipped += n
                clipped.append(Series(s.x, y, s.label, s.color, s.kind, s.marker))
            series = clipped
        if self._extent is not None:
            series = self._clip_to_extent(series)
        glyphs = iter(ASCII_GLYPHS * 4)
        drawn = []  # (series, plotext marker) of the series with points
        for s in series:
            if len(s.x):
                marker = ("#" if self.ascii else "sd") if s.kind == "bar" else (
                    (next(glyphs) if self.ascii else (s.marker or "braille"))
                    if s.kind in ("line", "scatter")
                    else (ASCII_MARKER if self.ascii else "X"))
                drawn.append((s, marker))
        entries = [(m, s.color, s.label) for s, m in drawn if s.label]
        if self.clipped:
            entries.append((" ", "gray", f"{self.clipped} clipped"))
        header, inside = self._header(w, h, entries)  # inside: the legend fits in the canvas
        plot_h = h - len(header)
        plt.clf()
        plt.plotsize(w, plot_h)
        plt.theme("clear")
        max_points = 2 * w  # about two samples per column; braille has 2 dots per column
        for s, marker in drawn:
            label = (s.label or None) if inside else None
            if s.kind == "bar":
                plt.bar(list(s.x), list(s.y), color=plotext_colour(s.color), label=label, marker=marker,
                        width=0.9)
                continue
            x, y = thin(s.x, s.y, max_points)
            draw = plt.plot if s.kind == "line" else plt.scatter
            draw(x, y, color=plotext_colour(s.color), label=label, marker=marker)
        if self.clipped and inside:  # a legend entry of its own: an invisible point
            plt.scatter([drawn[0][0].x[0]], [ylim[0]] if ylim else [0.0], color="gray",
                        marker=" ", label=f"{self.clipped} clipped")
        limits = self._limits or (self._equal_limits(w, plot_h) if self.equal_aspect else None)
        if limits is not None:
            xlim, ylim = (limits[0], limits[1]), (limits[2], limits[3])
        else:
            xlim = self._data_range([v for s in series for v in s.x])
            if ylim is None:
                ylim = self._data_range([v for s in series for v in s.y],
                                        from_zero=any(s.kind == "bar" for s in series))
        if xlim is not None:
            plt.xlim(*xlim)
            plt.xticks(*nice_ticks(*xlim, max(2, min(7, w // 10))))
        if ylim is not None:
            plt.ylim(*ylim)
            if plot_h - 3 < 4 and limits is None:  # a canvas of 1-3 rows: ticks on its edges
                plt.yticks(*edge_ticks(*ylim))
            else:
                plt.yticks(*nice_ticks(*ylim, max(2, min(6, plot_h // 3))))
        if self.xlabel:
            plt.xlabel(self.xlabel)
        if self.ylabel:
            plt.ylabel(self.ylabel)
        try:
            body = Text.from_ansi(plt.build())
        except Exception as exc:  # plotext can fail on degenerate data; never crash a screen
            return Text(f"{self.title}\n  (plot failed: {exc})", style="dim")
        return Text("\n").join([*header, body])

    def _clip_to_extent(self, series: list[Series]) -> list[Series]:
        """The points (scatter, marker) outside the extent (the calibration floor) clipped to its
        edge and counted in `clipped`, as the sticky y range does: a drive that left the floor
        shows where it left it and how many points lie beyond. Lines (the floor itself, a fitted
        circle) are left to the plot's frame."""
        e0, e1, n0, n1 = self._extent
        out = []
        for s in series:
            if s.kind not in ("scatter", "marker") or not len(s.x):
                out.append(s)
                continue
            x, y = np.asarray(s.x, dtype=float), np.asarray(s.y, dtype=float)
            self.clipped += int(np.count_nonzero((x < e0) | (x > e1) | (y < n0) | (y > n1)))
            out.append(Series(np.clip(x, e0, e1).tolist(), np.clip(y, n0, n1).tolist(),
                              s.label, s.color, s.kind, s.marker))
        return out

    def fitted_title(self, w: int) -> str:
        """The title, or the short title when the title is wider than the plot (plotext drops a
        title that does not fit), cut with an ellipsis only if neither fits."""
        for title in (self.title, self.short_title):
            if title and len(title) <= w - 2:
                return title
        title = self.short_title or self.title
        return title if len(title) <= w - 2 else title[:max(w - 3, 0)] + "…"

    def _header(self, w: int, h: int,
                entries: list[tuple[str, str, str]]) -> tuple[list[Text], bool]:
        """The title line, with the legend beside the title or on lines of their own when the
        canvas is too small to hold the legend without covering the data (plotext draws it
        over the top left of the canvas); and whether the legend is left to plotext. Legend
        lines hold whole entries (glyph and label); only past a third of the rows is the last
        one cut, with an ellipsis."""
        title = self.fitted_title(w)
        canvas_rows = h - 1 - 3  # the title, the frame's two lines, the x ticks
        if not entries or canvas_rows >= 3 * len(entries) + 2:
            return [Text(title.center(w - 2).rstrip(), style="bold")], bool(entries)
        parts = []
        for marker, colour, label in entries:
            glyph = {"braille": "━", "sd": "█", "dot": "•"}.get(marker, marker)
            part = Text(no_wrap=True, overflow="ellipsis")
            if glyph.strip():
                part.append(glyph + " ", style=colour)
            part.append(label)
            parts.append(part)
        legend = Text("  ").join(parts)
        for candidate in (self.title, self.short_title):  # one line if both fit: a canvas row
            if candidate and len(candidate) + 2 + legend.cell_len <= w:
                return [Text.assemble((candidate, "bold"), "  ", legend)], False
        lines = [Text(no_wrap=True, overflow="ellipsis")]
        for part in parts:
            if lines[-1].cell_len and lines[-1].cell_len + 2 + part.cell_len > w:
                lines.append(Text(no_wrap=True, overflow="ellipsis"))
            if lines[-1].cell_len:
                lines[-1].append("  ")
            lines[-1].append_text(part)
        keep = max(1, h // 3)
        if len(lines) > keep:  # the rest of the entries after an ellipsis on the last kept line
            lines = lines[:keep - 1] + [Text("  ").join(lines[keep - 1:])]
        for line in lines:
            line.truncate(w, overflow="ellipsis")
        return [Text(title.center(w - 2).rstrip(), style="bold"), *lines], False

    @staticmethod
    def _data_range(values: list, from_zero: bool = False) -> tuple[float, float] | None:
        """Round limits around `values` (from 0 for bars), None when there are none."""
        v = [float(x) for x in values if math.isfinite(x)]
        if not v:
            return None
        lo, hi = min(v), max(v)
        if from_zero:
            lo = min(lo, 0.0)
        return nice_limits(lo, hi)

    def _equal_limits(self, w: int, h: int):
        """Axis limits with about the same metres per cell across and up (a cell is ~1:2).

        In a plot much flatter or narrower than the data (a few rows at 80x24), equal metres
        would span several times the data one way (x -20..40 for a 7 m floor): then the data's
        own box, a little widened, at the cost of the aspect."""
        xs = [v for s in self._series for v in s.x]
        ys = [v for s in self._series for v in s.y]
        if self._extent is not None:
            xs, ys = list(self._extent[:2]), list(self._extent[2:])
        if not xs or not ys:
            return None
        x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        plot_w, plot_h = max(w - 10, 1), max(h - 5, 1)
        per_col = max((x1 - x0) / plot_w, (y1 - y0) / (2 * plot_h), 1e-6) * 1.05
        half_x, half_y = per_col * plot_w / 2, per_col * plot_h
        thin_data = min(x1 - x0, y1 - y0) < 0.05 * max(x1 - x0, y1 - y0)  # a straight line
        if not thin_data and (half_x > MAX_ASPECT_STRETCH * (x1 - x0) / 2
                              or half_y > MAX_ASPECT_STRETCH * (y1 - y0) / 2):
            half_x, half_y = (x1 - x0) * 0.525, (y1 - y0) * 0.525
        return cx - half_x, cx + half_x, cy - half_y, cy + half_y
