"""The Sessions list at 80x24 (issue 20): every column whole beside a scroll bar, a session's name
recognisable (not only "2026"), how it ended in a readable word (not "process e" / "the end o"), a
calibration session and a library calibration decoded, and the highlighted session whole in the
detail line under the table."""

from __future__ import annotations

import contextlib
import functools
import io
import json
import shutil
from pathlib import Path

from textual.widgets import DataTable, Static
from waits import wait_until_ui

from dozer_tui.cli import main
from dozer_tui.options import RunOptions
from dozer_tui.tui.app import DozerApp

wait_until = functools.partial(wait_until_ui, timeout=10.0)

CALIBRATION = "sim-nominal-20261224T081440Z"


def batch(sessions: Path, *args: str) -> Path:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        assert main(["--batch", "--sessions-dir", str(sessions), "--laps", "2", *args]) == 0
    return Path(next(line for line in out.getvalue().splitlines()
                     if line.startswith("session: ")).split(" ", 1)[1])


def variant(source: Path, name: str, **manifest) -> Path:
    """A copy of session `source` named `name`, its manifest changed by `manifest`."""
    path = source.parent / name
    shutil.copytree(source, path)
    m = json.loads((path / "manifest.json").read_text())
    m.update(manifest)
    (path / "manifest.json").write_text(json.dumps(m))
    return path


async def test_sessions_list_reads_whole_at_80x24(tmp_path):
    sessions = tmp_path / "sessions"
    run = batch(sessions, "--seed", "1")
    batch(sessions, "--seed", "2", "--no-precontrol", "--no-filter", "--sim-profile", "stress")
    stamp = run.name.split("_", 1)[0]
    variant(run, f"{stamp}_open-path-survey-north-hall", exit_reason=(
        "the end of the open path reached (one pass is the lap)"), created_utc="2026-12-24T09:00:00Z")
    variant(run, f"{stamp}_oval_sim-nominal_ff_kf_s5", status="aborted", exit_reason=(
        "process ended without closing the session (recovered 2026-12-24T09:01:00Z)"),
        created_utc="2026-12-24T09:01:00Z", calibration=f"/lab/calibrations/{CALIBRATION}.json")
    variant(run, f"{stamp}_calibration_{CALIBRATION}", kind="calibration", drives_completed=44,
            calibration=CALIBRATION, exit_reason="44 calibration drives driven and fitted",
            created_utc="2026-12-24T09:02:00Z", total_rms_mm=None, true_total_rms_mm=None)
    app = DozerApp(RunOptions(sessions_dir=sessions), install_signals=False)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("f7")
        await wait_until(pilot, lambda: type(app.screen).__name__ == "SessionsScreen")
        table = app.screen.query_one(DataTable)
        await wait_until(pilot, lambda: table.row_count == 5)
        labels = [str(c.label).strip() for c in table.columns.values()]
        col = {label: i for i, label in enumerate(labels)}
        rows = [[str(v).strip() for v in table.get_row_at(i)] for i in range(table.row_count)]
        by_name = {row[col["session"]]: row for row in rows}
        # the whole row, a scroll bar beside it, inside 80 columns
        widths = {str(c.label).strip(): c.get_render_width(table) for c in table.columns.values()}
        assert sum(widths.values()) <= 78, widths
        assert table.region.right <= 80
        # names recognisable: what ran (or the label) and the seed, not the stamp
        assert {"oval_nominal_ff_kf_s1", "oval_nominal_ff_kf_s5", "calibration"} <= set(by_name)
        for start, end in (("open-path", "north-hall"), ("oval_stress_", "nokf_s2")):
            name = next(n for n in by_name if n.startswith(start))  # cut in the middle:
            assert name.endswith(end) and "…" in name, name  # both ends kept
        # how each ended, in a word
        assert by_name["oval_nominal_ff_kf_s1"][col["outcome"]] == "done"
        assert next(row for n, row in by_name.items() if n.startswith("open-path"))[
            col["outcome"]] == "done"
        assert by_name["oval_nominal_ff_kf_s5"][col["outcome"]] == "crashed"
        # a calibration session and a library calibration, decoded
        calibration = by_name["calibration"]
        assert calibration[col["laps"]] == "44 dr" and calibration[col["calib."]] == "n 12-24 08:14"
        assert by_name["oval_nominal_ff_kf_s5"][col["calib."]] == "n 12-24 08:14"
        assert by_name["oval_nominal_ff_kf_s1"][col["calib."]] == "ideal"
        legend = str(app.screen.query_one("#legend", Static).render())
        assert "n 12-24 08:14: nominal sim., UTC" in legend
        # the highlighted session whole in the detail line: its name, the reason, the calibration
        detail = app.screen.query_one("#detail", Static)
        table.move_cursor(row=rows.index(by_name["oval_nominal_ff_kf_s5"]))
        await wait_until(pilot, lambda: "s5" in str(detail.render()))
        text = " ".join(str(detail.render()).split())
        assert f"{stamp}_oval_sim-nominal_ff_kf_s5: aborted, process ended without closing" in text
        assert f"/lab/calibrations/{CALIBRATION}.json" in text
        assert detail.region.bottom <= 22 and detail.region.right <= 80  # above legend, footer
