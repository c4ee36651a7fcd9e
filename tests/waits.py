"""Waiting on a condition in tests: polled with a deadline, never a fixed sleep.

A deadline only bounds a test that is broken: a passing test returns as soon as its condition
holds. The suite runs on shared hosts that are at times ten times slower than an idle one, so
every deadline a test names is stretched by DEADLINE_FACTOR."""

import time

DEADLINE_FACTOR = 4.0


def wait_until(predicate, timeout_s: float = 2.0, step_s: float = 0.005) -> bool:
    """True as soon as `predicate()` holds, False if it still does not after `timeout_s`."""
    deadline = time.monotonic() + timeout_s * DEADLINE_FACTOR
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step_s)
    return predicate()


async def wait_until_ui(pilot, predicate, timeout: float = 5.0) -> None:
    """Poll `predicate` between UI pauses; fail after `timeout` seconds (no fixed sleeps)."""
    deadline = time.monotonic() + timeout * DEADLINE_FACTOR
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not met within {timeout * DEADLINE_FACTOR:g} s")
        await pilot.pause(0.02)


def collect_until(poll, done, timeout_s: float = 3.0, step_s: float = 0.005) -> list:
    """Items of repeated `poll()` calls (each returns a list) until `done(items)` holds or
    `timeout_s` has passed; the caller asserts on what came."""
    items: list = []
    wait_until(lambda: items.extend(poll()) or done(items), timeout_s, step_s)
    return items


def raised_within(call, exc_type, timeout_s: float = 3.0):
    """The first `exc_type` that `call()` raises within `timeout_s` (called repeatedly), or None."""
    caught = []

    def raised() -> bool:
        try:
            call()
        except exc_type as exc:
            caught.append(exc)
            return True
        return False

    wait_until(raised, timeout_s)
    return caught[0] if caught else None
