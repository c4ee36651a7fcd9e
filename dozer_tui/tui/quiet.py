"""The quiet time after a control cycle, and the garbage collector moved into it.

While a run is active the UI puts its heavy work (plot redraws, garbage collection) just after a
control cycle: the command is out and the next wake-up is a period away, so the work holding the
GIL does not land on the control thread's wake-up.

Python's cyclic garbage collector otherwise runs whenever an allocation crosses its threshold, in
whichever thread allocates, and holds the GIL throughout: with the Live screen's many objects a
collection takes 5-20 ms (the oldest generation far more), and one that starts just before a
wake-up makes the control loop that late. `QuietCollector` turns the automatic collector off for
the run and does the same collections (same generations, same thresholds) from a UI timer in
the quiet slot; without cycles (lost lock, stale data) they go ahead after MAX_DEFER_S.
"""

from __future__ import annotations

import gc
import time

AFTER_CYCLE_SLOT_S = 0.03  # the quiet time after a cycle (wall s); the loop period is 0.1 s
MAX_DEFER_S = 0.3  # work waits at most this long for a quiet slot


def in_quiet_slot(runner, slot_s: float = AFTER_CYCLE_SLOT_S) -> bool:
    """The runner's last control cycle ended less than `slot_s` wall seconds ago (or it has not
    had one yet: nothing to disturb)."""
    since = runner.seconds_since_cycle()
    if since is None:
        return True
    return since / getattr(runner.clock, "speed_factor", 1.0) < slot_s


def due_generation() -> int | None:
    """The generation the automatic collector would collect now (its counts against its
    thresholds), None if none is due."""
    counts, thresholds = gc.get_count(), gc.get_threshold()
    if counts[0] <= thresholds[0]:
        return None
    return max(gen for gen in range(3) if counts[gen] > thresholds[gen])


class QuietCollector:
    """The garbage collector of one run, in the quiet slots (see the module's docstring).
    `start` and `stop` pair up; `tick` is called often (every 20 ms) on the UI thread."""

    def __init__(self) -> None:
        self.runner = None
        self._was_enabled = False
        self._due_since: float | None = None
        self.collections = [0, 0, 0]  # per generation (tests look at them)

    def start(self, runner) -> None:
        """The automatic collector off; what exists now (the program, the screens: some 10^5
        objects) frozen out of the collections, so that the oldest generation is cheap too."""
        if self.runner is None:
            self._was_enabled = gc.isenabled()
            gc.freeze()
        self.runner = runner
        self._due_since = None
        gc.disable()

    def stop(self) -> None:
        """The collector as it was, the frozen objects collectable again."""
        if self.runner is None:
            return
        self.runner = None
        gc.unfreeze()
        if self._was_enabled:
            gc.enable()

    def tick(self) -> None:
        if self.runner is None:
            return
        gen = due_generation()
        if gen is None:
            return
        now = time.monotonic()
        if self._due_since is None:
            self._due_since = now
        if now - self._due_since < MAX_DEFER_S and not in_quiet_slot(self.runner):
            return
        gc.collect(gen)
        self.collections[gen] += 1
        self._due_since = None
