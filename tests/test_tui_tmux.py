"""The TUI in a real terminal: dozer-tui inside a detached tmux session, driven with send-keys and
read back with capture-pane. Skipped only where tmux is not installed."""

from __future__ import annotations

import json
import os
import re
import shutil
import time
from pathlib import Path

import pytest
from tuihelp import Tmux, footer, wait_footer

pytestmark = pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed")


def test_a_lap_started_and_quit_in_a_real_terminal(tmp_path):
    sessions = tmp_path / "sessions"
    tmux = Tmux(f"dozer-tui-test-{os.getpid()}")
    tmux.start_dozer(["--sessions-dir", str(sessions), "--speed-factor", "10", "--laps", "1",
                      "--speed", "0.2"], 100, 30)
    try:
        tmux.wait_for("Connect: where positions come from")
        screen = tmux.wait_for("Simulator")  # the rest of the screen draws a moment later
        assert "10x" in screen
        assert "E-STOP" in screen  # the footer names the emergency stop
        tmux.keys("F5")
        tmux.wait_for("press s to start")
        tmux.keys("s")
        tmux.wait_for("phase       running")
        tmux.wait_for("lap         1 of 1")  # lap 0 until the loop has crossed the start
        tmux.wait_for("reference")  # the track map was drawn (plot legend)
        tmux.keys("q")  # quit with a run active: asks, then the safe stop
        tmux.wait_for("Stop the run and quit?")
        tmux.keys("y")
        screen = tmux.wait_for("EXIT=", timeout=20)
        assert "EXIT=1" in screen
    finally:
        tmux.kill()
    folders = [p for p in sessions.iterdir() if (p / "manifest.json").exists()]
    assert len(folders) == 1
    manifest = json.loads((folders[0] / "manifest.json").read_text())
    assert manifest["status"] == "aborted"
    assert "quit" in manifest["exit_reason"]


def test_closing_the_terminal_mid_run_stops_safely(tmp_path):
    """tmux kill-session sends SIGHUP, as a dropped SSH connection does without tmux."""
    sessions = tmp_path / "sessions"
    tmux = Tmux(f"dozer-tui-hup-{os.getpid()}")
    tmux.start_dozer(["--sessions-dir", str(sessions), "--speed-factor", "5", "--laps", "1",
                      "--speed", "0.2"], 100, 30, then="")
    try:
        tmux.wait_for("Connect: where positions come from")
        tmux.keys("F5")
        tmux.wait_for("press s to start")
        tmux.keys("s")
        tmux.wait_for("phase       running")
        folder = next(p for p in sessions.iterdir() if (p / "manifest.json").exists())
        pid = json.loads((folder / "manifest.json").read_text())["process"]["pid"]
        tmux.run("kill-session", "-t", tmux.session)
        deadline = time.monotonic() + 20
        manifest = {}
        while time.monotonic() < deadline:
            manifest = json.loads((folder / "manifest.json").read_text())
            if manifest["status"] != "running" and not _alive(pid):
                break
            time.sleep(0.1)
    finally:
        tmux.kill()
    assert manifest["status"] == "aborted"
    assert "SIGHUP" in manifest["exit_reason"]
    assert not _alive(pid)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat[stat.rindex(")") + 2] not in "ZX"
    except OSError:
        return False
    return True


def test_labels_are_whole_at_80x24_on_every_screen(tmp_path):
    """Issue 14's truncations, read off a real 80x24 terminal: each label whole, `q Quit` in
    every footer, help from the top, a completed run's Live numbers, the Sessions columns."""
    sessions = tmp_path / "sessions"
    tmux = Tmux(f"dozer-tui-80x24-{os.getpid()}")
    tmux.start_dozer(["--sessions-dir", str(sessions), "--speed-factor", "20", "--laps", "1",
                      "--speed", "0.2"], 80, 24)
    try:
        screen = tmux.wait_for("Connect: where positions come from")
        assert "F2-F7 screens" in footer(wait_footer(tmux))
        tmux.keys("F3")
        tmux.wait_for("[ ] ask before each drive")
        screen = wait_footer(tmux, "l Library")
        assert "q Quit" in footer(screen)
        assert "[x] extend p to the library" in screen
        assert "p values %, comma-separated" in screen
        assert " 60,70,80,90,95,105,110,120,130,140\n" in screen + "\n"  # the field, whole
        tmux.keys("l")  # the library, below the fold: one key away
        tmux.wait_for("none: ideal eq. (9)")
        tmux.keys("F4")
        tmux.wait_for("[x] Pre-control (feed-forward) ")
        screen = wait_footer(tmux, "l File")
        assert "[x] Kalman filter" in screen and "q Quit" in footer(screen)
        screen = tmux.wait_for("kappa1")  # the segment table's last column, whole
        assert "at m   len m  kappa0  kappa1" in screen
        assert "kappa0/1: curvature at start/end [1/m]" in screen
        tmux.keys("F1")
        screen = tmux.wait_for("Escape closes this help")
        first = next(line for line in screen.splitlines() if "Escape" in line)
        assert screen.splitlines().index(first) <= 2  # at the top, not under the fold
        assert "Everywhere" in screen and "Sessions" in screen and "o enter" in screen
        assert "r / x     run the drives / abort" in screen  # rows whole, none wrapped
        tmux.keys("Escape")
        tmux.keys("F5")
        tmux.wait_for("press s to start")
        tmux.keys("s")
        screen = tmux.wait_for("left out: lap 1 (e)", timeout=40)  # the Summary, after the run
        screen = wait_footer(tmux, "e Lap 1")
        assert "deviations [mm]" in screen and "q Quit" in footer(screen)
        assert "run completed: 1 laps driven" in screen  # the status bar
        tmux.keys("F5")
        screen = tmux.wait_for("phase       completed")
        assert "lap         1 of 1" in screen and "station     11.00 m" in screen
        assert "completed: 1 laps driven" in screen.splitlines()[0]
        # the next run's settings, whole on their own lines above the numbers and plots
        assert screen.splitlines()[1].startswith(" next run: simulator (nominal, seed 1, 20x)")
        assert "filter on | calibration none (ideal eq. 9)" in screen.splitlines()[2]
        assert "total     " in screen  # the last of the numbers, not pushed below the fold
        tmux.keys("F7")
        tmux.wait_for(" calib. ")
        screen = wait_footer(tmux, "o Open")
        header = next(line for line in screen.splitlines() if " calib. " in line)
        for label in ("date", "session", "outcome", "laps", "RMS", "true"):
            assert f" {label} " in header + " ", (label, header)
        assert re.search(r" oval_nominal_ff_kf_s1 +ideal +done +1 ", screen), screen
        assert "q Quit" in footer(screen)
        tmux.keys("q")
        tmux.wait_for("EXIT=0", timeout=10)
    finally:
        tmux.kill()
