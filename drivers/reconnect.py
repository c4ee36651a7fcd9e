"""Reconnecting to a serial port that went away: bounded retries with exponential backoff and a
state line that says what is going on ("port /dev/ttyUSB0 gone; retrying in 2 s (attempt 3 of
8)").

`retry_with_backoff(connect, ...)` calls `connect()` until it returns, waiting `Backoff`'s delays
in between with the caller's `wait` (an Event's wait in a program, a fake in the tests: no time
passes there), and reports each state through `report`. Used by `dozer-tui instrument track` and
the TUI's Connect screen; neither restarts the program.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TypeVar

from core.interfaces import InstrumentError

from .serial_lines import device_gone, was_opened

T = TypeVar("T")


@dataclass(frozen=True)
class Backoff:
    """Delays between attempts: `first_s`, times `factor` each attempt, at most `max_s`;
    `attempts` tries in all (0: none, give up at once)."""

    attempts: int = 8
    first_s: float = 0.5
    factor: float = 2.0
    max_s: float = 8.0

    def delay_s(self, attempt: int) -> float:
        """The wait before attempt `attempt` (1-based)."""
        return min(self.max_s, self.first_s * self.factor ** (attempt - 1))

    def total_s(self) -> float:
        return sum(self.delay_s(k) for k in range(1, self.attempts + 1))


class ReconnectCancelled(Exception):
    """The caller's `wait` said stop (the operator left the screen, the program is ending)."""


def missing_ports(urls: Iterable[str]) -> list[str]:
    """The device paths among `urls` that do not exist now (a URL such as socket://h:p is never
    reported missing: only opening it can tell)."""
    return [u for u in urls if device_gone(u)]


def retry_with_backoff(connect: Callable[[], T], *, ports: Iterable[str], backoff: Backoff,
                       wait: Callable[[float], bool], report: Callable[[str], None],
                       problem: str) -> T:
    """`connect()` again and again until it returns, up to `backoff.attempts` tries.

    Before each try the wait of `backoff` passes (`wait(seconds)` returns True to cancel:
    ReconnectCancelled). A device path of `ports` that does not exist is not tried: the state
    says "port P gone" (if this process had it open before) or "port P not found"; `problem`
    is what went wrong before (shown while every port is there). A try that
    raises InstrumentError reports that error. After the last try: InstrumentError with the
    last state and how long it was tried.
    """
    ports = list(ports)
    for attempt in range(1, backoff.attempts + 1):
        delay = backoff.delay_s(attempt)
        report(f"{port_problem(ports) or problem}; retrying in {delay:g} s "
               f"(attempt {attempt} of {backoff.attempts})")
        if wait(delay):
            raise ReconnectCancelled()
        problem = port_problem(ports)
        if problem:
            continue
        try:
            return connect()
        except InstrumentError as exc:
            problem = str(exc)
    raise InstrumentError(f"{port_problem(ports) or problem}; gave up after "
                          f"{backoff.attempts} attempts over {backoff.total_s():g} s")


def port_problem(ports: Iterable[str]) -> str:
    """"port P gone" (opened before) / "port P not found" for the first missing device path of
    `ports`, else ""."""
    for url in missing_ports(ports):
        return f"port {url} gone" if was_opened(url) else f"port {url} not found"
    return ""


def gone_ports(urls: Iterable[str]) -> list[str]:
    """The missing device paths among `urls` that this process had open before: ports that went
    away (worth waiting for), not names that were never there (a typo is reported at once)."""
    return [u for u in missing_ports(urls) if was_opened(u)]
