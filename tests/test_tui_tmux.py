"""The TUI in a real terminal: dozer-tui inside a detached tmux session, driven with send-keys and
read back with capture-pane. Skipped only where tmux is not installed."""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed")


class Tmux:
    """One tmux server on a private socket, so the user's own tmux is never touched."""

    def __init__(self, name: str) -> None:
        self.socket = name
        self.session = name

    def run(self, *args: str, check: bool = True) -> str:
        out = subprocess.run(["tmux", "-L", self.socket, *args], capture_output=True, text=True,
                             timeout=10)
        if check and out.returncode != 0:
            raise AssertionError(f"tmux {' '.join(args)}: {out.stderr.strip()}")
        return out.stdout

    def start(self, command: str, width: int, height: int) -> None:
        self.run("new-session", "-d", "-s", self.session, "-x", str(width), "-y", str(height),
                 command)

    def keys(self, *keys: str) -> None:
        self.run("send-keys", "-t", self.session, *keys)

    def screen(self) -> str:
        return self.run("capture-pane", "-p", "-t", self.session, check=False)

    def wait_for(self, text: str, timeout: float = 20.0) -> str:
        deadline = time.monotonic() + timeout
        while True:
            screen = self.screen()
            if text in screen:
                return screen
            if time.monotonic() > deadline:
                raise AssertionError(f"{text!r} did not appear within {timeout} s; "
                                     f"screen:\n{screen}")
            time.sleep(0.1)

    def kill(self) -> None:
        self.run("kill-server", check=False)


def test_a_lap_started_and_quit_in_a_real_terminal(tmp_path):
    sessions = tmp_path / "sessions"
    tmux = Tmux(f"dozer-tui-test-{os.getpid()}")
    cmd = " ".join(shlex.quote(a) for a in (
        sys.executable, "-m", "dozer_tui", "--sessions-dir", str(sessions), "--speed-factor", "10",
        "--laps", "1", "--speed", "0.2"))
    env = f"cd {shlex.quote(str(Path(__file__).resolve().parent.parent))} && "
    tmux.start(f"{env}{cmd}; echo EXIT=$?; sleep 60", 100, 30)
    try:
        screen = tmux.wait_for("Connect: where positions come from")
        assert "Simulator" in screen and "10x" in screen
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
    cmd = " ".join(shlex.quote(a) for a in (
        sys.executable, "-m", "dozer_tui", "--sessions-dir", str(sessions), "--speed-factor", "5",
        "--laps", "1", "--speed", "0.2"))
    tmux.start(f"cd {shlex.quote(str(Path(__file__).resolve().parent.parent))} && {cmd}", 100, 30)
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
