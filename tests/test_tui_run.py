"""Simulated runs driven through the TUI: a whole session, and every way of stopping one early
(SIGHUP as from a dropped SSH connection, quitting, the emergency-stop key on another screen)."""

from __future__ import annotations

import functools
import os
import signal
from pathlib import Path

import numpy as np
import pytest
from waits import wait_until_ui

from core.session import load_session
from dozer_tui.options import RunOptions
from dozer_tui.tui.app import DozerApp
from dozer_tui.tui.bench import measure_live_jitter

wait_until = functools.partial(wait_until_ui, timeout=10.0)  # whole runs: longer waits


def screen_name(app) -> str:
    return type(app.screen).__name__


async def wait_for_summary(app, pilot, timeout: float = 10.0) -> None:
    """A run's end switches to the Summary, which then loads the session: wait for both, so the
    app is never torn down while the Summary mounts (NoMatches '#head')."""
    await wait_until(pilot, lambda: screen_name(app) == "SummaryScreen"
                     and app.screen.summary is not None, timeout=timeout)


@pytest.mark.slow
async def test_full_simulated_session_through_the_ui(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(100, 30)) as pilot:
        # Connect: the simulator at 50x at most (2 laps of 11 m at 0.2 m/s = 110 s simulated). The
        # simulation runs in lockstep with the loop, so a host that cannot keep up only makes the
        # run slower, never different.
        await wait_until(pilot, lambda: screen_name(app) == "ConnectScreen")
        app.screen.query_one("#factor").value = 50.0
        await wait_until(pilot, lambda: app.options.speed_factor == 50.0)
        await pilot.press("n")
        # Trajectory: the oval, 2 laps at 0.2 m/s, typed in
        await wait_until(pilot, lambda: screen_name(app) == "TrajectoryScreen")
        await wait_until(pilot, lambda: app.options.trajectory_obj is not None)
        for field, text in (("#laps", "2"), ("#speed", "0.2")):
            app.screen.query_one(field).focus()
            await pilot.press("ctrl+a", "ctrl+k", *text)
        await wait_until(pilot, lambda: app.options.laps == 2 and app.options.speed_mps == 0.2)
        app.screen.query_one("#shape").focus()
        await pilot.press("n")
        # Live: start, watch it run, end on the Summary
        await wait_until(pilot, lambda: screen_name(app) == "LiveScreen")
        await pilot.press("s")
        await wait_until(pilot, lambda: app.runner is not None)
        live = app.get_screen("live")
        await wait_until(pilot, lambda: app.runner.snapshot().lap >= 1)
        await wait_for_summary(app, pilot, timeout=40)
        text = str(app.screen.query_one("#measured").render())
        assert "Lap 2" in text and "All Laps" in text
        assert "True RMS" in str(app.screen.query_one("#true").render())
        assert live.plot_updates >= 1
    session = load_session(app.run_ctx.session_path)
    assert session.status == "completed", session.manifest.get("exit_reason")
    assert session.manifest["laps_completed"] == 2
    assert session.summary["rms_mm"]["all"]["total"] is not None
    assert app.run_ctx.closed


async def _start_slow_run(app, pilot, factor: float = 5.0) -> None:
    app.options.speed_factor = factor
    app.goto("live")
    await wait_until(pilot, lambda: screen_name(app) == "LiveScreen")
    await pilot.press("s")
    await wait_until(pilot, lambda: app.runner is not None
                     and app.runner.snapshot().phase == "running"
                     and app.runner.snapshot().lap >= 1)


async def test_sighup_during_a_run_stops_the_tracks_and_aborts_the_session(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=True)
    async with app.run_test(size=(80, 24)) as pilot:
        await _start_slow_run(app, pilot)
        sink = app.run_ctx.inst.sink
        assert not sink.stopped
        if signal.SIGHUP in app._signals:
            os.kill(os.getpid(), signal.SIGHUP)  # what a dropped SSH connection delivers
        else:  # handlers could not be installed here: take the same path by hand
            app.on_stop_signal(signal.SIGHUP)
        await wait_until(pilot, lambda: app.runner.wait(0))
        await wait_until(pilot, lambda: app.run_ctx.closed)
    assert app.signals_received == ["SIGHUP"]
    assert app.return_code == 1  # the README: 1 when a run did not complete, signals too
    assert sink.stopped
    session = load_session(app.run_ctx.session_path)
    assert session.status == "aborted"
    assert "SIGHUP" in session.manifest["exit_reason"]


async def test_quit_during_a_run_stops_safely_first(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await _start_slow_run(app, pilot)
        await pilot.press("q")  # asks first: "n" carries on
        await wait_until(pilot, lambda: screen_name(app) == "QuitDialog")
        await pilot.press("n")
        await wait_until(pilot, lambda: screen_name(app) != "QuitDialog")
        assert not app.runner.wait(0) and not app.run_ctx.inst.sink.stopped
        await pilot.press("q")
        await wait_until(pilot, lambda: screen_name(app) == "QuitDialog")
        await pilot.press("y")
        await wait_until(pilot, lambda: app.run_ctx.closed)
    assert app.return_code == 1  # the laps were not driven
    session = load_session(app.run_ctx.session_path)
    assert session.status == "aborted"
    assert "quit" in session.manifest["exit_reason"]
    assert app.run_ctx.inst.sink.stopped
    # what run_app prints after exit: the outcome and where the session is, not "running"
    assert app.last_status.startswith("run aborted: quit by the operator")
    assert str(app.run_ctx.session_path) in app.last_status


async def test_emergency_stop_works_on_another_screen(tmp_path):
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await _start_slow_run(app, pilot)
        await pilot.press("f2")  # a screen with inputs: ctrl+e must still be the e-stop
        await wait_until(pilot, lambda: screen_name(app) == "ConnectScreen")
        app.screen.query_one("#seed").focus()
        await pilot.press("ctrl+e")
        assert app.run_ctx.inst.sink.stopped  # at once, not at the next cycle
        await wait_for_summary(app, pilot)
    session = load_session(app.run_ctx.session_path)
    assert session.status == "aborted"
    assert "emergency stop" in session.manifest["exit_reason"]


async def test_measure_live_jitter_returns_the_lateness(tmp_path):
    result = await measure_live_jitter(4.0, 10.0, sessions_dir=tmp_path, speed_mps=0.2)
    assert result["status"] == "completed"
    assert len(result["lateness_s"]) > 20
    # the percentiles are those of the lateness list, in wall ms (control-clock s / 10x)
    late_ms = sorted(x * 1000.0 / 10.0 for x in result["lateness_s"])
    assert result["max_wall_ms"] == pytest.approx(late_ms[-1])
    assert late_ms[0] <= result["p50_wall_ms"] <= result["p99_wall_ms"] <= result["max_wall_ms"]
    assert result["p99_wall_ms"] == pytest.approx(float(np.percentile(late_ms, 99)))
    assert Path(result["session_path"]).is_dir()
    assert result["summary"] is not None


async def test_live_redraws_wait_for_the_quiet_slot_after_a_control_cycle(tmp_path, monkeypatch):
    """Every redraw during a run follows a quiet-slot check that found the last control cycle
    less than a slot ago. The check's own reading is what is asserted, not the time when the
    redraw ran: on a loaded host the redraw itself may start late, which says nothing about
    the screen's choice of moment."""
    from dozer_tui.tui.screens import live as live_mod

    # no fallback within the test: on a loaded host a redraw that waited MAX_DEFER_S for a slot
    # (as designed, for runs without cycles) would otherwise go ahead outside one
    monkeypatch.setattr(live_mod, "MAX_DEFER_S", 60.0)
    tick = {"in": False, "check": None}  # the quiet-slot check of the tick under way

    def checked(runner, *args):
        since = runner.seconds_since_cycle()
        tick["check"] = since
        return since is None or since / getattr(runner.clock, "speed_factor", 1.0) < \
            live_mod.AFTER_CYCLE_SLOT_S

    real_tick = live_mod.LiveScreen._tick

    def ticking(self):
        tick.update({"in": True, "check": None})
        try:
            real_tick(self)
        finally:
            tick["in"] = False

    monkeypatch.setattr(live_mod, "in_quiet_slot", checked)
    monkeypatch.setattr(live_mod.LiveScreen, "_tick", ticking)
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(100, 30)) as pilot:
        await _start_slow_run(app, pilot, factor=1.0)  # real time: cycles 0.1 s apart
        screen = app.screen
        seen = []
        for name in ("refresh_numbers", "refresh_plots"):
            original = getattr(screen, name)

            def recording(*args, original=original, name=name):
                if not app.run_active or app.runner.seconds_since_cycle() is None:
                    pass
                elif not tick["in"]:  # a redraw outside the tick's check: fails below
                    seen.append((name, "outside the tick"))
                elif tick["check"] is not None:  # (None: checked before the first cycle)
                    seen.append((name, tick["check"]))
                original(*args)

            setattr(screen, name, recording)
        # wait on the very counts asserted below: 3 plot redraws and 10 redraws in all
        await wait_until(pilot, lambda: sum(n == "refresh_plots" for n, _ in seen) >= 3
                         and len(seen) >= 10, timeout=30)
        app.runner.request_stop("test: enough")
        await wait_until(pilot, lambda: app.runner.wait(0))
        await wait_for_summary(app, pilot)
    slots = [s for _, s in seen]
    assert len(slots) >= 10
    assert "outside the tick" not in slots, seen
    assert max(slots) < live_mod.AFTER_CYCLE_SLOT_S, sorted(slots)[-5:]
