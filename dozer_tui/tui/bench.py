"""The bench's `tui` section, which measures the app itself: control-loop lateness in real time
with the Live screen drawing, against the same run without a UI (`benchmarks.loop`).

`bench_tui` is the one entry the headless bench calls (a function-level import, so textual loads
only for this section; tests/test_import_hygiene.py allows that one edge).
"""

from __future__ import annotations

import asyncio
import os
import time
from pathlib import Path

from core.interfaces import RealClock
from dozer_tui.benchmarks.common import _ms, _progress
from dozer_tui.benchmarks.loop import (
    _jitter_options,
    _jitter_result,
    _sleep_baseline,
    _stop_when_done,
    measure_loop_jitter,
)

from .app import SAFE_STOP_WAIT_S, DozerApp


async def measure_live_jitter(seconds_sim: float = 60.0, speed_factor: float = 1.0, *,
                              sessions_dir: str | os.PathLike | None = None,
                              trajectory: str = "oval", speed_mps: float = 0.10,
                              size: tuple[int, int] = (120, 40), real_time: bool = False) -> dict:
    """Drive a simulated run with the Live screen drawing headless at its normal rates; stop
    after `seconds_sim` seconds of the run's clock.

    real_time False: the loop runs in lockstep on a `PacedClock` at `speed_factor`, and its
    lateness is the clock's, how late in wall time each wake-up came after its paced target.
    real_time True (the bench; `speed_factor` must be 1): the loop runs on a `RealClock`, as with
    real instruments, and its lateness is the runner's own (wake-up time minus the time it asked
    for, `RunResult.lateness_s`), measured exactly as `measure_loop_jitter` measures it without
    a UI. Returns {"lateness_s": [...] (that lateness times `speed_factor`, control-clock
    seconds), "status", "reason", "session_path", "summary", "sim_time_s", "cycles",
    "plot_updates", "p50_wall_ms", "p99_wall_ms", "max_wall_ms" (wall ms)}.
    """
    if real_time and speed_factor != 1.0:
        raise ValueError("a real-time measurement runs at 1x")
    options = _jitter_options(seconds_sim, speed_factor, sessions_dir, trajectory, speed_mps)
    app = DozerApp(options, install_signals=False, first_screen="live")
    async with app.run_test(size=size) as pilot:
        await pilot.pause()
        if not app.start_run(clock=RealClock() if real_time else None):
            raise RuntimeError(app.last_status)
        while app.run_ctx is None:
            if not app._starting.is_set() and app.run_ctx is None:
                raise RuntimeError(app.last_status or "the run did not start")
            await asyncio.sleep(0.02)
        runner = app.runner
        live = app.get_screen("live")
        t_start = runner.clock.now()
        while not _stop_when_done(runner, t_start, seconds_sim):
            await asyncio.sleep(0.05)
        plot_updates = live.plot_updates
        # the run ends with the instruments closed and then a switch to the Summary: leaving
        # run_test in between tears the Summary down while it mounts
        deadline = time.monotonic() + SAFE_STOP_WAIT_S
        while ((not app.run_ctx.closed or app.screen is not app.get_screen("summary"))
               and time.monotonic() < deadline):
            await asyncio.sleep(0.02)
        await pilot.pause()
    res = runner.result
    wall = None if real_time else getattr(runner.clock, "wall_lateness_s", None)
    late_wall_s = (list(wall) if wall is not None
                   else [x / speed_factor for x in res.lateness_s])
    return _jitter_result(runner, app.run_ctx.session_path, late_wall_s, speed_factor,
                          plot_updates)


def measure_live_jitter_sync(seconds_sim: float = 60.0, speed_factor: float = 1.0,
                             **kwargs) -> dict:
    """`measure_live_jitter` for callers without an event loop (the bench command)."""
    return asyncio.run(measure_live_jitter(seconds_sim, speed_factor, **kwargs))


TUI_GOAL_RATIO = 1.2  # p99 lateness with the Live screen / without a UI


def bench_tui(tmp: Path, speed_mps: float = 0.2, seconds_s: float = 45.0, rounds: int = 2) -> dict:
    """Control-loop lateness at 10 Hz in real time with the Live screen drawing, against the
    same run without a UI, and their p99 ratio. Both halves are the same simulated run on a
    `RealClock` (the loop's own wake-up lateness, as with real instruments); they alternate,
    `rounds` times `seconds_s` each, so that a change in the host's load hits both alike."""

    halves: dict[str, dict] = {"with_live_screen": {"lateness_s": [], "cycles": 0,
                                                    "plot_updates": 0, "status": []},
                               "without_ui": {"lateness_s": [], "cycles": 0, "status": []}}
    for r in range(1, rounds + 1):
        _progress(f"tui: round {r} of {rounds}: {seconds_s:g} s in real time with the Live screen")
        ui = measure_live_jitter_sync(seconds_s, 1.0, sessions_dir=tmp / "tui", speed_mps=speed_mps,
                                      real_time=True)
        _progress(f"tui: round {r} of {rounds}: the same run without a UI")
        bare = measure_loop_jitter(seconds_s, sessions_dir=tmp / "tui-bare", speed_mps=speed_mps)
        for name, res in (("with_live_screen", ui), ("without_ui", bare)):
            half = halves[name]
            half["lateness_s"] += res["lateness_s"]
            half["cycles"] += res["cycles"]
            half["status"].append(res["status"])
            if res["plot_updates"] is not None:
                half["plot_updates"] += res["plot_updates"]
    out: dict = {"machine_sleep_lateness_ms": _sleep_baseline(), "period_s": 0.1,
                 "speed_mps": speed_mps, "rounds": rounds, "seconds_per_run": seconds_s}
    for name, half in halves.items():
        late = half.pop("lateness_s")
        out[name] = {"lateness_ms": {"p50": _ms(late, 50), "p99": _ms(late, 99),
                                     "max": _ms(late, 100)}, **half}
    p99_ui = out["with_live_screen"]["lateness_ms"]["p99"]
    p99_bare = out["without_ui"]["lateness_ms"]["p99"]
    out["p99_ratio"] = round(p99_ui / p99_bare, 3) if p99_bare > 0 else None
    out["goal_ratio"] = TUI_GOAL_RATIO
    _progress(f"tui: p99 lateness {p99_ui:.2f} ms with the Live screen, {p99_bare:.2f} ms without "
              f"a UI: ratio {out['p99_ratio']} (goal <= {TUI_GOAL_RATIO})")
    return out
