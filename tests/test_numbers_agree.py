"""What the lab sees is what it gets: the Summary screen, report.md, `sessions report` and `--batch`
compute their tables through one function with one lap choice, the viewed session's own; a
comparison is never carried into another session's report; an open path has its tables (its run-in
left out instead of its only lap); every table names the point it measures."""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path

from waits import wait_until_ui as wait_until  # noqa: E402

from core.analysis import CELL_KEYS
from core.report import write_report
from core.session import load_session, session_summary
from core.trajectory.landxml import write_landxml
from dozer_tui.cli import main
from dozer_tui.options import RunOptions
from dozer_tui.tui.app import DozerApp


def batch(tmp_path: Path, *args: str) -> tuple[int, str, Path]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        rc = main(["--batch", "--sessions-dir", str(tmp_path), "--seed", "1", *args])
    text = out.getvalue()
    path = Path(re.search(r"^session: (\S+)", text, re.M).group(1))
    return rc, text, path


def report_table(md: str, heading: str) -> dict:
    """{row label: {cell key: value or None}} of the first Markdown table after `heading`."""
    rows, seen = {}, False
    for line in md[md.index(heading):].splitlines():
        if line.startswith("| ") and not line.startswith("| [mm]") and not line.startswith("| session"):
            cells = [c.strip().strip("*") for c in line.strip("|").split("|")]
            rows[cells[0]] = {k: (None if v == "-" else float(v)) for k, v in zip(CELL_KEYS, cells[1:])}
            seen = True
        elif seen and not line.startswith("|"):
            break
    return rows


def screen_rows(summary: dict, which: str = "rms_mm") -> dict:
    table = summary[which]
    rows = {f"Lap {k}": table["laps"][k] for k in sorted(table["laps"], key=int)}
    rows["All Laps"] = table["all"]
    return {label: {k: (None if v is None else round(v, 2)) for k, v in cells.items()}
            for label, cells in rows.items()}


async def open_from_sessions(app, pilot, path: Path) -> None:
    app.goto("sessions")
    await wait_until(pilot, lambda: type(app.screen).__name__ == "SessionsScreen")
    app.show_summary(path)
    await wait_until(pilot, lambda: type(app.screen).__name__ == "SummaryScreen")


def open_landxml(tmp_path: Path) -> Path:
    """A short open alignment: 3 m straight, a clothoid, a 4 m arc (about 8 m)."""
    path = tmp_path / "open-path.xml"
    specs = [("straight", 3.0, 0.0, 0.0), ("clothoid", 1.0, 0.0, 0.5), ("circle", 4.0, 0.5, 0.5)]
    write_landxml(path, "open-path", (0.0, 0.0, 0.0), specs, origin=(1000.0, 2000.0))
    return path


async def test_report_md_equals_the_summary_screen_after_e_and_p_and_lap_choices_stay_own(tmp_path):
    _, _, first = batch(tmp_path / "s", "--laps", "2")
    _, _, second = batch(tmp_path / "s", "--laps", "2", "--seed", "2")
    app = DozerApp(RunOptions(sessions_dir=tmp_path / "s"), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        app.show_summary(first)
        await wait_until(pilot, lambda: getattr(app.screen, "session", None) is not None
                         and app.screen.session.path == first)
        screen = app.screen
        assert screen.summary["excluded_laps"] == [1]  # the manifest's
        await pilot.press("e")  # lap 1 in
        assert screen.summary["excluded_laps"] == []
        assert "Lap 1" in str(screen.query_one("#measured").render())
        await pilot.press("p")
        await wait_until(pilot, lambda: screen.report_path is not None, timeout=60)
        md = screen.report_path.read_text()
        assert "left out: nothing" in md
        assert report_table(md, "Measured (prism)") == screen_rows(screen.summary)
        assert report_table(md, "True (prism") == screen_rows(screen.summary, "true_rms_mm")
        # another session (opened as from Sessions): its own (the manifest's) choice
        await open_from_sessions(app, pilot, second)
        await wait_until(pilot, lambda: screen.session.path == second)
        assert screen.summary["excluded_laps"] == [1]
        assert "Lap 1" not in str(screen.query_one("#measured").render())
        # back to the first: its choice is still its own
        await open_from_sessions(app, pilot, first)
        await wait_until(pilot, lambda: screen.session.path == first)
        assert screen.summary["excluded_laps"] == []


async def test_a_comparison_of_other_sessions_is_not_carried_into_a_report(tmp_path):
    _, _, a = batch(tmp_path, "--laps", "2")
    _, _, b = batch(tmp_path, "--laps", "2", "--seed", "2")
    _, _, c = batch(tmp_path, "--laps", "2", "--seed", "3")
    app = DozerApp(RunOptions(sessions_dir=tmp_path), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        app.compare_paths = [a, b]
        app.show_summary(c)
        await wait_until(pilot, lambda: getattr(app.screen, "session", None) is not None)
        assert app.compare_paths == []  # cleared, and said so
        await pilot.press("p")
        await wait_until(pilot, lambda: app.screen.report_path is not None, timeout=60)
        md = app.screen.report_path.read_text()
    assert "Table 3" not in md and a.name not in md and b.name not in md


def test_sessions_report_excluded_laps_none_and_list(tmp_path):
    _, _, path = batch(tmp_path, "--laps", "2")
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["sessions", "report", "--sessions-dir", str(tmp_path), str(path),
                     "--excluded-laps", "none"]) == 0
    md = (path / "report" / "report.md").read_text()
    rows = report_table(md, "Measured (prism)")
    assert "Lap 1" in rows and "left out: nothing" in md
    s = load_session(path)
    assert rows == screen_rows(session_summary(s.samples, s.manifest, []))
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["sessions", "report", "--sessions-dir", str(tmp_path), str(path),
                     "--excluded-laps", "1"]) == 0
    md = (path / "report" / "report.md").read_text()
    assert "Lap 1" not in report_table(md, "Measured (prism)") and "left out: lap 1" in md
    # the summary.json totals (Sessions list, --batch) are the manifest's choice, the same numbers
    total = json.loads((path / "summary.json").read_text())["rms_mm"]["all"]["total"]
    assert round(total, 2) == report_table(md, "Measured (prism)")["All Laps"]["total"]
    with contextlib.redirect_stderr(io.StringIO()):
        assert main(["sessions", "report", "--sessions-dir", str(tmp_path), str(path),
                     "--excluded-laps", "x"]) == 2


async def test_an_open_landxml_path_run_to_completion_has_numbers_everywhere(tmp_path):
    xml = open_landxml(tmp_path)
    rc, text, path = batch(tmp_path / "s", "--trajectory", str(xml))
    assert rc == 0, text
    table = text[:text.index("left out")]
    assert re.search(r"Lap 1\s+\d+\.\d\d\s+\d+\.\d\d\s+\d+\.\d\d\s+\d+\.\d\d", table), text
    assert "left out of All Laps: the first 0.30 m of the open path (run-in)" in text
    summary = json.loads((path / "summary.json").read_text())
    assert summary["run_in_m"] == 0.3 and summary["rms_mm"]["all"]["total"] is not None
    md = write_report(path).markdown.read_text()
    rows = report_table(md, "Measured (prism)")
    assert all(v is not None for v in rows["Lap 1"].values()), rows
    assert "(run-in)" in md and "the run ended before" not in md
    # the settings and controller tables: lengths to the millimetre, the guided point named
    assert re.search(r"\| trajectory \| open-path \(\d+\.\d{3} m, open, guided point prism\) \|", md)
    assert "| guided_point | prism (the trajectory's) |" in md and "|  |" not in md
    app = DozerApp(RunOptions(sessions_dir=tmp_path / "s"), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        app.show_summary(path)
        await wait_until(pilot, lambda: getattr(app.screen, "summary", None) is not None)
        shown = str(app.screen.query_one("#measured").render())
        head = str(app.screen.query_one("#head").render())
        on_screen = screen_rows(app.screen.summary)
    assert "Lap 1" in shown and "All Laps" in shown and "run-in" in head
    assert on_screen == rows
    # the run-in is left out: fewer rows than lap 1 has
    s = load_session(path)
    assert summary["counts"]["all"]["total"] < int((s.samples["lap"] == 1).sum())


def test_table_3_of_different_guided_points_says_so(tmp_path):
    _, _, prism = batch(tmp_path, "--laps", "2")
    cfg = tmp_path / "cg.toml"
    cfg.write_text('[controller]\nguided_point = "cg"\n')
    _, _, cg = batch(tmp_path, "--laps", "2", "--config", str(cfg))
    md = write_report(prism, [cg]).markdown.read_text()
    assert "measure different points (CG and prism)" in md
    assert "; prism |" in md and "; CG |" in md
    assert "guided point CG" not in md.split("## Settings")[1]  # the main one is the prism


def test_the_histograms_y_label_is_a_count_not_the_session_stamp(tmp_path, monkeypatch):
    from core.report import figures
    from core.report.data import read_report_session

    _, _, path = batch(tmp_path, "--laps", "2")
    drawn = []
    monkeypatch.setattr(figures, "_save", lambda fig, p: drawn.append(fig) or p)
    figures.histograms([read_report_session(path)], tmp_path / "h.png")
    labels = [ax.get_ylabel() for ax in drawn[0].axes if ax.get_ylabel()]
    assert labels == ["samples [count]"]
    assert "prism" in drawn[0]._suptitle.get_text()
