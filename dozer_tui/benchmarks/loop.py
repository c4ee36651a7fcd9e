"""Control-loop lateness without a UI: the headless half of the bench's `tui` section (the other
half, with the Live screen drawing, is `dozer_tui.tui.bench`), and the machine's sleep floor.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

from core.interfaces import RealClock
from core.numeric import percentile_ms
from core.session import resolve_sessions_dir
from core.trajectory import load_trajectory

from ..assembly import prepare_run
from ..options import RunOptions, setup_for_screens
from .common import _ms

if TYPE_CHECKING:
    from core.runner import Runner

RUN_END_WAIT_S = 15.0  # how long a stopped run may take to close its session


def _jitter_options(seconds_s: float, speed_factor: float, sessions_dir, trajectory: str,
                    speed_mps: float) -> RunOptions:
    """The options of a lateness measurement: enough laps that `seconds_s` ends the run first;
    sessions in a new temporary folder unless `sessions_dir` is given."""
    if sessions_dir is None:
        sessions_dir = tempfile.mkdtemp(prefix="dozer-bench-")
    options = RunOptions(trajectory=trajectory, speed_mps=speed_mps, speed_factor=speed_factor,
                         sessions_dir=resolve_sessions_dir(sessions_dir))
    length = load_trajectory(trajectory).length_m
    options.laps = max(1, math.ceil(seconds_s * speed_mps / length) + 1)
    return options


def _stop_when_done(runner: Runner, t_start_s: float, seconds_s: float) -> bool:
    """Ask the run to end once `seconds_s` of its clock have passed; True once it has ended.
    Reads the clock only (no snapshot): the waiting side must not cost the loop."""
    if runner.wait(0):
        return True
    if runner.clock.now() - t_start_s >= seconds_s:
        runner.request_stop(f"bench: {seconds_s:g} s of run time", status="completed")
    return False


def _jitter_result(runner: Runner, path: Path, late_wall_s: list[float], speed_factor: float,
                   plot_updates: int | None) -> dict:
    res = runner.result
    summary = None
    try:
        summary = json.loads((path / "summary.json").read_text())
    except (OSError, ValueError):
        pass
    return {"lateness_s": [x * speed_factor for x in late_wall_s], "status": res.status,
            "reason": res.reason, "session_path": str(path), "summary": summary,
            "sim_time_s": res.sim_time_s, "cycles": res.cycles, "plot_updates": plot_updates,
            "speed_factor": speed_factor,
            "p50_wall_ms": percentile_ms(late_wall_s, 50),
            "p99_wall_ms": percentile_ms(late_wall_s, 99),
            "max_wall_ms": percentile_ms(late_wall_s, 100)}


def measure_loop_jitter(seconds_s: float = 60.0, *,
                        sessions_dir: str | os.PathLike | None = None, trajectory: str = "oval",
                        speed_mps: float = 0.10) -> dict:
    """The other half of `measure_live_jitter(..., real_time=True)`: the same run, set up the
    same way (options, session, simulated rig, `RealClock`, the runner's own thread, the same
    stop rule), with no UI at all. Returns the same keys (plot_updates None)."""
    options = _jitter_options(seconds_s, 1.0, sessions_dir, trajectory, speed_mps)
    runner, writer, inst = prepare_run(setup_for_screens(options), RealClock())
    try:
        runner.start_thread()
        t_start = runner.clock.now()
        while not _stop_when_done(runner, t_start, seconds_s):
            runner.wait(0.05)
    finally:
        runner.wait(RUN_END_WAIT_S)
        inst.close()
    return _jitter_result(runner, Path(writer.path), list(runner.result.lateness_s), 1.0, None)


def _sleep_baseline(n: int = 200, period_s: float = 0.05) -> dict:
    """How late a bare time.sleep() wakes on this machine: the floor under any loop lateness."""
    late = []
    for _ in range(n):
        target = time.monotonic() + period_s
        time.sleep(period_s)
        late.append(time.monotonic() - target)
    return {"p50": _ms(late, 50), "p99": _ms(late, 99), "max": _ms(late, 100)}
