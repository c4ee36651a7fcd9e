"""The instrument-time to host-clock map of the GeoCOM driver: 32-bit SYSTIME wrap handling and a
running lower-envelope fit from instrument epochs (ms) onto the host's monotonic clock (s).

Why an envelope: a reply's host arrival time is its instrument epoch plus a delay that is never
below the true minimum (processing, wire time) but often above it (OS scheduling, USB latency).
The fastest replies therefore carry the offset; a line under the smallest delays per time slice
follows both the offset and the drift of the instrument's quartz against the host clock.
"""

from __future__ import annotations

from collections import deque


def wrap_delta_ms(new_ms: int, old_ms: int) -> int:
    """Signed difference of two 32-bit SYSTIME values, robust to the wrap."""
    d = (int(new_ms) - int(old_ms)) & 0xFFFFFFFF
    return d - (1 << 32) if d >= (1 << 31) else d


class InstrumentClockMap:
    """Running linear fit t_host = t_instr + a + b*t_instr on the minimum-delay envelope.

    Feed `add(instr_ms, t_host_s)` with pairs whose instrument time is the reply's own epoch
    (CoordContTime) and whose host time is the start-of-reply estimate; `map(instr_ms)` then maps any
    instrument epoch (CoordTime). Instrument times are unwrapped (signed 32-bit SYSTIME).
    `window` samples are kept; the envelope takes the smallest delay in each of `bins` slices.
    """

    def __init__(self, window: int = 600, bins: int = 12, reply_delay_s: float = 0.0) -> None:
        self.window = window
        self.bins = bins
        self.reply_delay_s = reply_delay_s
        self._ref_raw: int | None = None
        self._ref_unwrapped = 0
        self._samples: deque[tuple[float, float]] = deque(maxlen=window)
        self._a = 0.0
        self._b = 0.0
        self._t_origin_s: float | None = None
        self._n_added = 0

    def unwrap(self, raw_ms: int) -> int:
        """Continuous instrument time in ms (relative to the first value seen, plus that value)."""
        if self._ref_raw is None:
            self._ref_raw = int(raw_ms)
            self._ref_unwrapped = int(raw_ms)
            return self._ref_unwrapped
        return self._ref_unwrapped + wrap_delta_ms(raw_ms, self._ref_raw)

    def _advance_ref(self, raw_ms: int) -> int:
        u = self.unwrap(raw_ms)
        if u >= self._ref_unwrapped:
            self._ref_raw, self._ref_unwrapped = int(raw_ms), u
        return u

    def add(self, instr_ms: int, t_host_s: float) -> None:
        u = self._advance_ref(instr_ms)
        t_i = u / 1000.0
        if self._t_origin_s is None:
            self._t_origin_s = t_i
        t_rel, d = t_i - self._t_origin_s, t_host_s - t_i
        self._samples.append((t_rel, d))
        self._n_added += 1
        if len(self._samples) < 8 or self._n_added % 10 == 0:
            self._fit()
        elif d < self._a + self._b * t_rel:  # a new minimum lowers the envelope at once
            self._a = d - self._b * t_rel

    def _fit(self) -> None:
        s = self._samples
        if not s:
            return
        t_lo, t_hi = s[0][0], s[-1][0]
        span = t_hi - t_lo
        if len(s) < 8 or span < 1.0:
            self._a, self._b = min(d for _, d in s), 0.0
            return
        width = span / self.bins
        mins: dict[int, tuple[float, float]] = {}
        for t, d in s:
            k = min(int((t - t_lo) / width), self.bins - 1)
            if k not in mins or d < mins[k][1]:
                mins[k] = (t, d)
        pts = list(mins.values())
        n = len(pts)
        mt = sum(p[0] for p in pts) / n
        md = sum(p[1] for p in pts) / n
        stt = sum((p[0] - mt) ** 2 for p in pts)
        b = sum((p[0] - mt) * (p[1] - md) for p in pts) / stt if stt > 0 else 0.0
        a = md - b * mt
        # keep the line under every envelope point (a lower envelope, not a mean)
        a += min(p[1] - (a + b * p[0]) for p in pts)
        self._a, self._b = a, b

    @property
    def ready(self) -> bool:
        return bool(self._samples)

    def map(self, instr_ms: int) -> float:
        """Host-clock seconds for an instrument epoch (after at least one `add`)."""
        t_i = self.unwrap(instr_ms) / 1000.0
        rel = t_i - (self._t_origin_s or 0.0)
        return t_i + self._a + self._b * rel - self.reply_delay_s
