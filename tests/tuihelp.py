"""What several TUI tests do the same way: dozer-tui started in a real terminal (tmux, driven
with send-keys, read back with capture-pane), its footer read off the screen, and an app opened
on the Trajectory screen with its file loaded."""

from __future__ import annotations

import contextlib
import shlex
import subprocess
import sys
import time
from pathlib import Path

from waits import DEADLINE_FACTOR, wait_until_ui

ROOT = Path(__file__).resolve().parent.parent  # the project: `python -m dozer_tui` runs from it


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

    def start_dozer(self, args: list[str], width: int, height: int,
                    then: str = "echo EXIT=$?; sleep 60") -> None:
        """`python -m dozer_tui ARGS` from the project's folder in a width x height terminal;
        `then` runs after it exits (by default its exit status is shown, the pane kept)."""
        cmd = " ".join(shlex.quote(a) for a in (sys.executable, "-m", "dozer_tui", *args))
        self.start(f"cd {shlex.quote(str(ROOT))} && {cmd}" + (f"; {then}" if then else ""),
                   width, height)

    def keys(self, *keys: str) -> None:
        self.run("send-keys", "-t", self.session, *keys)

    def screen(self) -> str:
        return self.run("capture-pane", "-p", "-t", self.session, check=False)

    def wait_for(self, text: str, timeout: float = 20.0) -> str:
        deadline = time.monotonic() + timeout * DEADLINE_FACTOR
        while True:
            screen = self.screen()
            if text in screen:
                return screen
            if time.monotonic() > deadline:
                raise AssertionError(f"{text!r} did not appear within {timeout * DEADLINE_FACTOR:g} s; "
                                     f"screen:\n{screen}")
            time.sleep(0.1)

    def kill(self) -> None:
        self.run("kill-server", check=False)


def footer(screen: str) -> str:
    """The last line of a captured screen that is not blank (the footer)."""
    lines = [line for line in screen.splitlines() if line.strip()]
    return lines[-1] if lines else ""


def wait_footer(tmux: Tmux, text: str = "q Quit", timeout: float = 20.0) -> str:
    """The screen once its last line (the footer, drawn after the body) holds `text`."""
    deadline = time.monotonic() + timeout
    while True:
        screen = tmux.screen()
        if text in footer(screen):
            return screen
        if time.monotonic() > deadline:
            raise AssertionError(f"footer without {text!r}:\n{screen}")
        time.sleep(0.1)


@contextlib.asynccontextmanager
async def on_trajectory_screen(options, timeout: float = 10.0):
    """The app on `options` at 80x24, switched to Trajectory (F4) and its file loaded (the info
    names its elements): yields (app, pilot, text), text() the info line as drawn."""
    from textual.widgets import Static

    from dozer_tui.tui.app import DozerApp

    app = DozerApp(options, install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f4")
        await wait_until_ui(pilot, lambda: type(app.screen).__name__ == "TrajectoryScreen",
                            timeout=timeout)
        info = app.screen.query_one("#info", Static)

        def text() -> str:
            return str(info.render())

        await wait_until_ui(pilot, lambda: "elements" in text(), timeout=timeout)
        yield app, pilot, text
