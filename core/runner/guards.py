"""The guards of the control loop: each a small check with its own reason for a stop.

Two kinds. Loop guards (`LOOP_GUARDS`, plus `stop_request` before the positions are read) run on
every pass of the loop, new position or not: they watch the instruments, the session files and
the clock. Cycle guards run in a control cycle's guard stage on the newest estimate: the lap
run's envelope (`DeviationLimit`, `HeadingLimit`, `FloorRectangle`, `FrozenStation`, composed in
`core.runner.envelope.Envelope`) and the calibration drives' (`FloorRectangle` of the
calibration floor, `FrozenStation`, `OverSpeed`, `StandingStill`). A guard answers None (or "") while all is
well; a loop guard's answer is the `Stop` that `ControlLoop._finish` carries out.
"""

from __future__ import annotations

import math
from collections import deque
from typing import TYPE_CHECKING, Any, Protocol

from ..interfaces import LockState
from .records import Stop

if TYPE_CHECKING:
    from ..trajectory.frame import LocalFrame


class ControlLoop(Protocol):
    """What a loop guard reads of the loop (`core.runner.loop.ControlLoop`, which imports the
    guards: this protocol keeps the import one way)."""

    _lock: Any
    _stop_request: tuple[str, str] | None
    _first: bool
    source: Any
    writer: Any
    age_s: float
    age_limit_s: float
    max_age_s: float
    _deadline_s: float
    _deadline_reason: str


# ---- loop guards: (loop, now) -> Stop | None ------------------------------------------------------

def stop_request(loop: ControlLoop, now: float) -> Stop | None:
    """The operator's stop or an e-stop, asked from another thread (`request_stop`, `estop`)."""
    with loop._lock:
        req = loop._stop_request
    return None if req is None else Stop(req[0], req[1], "stop request")


def lock_lost(loop: ControlLoop, now: float) -> Stop | None:
    """The total station says it lost the prism (after the first position: not while locking)."""
    if not loop._first and loop.source.lock_state() == LockState.LOST:
        return Stop("aborted", "the total station lost the prism; tracks stopped. "
                    "Check the line of sight to the prism, then start again", "lock lost")
    return None


def write_error(loop: ControlLoop, now: float) -> Stop | None:
    """The session writer could not write its files: a run without its record is stopped."""
    writer = loop.writer
    if writer is not None and writer.error:
        return Stop("aborted", f"the session files cannot be written ({writer.error}); tracks "
                    f"stopped. {writer.error_advice}", "write error")
    return None


def stale_measurements(loop: ControlLoop, now: float) -> Stop | None:
    """No position for longer than `[run] max_measurement_age_s` (plus a grace for the first)."""
    age = loop.age_s
    if age > loop.age_limit_s:
        return Stop("aborted", f"stale measurements: no position arrived for {age:.2f} s "
                    f"(limit {loop.max_age_s:.2f} s); tracks stopped. Check the prism's line of "
                    "sight and the instrument link, then start again", "stale measurements")
    return None


def deadline(loop: ControlLoop, now: float) -> Stop | None:
    """The run took `[run] max_duration_factor` times its nominal time (plus 10 s)."""
    if now > loop._deadline_s:
        return Stop("aborted", loop._deadline_reason, "deadline")
    return None


# in this order after each pass's cycle (the stop request is checked before the positions are read)
LOOP_GUARDS = (lock_lost, write_error, stale_measurements, deadline)


# ---- cycle guards: a reason, or "" inside the limit ----------------------------------------------

class DeviationLimit:
    """|lateral deviation| beyond `[run] max_lateral_deviation_m`."""

    name = "lateral deviation"

    def __init__(self, max_m: float) -> None:
        self.max_m = max_m

    def __call__(self, dev_m: float) -> str:
        if abs(dev_m) > self.max_m:
            return (f"safety stop: lateral deviation {dev_m * 1000:+.1f} mm beyond the limit "
                    f"{self.max_m * 1000:.1f} mm ([run] max_lateral_deviation_m)")
        return ""


class HeadingLimit:
    """|heading error| beyond `[run] max_heading_error_rad` (no check without a heading yet)."""

    name = "heading error"

    def __init__(self, max_rad: float) -> None:
        self.max_rad = max_rad

    def __call__(self, heading_err_rad: float | None) -> str:
        if heading_err_rad is not None and abs(heading_err_rad) > self.max_rad:
            return (f"safety stop: heading error {heading_err_rad:+.3f} rad beyond the limit "
                    f"{self.max_rad:.3f} rad ([run] max_heading_error_rad)")
        return ""


class FloorRectangle:
    """A point outside the floor rectangle `bounds` (E min, E max, N min, N max, in the loop's
    frame); the message names the file's coordinates (`frame`) and where the rectangle comes from."""

    name = "floor"

    def __init__(self, bounds: tuple[float, float, float, float], frame: LocalFrame,
                 point: str, rectangle: str, origin: str) -> None:
        self.bounds = bounds
        self.frame = frame
        self.point, self.rectangle, self.origin = point, rectangle, origin

    def __call__(self, e_m: float, n_m: float) -> str:
        e0, e1, n0, n1 = self.bounds
        if e0 <= e_m <= e1 and n0 <= n_m <= n1:
            return ""
        fe, fn = self.frame.e_m, self.frame.n_m
        return (f"safety stop: {self.point} ({fe + e_m:.3f}, {fn + n_m:.3f}) m left the "
                f"{self.rectangle} E {fe + e0:.2f}..{fe + e1:.2f}, N {fn + n0:.2f}..{fn + n1:.2f} m "
                f"({self.origin})")


class FrozenStation:
    """The total station repeats one position `REPEATS` times while the dozer is commanded to
    move (an instrument that froze its output)."""

    name = "frozen station"
    REPEATS = 5

    def __init__(self) -> None:
        self._last_pos: tuple[float, float] | None = None
        self._repeats = 0

    def __call__(self, e_m: float, n_m: float, moving: bool) -> str:
        self._repeats = self._repeats + 1 if (e_m, n_m) == self._last_pos and moving else 0
        self._last_pos = (e_m, n_m)
        if self._repeats >= self.REPEATS - 1:
            return (f"safety stop: the total station repeated one position {self.REPEATS} "
                    f"times while the dozer was commanded to move")
        return ""


class OverSpeed:
    """The guided point faster than a limit over the last `window_s` (a runaway track): the
    speed from the chord between the oldest and the newest position of the window."""

    name = "over speed"

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self._window: deque = deque()

    def reset(self) -> None:
        self._window.clear()

    def __call__(self, t_s: float, e_m: float, n_m: float, limit_mps: float) -> str:
        w = self._window
        w.append((t_s, e_m, n_m))
        while t_s - w[0][0] > self.window_s:
            w.popleft()
        span_s = t_s - w[0][0]
        if span_s < 0.8 * self.window_s:
            return ""
        speed = math.hypot(e_m - w[0][1], n_m - w[0][2]) / span_s
        if speed > limit_mps:
            return (f"safety stop: the dozer drove at {speed:.3f} m/s, beyond the "
                    f"{limit_mps:.3f} m/s this drive allows: a runaway track?")
        return ""


class StandingStill:
    """The dozer moves more than `tolerance_m` from where it stood while its tracks are
    commanded to stop (a runaway track, or someone pushing it): watched from `watch(e, n)` on."""

    name = "standing still"

    def __init__(self, tolerance_m: float) -> None:
        self.tolerance_m = tolerance_m
        self._at: tuple[float, float] | None = None

    def watch(self, e_m: float, n_m: float) -> None:
        self._at = (e_m, n_m)

    def release(self) -> None:
        self._at = None

    @property
    def watching(self) -> bool:
        return self._at is not None

    def __call__(self, e_m: float, n_m: float) -> str:
        if self._at is None:
            return ""
        moved_m = math.hypot(e_m - self._at[0], n_m - self._at[1])
        if moved_m > self.tolerance_m:
            return (f"safety stop: the dozer moved {moved_m:.3f} m while its tracks were "
                    f"commanded to stop (limit {self.tolerance_m:.3f} m): a runaway track?")
        return ""
