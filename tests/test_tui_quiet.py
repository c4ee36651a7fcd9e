"""The run's garbage collections wait for the quiet slot after a control cycle (dozer_tui.tui.quiet)."""

from __future__ import annotations

import gc
from types import SimpleNamespace

from dozer_tui.tui import quiet
from dozer_tui.tui.quiet import QuietCollector, due_generation


class Cycle:
    """A runner as the collector sees it: seconds since its last cycle, a clock at 1x."""

    def __init__(self) -> None:
        self.since_s = 0.08  # mid-period: not quiet
        self.clock = SimpleNamespace(speed_factor=1.0)

    def seconds_since_cycle(self) -> float:
        return self.since_s


def make_garbage(n: int) -> None:
    for _ in range(n):
        a: list = []
        a.append(a)  # a cycle: only the collector frees it


def test_collections_wait_for_the_slot_and_the_collector_comes_back(monkeypatch):
    monkeypatch.setattr(quiet, "MAX_DEFER_S", 60.0)  # no fallback within the test
    was_enabled = gc.isenabled()
    runner = Cycle()
    collector = QuietCollector()
    collector.start(runner)
    try:
        assert not gc.isenabled()
        make_garbage(gc.get_threshold()[0] * 3)
        assert due_generation() is not None
        collector.tick()  # due, but mid-period: it waits
        assert collector.collections == [0, 0, 0] and due_generation() is not None
        runner.since_s = 0.01  # just after a cycle
        collector.tick()
        assert sum(collector.collections) == 1 and due_generation() is None
    finally:
        collector.stop()
    assert gc.isenabled() == was_enabled and gc.get_freeze_count() == 0
