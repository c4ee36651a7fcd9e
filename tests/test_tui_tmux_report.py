"""What the lab sees is what it gets, in a real 80x24 terminal (issue 20, done-when 1): dozer-tui in
tmux on the simulator (paced at 1000x, so that a 2-lap run takes seconds) drives 2 laps to the
Summary; `e` takes lap 1 in and `p` writes the report, whose tables equal the numbers read off
the screen; another session opened from the Sessions list shows its own lap choice (its
manifest's); an open LandXML path run to completion has numbers, not `-`, in the Summary, in its
report.md and in `--batch`. Skipped where tmux is not installed (the harness of
tests/tuihelp.py)."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import shutil
from pathlib import Path

import pytest
from test_numbers_agree import open_landxml, report_table
from test_tui_tmux_focus import focus_is
from tuihelp import Tmux, wait_footer

from core.analysis import CELL_KEYS
from dozer_tui.cli import main

pytestmark = pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux is not installed")

ROW = re.compile(r"^\s*(Lap \d+|All Laps)((?:\s+(?:-?\d+\.\d\d|-)){4})\s*$")
SUMMARY_TABLES_COLUMNS = 60  # the Summary's tables at 80 columns; the histogram right of them


def screen_tables(screen: str) -> dict[str, dict]:
    """{"measured" / "true": {row label: {cell key: value or None}}} of the Summary's tables, as
    drawn (two decimals), read off the left-hand part of the screen."""
    tables: dict[str, dict] = {}
    current = None
    for line in screen.splitlines():
        left = line[:SUMMARY_TABLES_COLUMNS]
        if "measured RMS" in left:
            current = tables.setdefault("measured", {})
        elif "True RMS" in left:
            current = tables.setdefault("true", {})
        elif current is not None and (m := ROW.match(left)):
            current[m.group(1)] = {k: None if v == "-" else float(v)
                                   for k, v in zip(CELL_KEYS, m.group(2).split())}
    return tables


def batch(sessions: Path, *args: str) -> tuple[str, Path]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        assert main(["--batch", "--sessions-dir", str(sessions), *args]) == 0
    text = out.getvalue()
    return text, Path(re.search(r"^session: (\S+)", text, re.M).group(1))


def newest(sessions: Path, but: tuple[Path, ...] = ()) -> Path:
    return max((p for p in sessions.iterdir() if (p / "manifest.json").exists() and p not in but),
               key=lambda p: p.name)


def test_report_equals_the_screen_lap_choices_stay_own_and_an_open_path_has_numbers(tmp_path):
    sessions = tmp_path / "sessions"
    _, other = batch(sessions, "--laps", "2", "--seed", "2")  # a session of its own choice
    xml = open_landxml(tmp_path)
    tmux = Tmux(f"dozer-tui-report-{os.getpid()}")
    tmux.start_dozer(["--sessions-dir", str(sessions), "--laps", "2", "--seed", "1",
                      "--speed-factor", "1000"], 80, 24)
    try:
        tmux.wait_for("Connect: where positions come from")
        tmux.keys("F5")
        tmux.wait_for("press s to start")
        tmux.keys("s")
        tmux.wait_for("left out: lap 1 (e)", timeout=60)  # the Summary, after the 2 laps
        run = newest(sessions, (other,))
        tmux.keys("e")  # lap 1 in
        screen = tmux.wait_for("left out: nothing (e)")
        shown = screen_tables(screen)
        assert set(shown["measured"]) == set(shown["true"]) == {"Lap 1", "Lap 2", "All Laps"}
        tmux.keys("p")
        tmux.wait_for("report written:", timeout=120)
        md = (run / "report" / "report.md").read_text()
        assert "left out: nothing" in md
        assert report_table(md, "Measured (prism)") == shown["measured"], md
        assert report_table(md, "True (prism") == shown["true"], md

        # another session, opened from the Sessions list: its own lap choice, its manifest's
        tmux.keys("F7")
        tmux.wait_for(" outcome ")
        tmux.keys("Down")
        tmux.wait_for(f"{other.name}:")  # the detail line names the highlighted one
        tmux.keys("o")
        screen = tmux.wait_for(other.name.split("_", 1)[0])  # its Summary
        screen = tmux.wait_for("left out: lap 1 (e)")
        assert json.loads((other / "manifest.json").read_text())["excluded_laps"] == [1]
        assert set(screen_tables(screen)["measured"]) == {"Lap 2", "All Laps"}, screen

        # an open LandXML path, loaded on Trajectory, driven to completion
        tmux.keys("F4")
        tmux.wait_for("Trajectory and run settings")
        wait_footer(tmux, "l File")
        tmux.keys("l")
        focus_is(tmux, "points.csv")  # typed before the focus moved, `n` would be Next
        tmux.run("send-keys", "-t", tmux.session, "-l", str(xml))
        tmux.wait_for(xml.name[:-1])  # the field shows its end, the cursor after it
        tmux.keys("Enter")
        tmux.wait_for("open-path: open")
        tmux.keys("Escape")
        tmux.keys("F5")
        tmux.wait_for("press s to start")
        tmux.keys("s")
        screen = tmux.wait_for("(run-in)", timeout=60)
        path_run = newest(sessions, (other, run))
        shown = screen_tables(screen)
        assert set(shown["measured"]) == {"Lap 1", "All Laps"}, screen
        for table in shown.values():
            assert all(v is not None for row in table.values() for v in row.values()), screen
        tmux.keys("p")
        tmux.wait_for("report written:", timeout=120)
        md = (path_run / "report" / "report.md").read_text()
        assert report_table(md, "Measured (prism)") == shown["measured"], md
        assert "(run-in)" in md
        tmux.keys("q")
        tmux.wait_for("EXIT=0", timeout=20)
    finally:
        tmux.kill()
    text, _ = batch(tmp_path / "batch", "--trajectory", str(xml), "--seed", "1")
    table = text[:text.index("True")]
    assert re.search(r"All Laps\s+\d+\.\d\d\s+\d+\.\d\d\s+\d+\.\d\d\s+\d+\.\d\d", table), text
