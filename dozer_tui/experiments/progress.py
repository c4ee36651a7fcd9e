"""The progress bar of a sweep or a tuning on stderr."""

from __future__ import annotations

import math
import sys
import time


class ProgressBar:
    """A bar with the count, the failures and the ETA on stderr: redrawn in place on a terminal,
    a line per tenth otherwise (logs of cluster jobs)."""

    def __init__(self, total: int, label: str, stream=None, width: int = 30) -> None:
        self.total, self.label, self.width = total, label, width
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.done = self.failed = 0
        self._t0 = time.monotonic()
        self._tenth = -1

    def update(self, failed: bool = False) -> None:
        self.done += 1
        self.failed += int(failed)
        self.draw()

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        elapsed = time.monotonic() - self._t0
        eta = elapsed / self.done * (self.total - self.done) if self.done else float("nan")
        bar = "#" * int(frac * self.width)
        fails = f", {self.failed} failed" if self.failed else ""
        return (f"{self.label} [{bar:<{self.width}}] {self.done}/{self.total} runs{fails}, "
                f"{elapsed:.0f} s, ETA {_duration(eta)}")

    def draw(self) -> None:
        if self.tty:
            self.stream.write("\r" + self.line() + ("\n" if self.done >= self.total else ""))
        else:
            tenth = int(10 * self.done / self.total) if self.total else 10
            if tenth == self._tenth and self.done < self.total:
                return
            self._tenth = tenth
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def finish(self) -> None:
        if self.tty and self.done < self.total:
            self.stream.write("\n")
            self.stream.flush()


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"
