"""`dozer-tui sessions report`: the paper's figures and tables from a simulated session, the
comparison, bad input, and the Summary screen's key that writes the same report."""

from __future__ import annotations

import contextlib
import io
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from waits import wait_until_ui

from core.analysis import CELL_KEYS
from core.report import FIGURE_FILES, REPORT_MD
from dozer_tui.cli import main

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _batch(sessions_dir: Path, *args: str) -> Path:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        status = main(["--batch", "--laps", "2", *args, "--sessions-dir", str(sessions_dir)])
    assert status == 0
    line = [ln for ln in out.getvalue().splitlines() if ln.startswith("session: ")][-1]
    return Path(line.removeprefix("session: "))


@pytest.fixture(scope="module")
def sessions(tmp_path_factory) -> tuple[Path, Path]:
    """Two short simulated sessions: with and without pre-control (2 laps, lap 1 left out)."""
    root = tmp_path_factory.mktemp("sessions")
    return _batch(root, "--seed", "4"), _batch(root, "--seed", "4", "--no-precontrol")


def _run(*args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(["sessions", "report", *args])
    return status, out.getvalue(), err.getvalue()


def _tables(md: str, heading: str) -> list[list[list[str]]]:
    """The first Markdown table under each "## " heading that starts with `heading`: its header
    row, then its body rows, as cells (bold marks stripped)."""
    tables = []
    for section in re.split(r"^## ", md, flags=re.M)[1:]:
        if not section.startswith(heading):
            continue
        block = section[section.index("\n|"):].strip().split("\n\n")[0]
        rows = [[c.strip().strip("*") for c in line.strip().strip("|").split("|")]
                for line in block.splitlines() if not line.startswith("|---")]
        tables.append(rows)
    return tables


def _number(cell: str):
    return None if cell == "-" else float(cell)


def _assert_pngs(folder: Path) -> None:
    for name in FIGURE_FILES.values():
        data = (folder / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000, name


def test_report_writes_every_figure_and_table_2_as_in_summary_json(sessions):
    path = sessions[0]
    status, out, err = _run(str(path))
    assert status == 0, err
    folder = path / "report"
    assert f"report: {folder / REPORT_MD}" in out
    _assert_pngs(folder)
    md = (folder / REPORT_MD).read_text()
    for name in FIGURE_FILES.values():
        assert f"]({name})" in md  # relative links: the folder can be moved or published
    summary = json.loads((path / "summary.json").read_text())
    rows = _tables(md, "Table 2")[0]
    assert rows[0] == ["[mm]", *CELL_KEYS]
    body = {r[0]: r[1:] for r in rows[1:]}
    lap_keys = sorted(summary["rms_mm"]["laps"], key=int)
    assert lap_keys == ["2"] and "Lap 1" not in body  # the first lap left out, as recorded
    expected = {f"Lap {k}": summary["rms_mm"]["laps"][k] for k in lap_keys}
    expected["All Laps"] = summary["rms_mm"]["all"]
    for label, cells in expected.items():
        got = [_number(c) for c in body[label]]
        want = [None if cells[k] is None else round(cells[k], 2) for k in CELL_KEYS]
        assert got == want, label
    assert "Table 3" not in md
    assert "## Controller" in md and "kp" in md and "## Calibration" in md
    assert "| Kalman filter | on |" in md and "| pre-control | on |" in md


def test_compare_adds_table_3_and_writes_where_asked(sessions, tmp_path):
    a, b = sessions
    out_dir = tmp_path / "out"
    status, _, err = _run(str(a), "--compare", str(b), "--out", str(out_dir))
    assert status == 0, err
    _assert_pngs(out_dir)
    md = (out_dir / REPORT_MD).read_text()
    table = _tables(md, "Table 3")[0]
    assert table[0] == ["session", *CELL_KEYS]
    by_name = {r[0].split("<br>")[0]: [_number(c) for c in r[1:]] for r in table[1:]}
    for path in (a, b):
        cells = json.loads((path / "summary.json").read_text())["rms_mm"]["all"]
        assert by_name[path.name] == [round(cells[k], 2) for k in CELL_KEYS]
    assert "no pre-control" in md and len(_tables(md, "Table 2")) == 2


def test_a_bad_session_path_exits_2_naming_it(tmp_path):
    missing = tmp_path / "no-such-session"
    status, _, err = _run(str(missing))
    assert status == 2 and str(missing) in err and "Traceback" not in err
    plain = tmp_path / "plain"
    plain.mkdir()
    status, _, err = _run(str(plain), "--sessions-dir", str(tmp_path))
    assert status == 2 and "not a session folder" in err and str(plain) in err


def test_the_cli_leaves_matplotlib_and_textual_unloaded_until_a_report_is_asked():
    code = ("import sys; from dozer_tui.cli import build_parser; build_parser(); "
            "import core.report; "
            "print('matplotlib' in sys.modules, 'textual' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


async def test_the_summary_key_writes_the_report(sessions):
    from dozer_tui.options import RunOptions
    from dozer_tui.tui.app import DozerApp

    path = sessions[1]
    app = DozerApp(RunOptions(sessions_dir=path.parent), install_signals=False)
    async with app.run_test(size=(100, 30)) as pilot:
        app.show_summary(path)
        await wait_until_ui(pilot, lambda: getattr(app.screen, "summary", None) is not None)
        screen = app.screen
        await pilot.press("p")
        await wait_until_ui(pilot, lambda: screen.report_path is not None, timeout=60)
        assert screen.report_path == path / "report" / REPORT_MD
    _assert_pngs(path / "report")
    assert "no pre-control" in (path / "report" / REPORT_MD).read_text()


def test_outliers_are_clipped_and_counted_on_every_deviation_figure(sessions, monkeypatch,
                                                                   tmp_path):
    """An 80 mm spike in a lap that counts: Figure 8 clips it (the traces keep their scale),
    the track map saturates it and the histogram leaves it out of its bins, each saying so in a
    legend entry."""
    from core.report import figures, read_report_session

    rs = read_report_session(sessions[0])
    dev, laps = rs.session.samples["lat_dev_mm"], rs.session.samples["lap"]
    dev[np.flatnonzero(laps == 2)[10]] = 80.0
    drawn = {}
    monkeypatch.setattr(figures, "_save", lambda fig, path: drawn.setdefault(path.name, fig))
    for draw in (figures.figure_8, figures.track_map, figures.histograms):
        draw([rs], tmp_path / f"{draw.__name__}.png")
    for name, fig in drawn.items():
        legends = [t.get_text() for ax in fig.axes if ax.get_legend()
                   for t in ax.get_legend().get_texts()]
        note = re.compile(r"[1-9]\d* clipped beyond \+-\d+ mm")
        assert any(note.fullmatch(t) for t in legends), (name, legends)
    top = max(abs(v) for ax in drawn["figure_8.png"].axes for v in ax.get_ylim())
    assert top < 40.0  # the spike did not set the scale
