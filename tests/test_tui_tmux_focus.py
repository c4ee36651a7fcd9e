"""Keyboard only, in a real 80x24 terminal (issue 20, item 6): Connect -> Trajectory -> Live with
Tab, ctrl+u and typing; each value lands in the field it was typed for, every Tab stop is drawn
as focused (underlined: it reads without colour), and a failing value is marked and refused.
Skipped where tmux is not installed (the harness of tests/tuihelp.py)."""

from __future__ import annotations

import os
import re
import shutil
import time

import pytest
from tuihelp import Tmux, footer

pytestmark = pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed")

SGR = re.compile(r"\x1b\[([0-9;]*)m|([^\x1b]+)")


def underlined(tmux: Tmux) -> list[str]:
    """The underlined text of the screen (the focus mark), one string per run of it."""
    raw = tmux.run("capture-pane", "-p", "-e", "-t", tmux.session, check=False)
    runs = []
    for line in raw.splitlines():
        on, cur = False, ""
        for m in SGR.finditer(line):
            if m.group(2) is not None:
                cur += m.group(2) if on else ""
                continue
            codes = (m.group(1) or "0").split(";")
            i = 0
            while i < len(codes):
                if codes[i] in ("38", "48"):  # a colour: its arguments are not attributes
                    i += 3 if codes[i + 1:i + 2] == ["5"] else 5
                    continue
                if codes[i] in ("0", "", "24"):
                    on = False
                elif codes[i] == "4":
                    on = True
                i += 1
            if not on and cur.strip():
                runs.append(cur.strip())
                cur = ""
        if cur.strip():
            runs.append(cur.strip())
    return runs


def focus_is(tmux: Tmux, text: str, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not any(text in run for run in underlined(tmux)):
        if time.monotonic() > deadline:
            raise AssertionError(f"focus not on {text!r}: underlined {underlined(tmux)}; "
                                 f"screen:\n{tmux.screen()}")
        time.sleep(0.1)


def retype(tmux: Tmux, field: str, text: str) -> None:
    """ctrl+u empties the focused field (its emptiness is said), then `text` is typed: in two
    sends, as a person types (keys sent with ctrl+u in one write were lost)."""
    tmux.keys("C-u")
    tmux.wait_for(f"{field}: empty")
    tmux.keys(*text)


def test_tab_only_from_connect_to_live_types_into_the_intended_fields(tmp_path):
    tmux = Tmux(f"dozer-tui-focus-{os.getpid()}")
    tmux.start_dozer(["--sessions-dir", str(tmp_path / "sessions")], 80, 24, then="sleep 30")
    try:
        tmux.wait_for("Connect: where positions come from")
        focus_is(tmux, "Simulator")  # the first field has the focus, drawn
        for stop in ("nominal", "1"):  # profile, then seed: no hidden stop between
            tmux.keys("Tab")
            focus_is(tmux, stop)
        retype(tmux, "seed", "-3")
        tmux.wait_for("seed -3 is out of range [0, ")
        retype(tmux, "seed", "42")
        deadline = time.monotonic() + 10
        while "out of range" in tmux.screen() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "out of range" not in tmux.screen()
        for stop in ("1x", "Test connection (t)", "Next: trajectory (n)"):
            tmux.keys("Tab")
            focus_is(tmux, stop)
        tmux.keys("Enter")
        tmux.wait_for("Trajectory and run settings")
        focus_is(tmux, "oval")
        for stop in ("points.csv", "of a LandXML file", "FROM:TO (all)", "1:1", "centre | E,N,ROT_DEG",
                     "Load file", "4"):
            tmux.keys("Tab")
            focus_is(tmux, stop)
        retype(tmux, "laps", "2")
        tmux.keys("Tab")
        focus_is(tmux, "0.1")
        retype(tmux, "speed", "0.12")
        for stop in ("[x] Pre-control", "[x] Kalman filter", "Next: live (n)"):
            tmux.keys("Tab")
            focus_is(tmux, stop)  # the checkboxes keep label and state when focused
        screen = tmux.screen()
        assert re.search(r"Laps\s+2\s", screen) and re.search(r"Speed m/s\s+0\.12\s", screen)
        assert "q Quit" in footer(screen) and footer(screen).rstrip().endswith("q Quit")
        tmux.keys("Enter")
        screen = tmux.wait_for("press s to start")
        settings = " ".join(screen.split())
        assert "seed 42" in settings and "2 laps at 0.12 m/s" in settings, screen
    finally:
        tmux.kill()
