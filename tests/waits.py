"""Waiting on a condition in tests: polled with a deadline, never a fixed sleep."""

import time


def wait_until(predicate, timeout_s: float = 2.0, step_s: float = 0.005) -> bool:
    """True as soon as `predicate()` holds, False if it still does not after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step_s)
    return predicate()


async def wait_until_ui(pilot, predicate, timeout: float = 5.0) -> None:
    """Poll `predicate` between UI pauses; fail after `timeout` seconds (no fixed sleeps)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"condition not met within {timeout} s")
        await pilot.pause(0.02)
