"""Lockstep simulation: the plant and the simulated instruments advance only with the loop, so a
paced run (`PacedClock`), a TUI run and a run stalled by SIGSTOP write the same bytes as the
virtual-clock batch run of the same seed. And the lateness of real-time cycles (`late_s`)."""

from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from waits import wait_until, wait_until_ui

from core.config import build_config
from core.interfaces import PacedClock, VirtualClock
from core.session import load_session, recompute_summary
from core.trajectory import load_trajectory
from dozer_tui.assembly import prepare_run
from dozer_tui.cli import main
from dozer_tui.options import RunOptions, Setup
from dozer_tui.tui.app import DozerApp

FILES = ("samples.csv", "measurements.csv")
ARGS = ["--laps", "1", "--speed", "0.2", "--seed", "5"]  # 55 s simulated


class FakeWall:
    """A wall clock that moves only when slept on or told to (a stalled process)."""

    def __init__(self) -> None:
        self.t = 100.0
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.t += s


def test_paced_clock_waits_for_the_wall_clock_at_its_factor():
    wall = FakeWall()
    clock = PacedClock(10.0, wall=wall, sleep=wall.sleep)
    for k in range(1, 11):
        clock.sleep_until(k * 0.1)
        assert clock.now() == k * 0.1  # virtual time jumps to the deadline
    assert wall.slept == pytest.approx([0.01] * 10)
    assert clock.effective_factor == pytest.approx(10.0)
    clock.sleep_until(0.5)  # the past: no sleep, no change
    assert clock.now() == pytest.approx(1.0) and len(wall.slept) == 10


def test_a_late_host_slows_the_run_and_a_stall_rebases_without_a_burst():
    wall = FakeWall()
    clock = PacedClock(10.0, wall=wall, sleep=wall.sleep)
    clock.sleep_until(0.1)
    wall.t += 0.03  # the loop took 30 ms (its budget is 10 ms): late, within the catch-up limit
    clock.sleep_until(0.2)
    clock.sleep_until(0.3)  # ... so the pacing catches up: no sleep while behind
    assert wall.slept == pytest.approx([0.01])
    assert list(clock.wall_lateness_s) == pytest.approx([0.0, 0.02, 0.01])
    assert clock.rebases == 0
    clock.sleep_until(0.45)  # caught up: 5 ms to wait
    assert wall.slept == pytest.approx([0.01, 0.005])
    n = len(wall.slept)
    wall.t += 10.0  # SIGSTOP ... SIGCONT: 10 s of wall time with no loop
    clock.sleep_until(0.5)
    assert len(wall.slept) == n  # late: no sleep
    assert clock.wall_lateness_s[-1] == pytest.approx(10.0 - 0.005)
    assert clock.rebases == 1
    for k in range(6, 16):  # after the stall: paced again from now, not racing to catch up
        clock.sleep_until(k * 0.1)
    assert wall.slept[n:] == pytest.approx([0.01] * 10)


def test_the_effective_factor_follows_a_slow_host():
    wall = FakeWall()
    clock = PacedClock(50.0, wall=wall, sleep=wall.sleep)
    for k in range(1, 60):
        wall.t += 0.004  # each cycle costs 4 ms; 0.1 s / 50 = 2 ms: the host cannot keep up
        clock.sleep_until(k * 0.1)
    assert clock.effective_factor == pytest.approx(25.0)
    assert wall.slept == []  # never a sleep: the run just runs slower
    assert clock.rebases == 2  # the lag grows 2 ms a cycle: re-based each time it passes 50 ms


def test_a_speed_factor_must_be_positive():
    with pytest.raises(Exception, match="positive"):
        PacedClock(0.0)


def _run(tmp_path: Path, clock) -> Path:
    cfg = build_config("nominal", overrides={"run": {"laps": 1, "speed_mps": 0.2, "seed": 5}})
    setup = Setup(cfg=cfg, trajectory=load_trajectory("oval"), sessions_dir=tmp_path)
    runner, writer, inst = prepare_run(setup, clock)
    try:
        result = runner.run()
    finally:
        inst.close()
    assert result.status == "completed", result.reason
    return writer.path


def _batch(sessions_dir: Path, *extra: str) -> Path:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        assert main(["--batch", *ARGS, *extra, "--sessions-dir", str(sessions_dir)]) == 0
    line = [ln for ln in out.getvalue().splitlines() if ln.startswith("session: ")][-1]
    return Path(line.removeprefix("session: "))


def assert_same_bytes(a: Path, b: Path) -> int:
    for name in FILES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    cycles = len((a / "samples.csv").read_bytes().splitlines()) - 1
    print(f"lockstep identity: {cycles} cycles compared")
    return cycles


def test_virtual_and_paced_runs_write_the_same_bytes(tmp_path):
    virtual = _run(tmp_path / "v", VirtualClock())
    paced = _run(tmp_path / "p", PacedClock(200.0))
    assert assert_same_bytes(virtual, paced) > 400
    assert load_session(paced).manifest["late_cycles"] == 0


def test_batch_speed_factor_paces_and_writes_the_same_bytes(tmp_path):
    virtual = _batch(tmp_path / "v")
    paced = _batch(tmp_path / "p", "--speed-factor", "200")
    assert_same_bytes(virtual, paced)


def test_a_stalled_paced_batch_run_writes_the_same_bytes(tmp_path):
    virtual = _batch(tmp_path / "v")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen([sys.executable, "-m", "dozer_tui", "--batch", *ARGS,
                             "--speed-factor", "20", "--sessions-dir", str(tmp_path / "p")],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, text=True)
    try:
        def rows() -> int:
            found = list((tmp_path / "p").glob("*/samples.csv"))
            return len(found[0].read_bytes().splitlines()) if found else 0

        assert wait_until(lambda: rows() > 50, timeout_s=30.0), "the paced run did not start"
        proc.send_signal(signal.SIGSTOP)
        stalled_at = rows()
        # the stall: wall time passes, the process does not (nothing to wait on but the time)
        assert not wait_until(lambda: proc.poll() is not None, timeout_s=1.5)
        assert rows() == stalled_at
        proc.send_signal(signal.SIGCONT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0
    assert stalled_at < 500  # stopped mid-run (550 rows in all)
    paced = Path([ln for ln in out.splitlines() if ln.startswith("session: ")][-1][9:])
    assert_same_bytes(virtual, paced)


@pytest.mark.slow
async def test_a_tui_run_writes_the_batch_run_bytes_and_shows_its_factor(tmp_path):
    virtual = _batch(tmp_path / "v")
    options = RunOptions(sessions_dir=tmp_path / "tui", laps=1, speed_mps=0.2, seed=5,
                         speed_factor=100.0)
    app = DozerApp(options, install_signals=False, first_screen="live")
    seen: list[str] = []
    async with app.run_test(size=(120, 40)) as pilot:
        await pilot.pause()
        assert app.start_run()
        await wait_until_ui(pilot, lambda: app.runner is not None, timeout=10)

        def factor_shown() -> bool:
            seen.append(str(app.screen.query_one("#warn").render()))
            return ("x of 100x" in seen[-1] or "| sim 100x" in seen[-1]
                    or "below the chosen 100x" in seen[-1])

        await wait_until_ui(pilot, lambda: factor_shown() or app.runner.wait(0), timeout=20)
        await wait_until_ui(pilot, lambda: app.runner.wait(0), timeout=30)
        await wait_until_ui(pilot, lambda: app.run_ctx is not None and app.run_ctx.closed,
                            timeout=10)
        await pilot.pause()
    assert app.runner.result.status == "completed", app.runner.result.reason
    assert any("x of 100x" in text or "| sim 100x" in text or "below the chosen 100x" in text
               for text in seen), seen[-3:]
    assert app.runner.clock.effective_factor > 0
    assert_same_bytes(virtual, app.run_ctx.session_path)


class LateClock(VirtualClock):
    """Virtual time that wakes `late_s` after every `every`-th deadline: a host that keeps a
    real-time loop waiting, reproducibly."""

    def __init__(self, late_s: float, every: int) -> None:
        super().__init__()
        self.late_s, self.every, self.sleeps = late_s, every, 0

    def sleep_until(self, t_s: float) -> None:
        self.sleeps += 1
        if t_s > self.t_s and self.sleeps % self.every == 0:
            t_s += self.late_s
        super().sleep_until(t_s)


def test_late_cycles_are_recorded_counted_and_warned(tmp_path):
    cfg = build_config("nominal", overrides={"run": {"laps": 1, "speed_mps": 0.2, "seed": 5}})
    setup = Setup(cfg=cfg, trajectory=load_trajectory("oval"), sessions_dir=tmp_path)
    runner, writer, inst = prepare_run(setup, LateClock(0.08, every=7))
    warned: list[str] = []
    orig = runner._cycle

    def cycle(*args):
        out = orig(*args)
        warned.extend(w for w in runner.snapshot().warnings if w.startswith("LATE"))
        return out

    runner._cycle = cycle
    try:
        result = runner.run()
    finally:
        inst.close()
    assert result.status == "completed", result.reason
    session = load_session(writer.path)
    late = session.samples["late_s"]
    n_late = int(np.count_nonzero(late > 0.05))
    assert n_late > 10 and np.count_nonzero(late) >= n_late
    assert session.manifest["late_limit_s"] == 0.05
    assert session.manifest["late_cycles"] == n_late == session.summary["late_cycles"]
    recomputed = recompute_summary(writer.path)
    recomputed.pop("recomputed_from")
    assert session.summary == recomputed
    assert session.summary["late_max_s"] == pytest.approx(float(late.max()))
    assert warned and "ms late" in warned[0]
