"""A text histogram drawn sideways: one row per bin, a bar of eighth blocks and the count.

A vertical plotext bar chart draws a bin of 3 samples as the same full cell as one of 60 when the
tallest bin holds 1000, and its x axis has room for two or three ticks at 80 columns. Sideways,
each bin has a row with its value and its count in figures, a bin with a few samples shows as a
sliver (never as nothing, never as a full cell), and an empty bin as an empty row. The bins
cover the bulk of the data (the 0.5th..99.5th percentiles widened by a quarter of their span,
about +-3.9 standard deviations of normal data, rounded to 1-2-5 steps); the values beyond are
left out and counted on the last line, as the line plots count what they clip.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence

import numpy as np
from rich.text import Text
from textual.widget import Widget

from .plot import nice_step

EIGHTHS = " ▏▎▍▌▋▊▉"  # 0/8 .. 7/8 of a cell
BULK_PERCENTILES = (0.5, 99.5)
BULK_WIDEN = 0.25
MAX_BINS = 21


def step_decimals(step: float) -> int:
    """Decimals that show multiples of `step` (a 1-2-5 step) exactly."""
    return max(0, -math.floor(math.log10(step) + 1e-9))


def bin_edges(values: np.ndarray, max_bins: int) -> np.ndarray:
    """Edges of at most `max_bins` bins over the bulk of `values` (finite, non-empty), centred
    on round values (multiples of a 1-2-5 step), so that one bin is centred on zero."""
    lo, hi = float(values.min()), float(values.max())
    if values.size >= 50:
        p_lo, p_hi = (float(p) for p in np.percentile(values, BULK_PERCENTILES))
        widen = BULK_WIDEN * (p_hi - p_lo)
        lo, hi = max(lo, p_lo - widen), min(hi, p_hi + widen)
    if hi - lo < 1e-9:
        lo, hi = lo - 0.5, hi + 0.5
    max_bins = max(max_bins, 2)
    step = nice_step(hi - lo, max_bins)
    while True:
        first, last = math.floor(lo / step + 0.5), math.ceil(hi / step - 0.5)
        if last - first + 1 <= max_bins:
            return (np.arange(first, last + 2) - 0.5) * step
        step = nice_step(step * 2.5, 1)  # the next 1-2-5 step up


def histogram_rows(values: Sequence[float], max_bins: int):
    """(edges, counts, below, above): the bins of `values` and how many fell outside them."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not v.size:
        return np.array([]), np.array([], dtype=int), 0, 0
    edges = bin_edges(v, max_bins)
    counts, _ = np.histogram(v, bins=edges)
    return edges, counts, int(np.count_nonzero(v < edges[0])), int(np.count_nonzero(v > edges[-1]))


def bar(count: int, top: int, width: int, ascii: bool) -> str:
    """A bar `width` cells long at `top`, in eighths; a non-zero count shows at least 1/8."""
    if count <= 0 or top <= 0 or width <= 0:
        return ""
    eighths = max(1, round(8 * width * count / top))
    if ascii:
        return "#" * (eighths // 8) + ("+" if eighths % 8 >= 4 else "") or "."
    return "█" * (eighths // 8) + EIGHTHS[eighths % 8].strip()


def cut_lines(text: Text, width: int) -> Text:
    """Each line of `text` cut to `width` cells: a row that wrapped would shift the bins."""
    lines = text.split("\n")
    for line in lines:
        line.truncate(max(width, 1), overflow="ellipsis")
    return Text("\n").join(lines)


class HistogramView(Widget):
    """The histogram of the values it was last given, binned to fit its height."""

    DEFAULT_CSS = """
    HistogramView { width: 1fr; height: 1fr; min-height: 6; padding: 0 1; }
    """

    def __init__(self, *, ascii: bool = False, title: str = "", id: str | None = None,
                 classes: str | None = None) -> None:
        super().__init__(id=id, classes=classes)
        self.ascii = ascii
        self.title = title
        self.message = "no data yet"
        self.values = np.array([])
        self.clipped = 0  # values beyond the bins at the last render

    def set_values(self, values: Sequence[float], *, title: str | None = None,
                   message: str = "no data yet") -> None:
        self.values = np.asarray(values, dtype=float)
        if title is not None:
            self.title = title
        self.message = message
        self.refresh()

    def render(self) -> Text:
        w, h = self.content_region.width, self.content_region.height
        text = Text()
        edges, counts, below, above = histogram_rows(self.values, min(MAX_BINS, h - 2))
        self.clipped = below + above
        if not counts.size:
            text.append(f"{self.title}\n", style="bold")
            text.append("\n" + "\n".join(textwrap.wrap(self.message, max(w, 8))), style="dim")
            return cut_lines(text, w)
        text.append(self.title, style="bold")
        text.append(f"  n {int(counts.sum()) + self.clipped}\n", style="dim")
        step = float(edges[1] - edges[0])
        decimals = step_decimals(step)
        centres = [f"{(a + b) / 2:.{decimals}f}" for a, b in zip(edges[:-1], edges[1:])]
        label_w = max(len(c) for c in centres)
        count_w = len(str(int(counts.max())))
        bar_w = max(w - label_w - count_w - 3, 1)
        top = int(counts.max())
        for centre, count in zip(reversed(centres), reversed(counts.tolist())):
            text.append(f"{centre:>{label_w}} ", style="dim")
            body = bar(count, top, bar_w, self.ascii)
            text.append(body, style="blue")
            text.append(f"{' ' * (bar_w - len(body) + 1)}{count if count else '':>{count_w}}\n")
        if self.clipped:
            lo, hi = (f"{x:.{decimals + 1}f}" for x in (edges[0], edges[-1]))
            text.append(f"{self.clipped} outside {lo}..{hi}", style="dim")
        return cut_lines(text, w)
