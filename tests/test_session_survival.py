"""Sessions that survive: a damaged or dead session never blocks another run, a vanished folder
mid-run still ends in a stop, a printed summary and an exit status, and the catalog says what
each folder is."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import zipfile
from pathlib import Path

from core.config import build_config
from core.interfaces import VirtualClock
from core.session import list_sessions, load_session, recover_crashed
from core.session.reader import recompute_summary
from core.trajectory import load_trajectory
from dozer_tui.assembly import prepare_run
from dozer_tui.cli import main
from dozer_tui.options import Setup

CLI = [sys.executable, "-m", "dozer_tui"]
ROOT = Path(__file__).resolve().parent.parent


def _sim_setup(tmp_path, laps=2) -> Setup:
    cfg = build_config("nominal", overrides={"run": {"laps": laps, "speed_mps": 0.2}})
    return Setup(cfg=cfg, trajectory=load_trajectory("oval"), sessions_dir=tmp_path)


def _run(setup, progress=None):
    runner, writer, inst = prepare_run(setup, VirtualClock(), progress)
    try:
        result = runner.run()
    finally:
        inst.close()
    return result, writer


def _dead(path: Path) -> None:
    """Make a closed session look like one whose process died mid-run."""
    m = json.loads((path / "manifest.json").read_text())
    m.update(status="running", process={"pid": 999999999, "host": socket.gethostname()})
    (path / "manifest.json").write_text(json.dumps(m))
    (path / "summary.json").unlink()
    events = path / "events.jsonl"
    kept = [line for line in events.read_text().splitlines(keepends=True) if "run_end" not in line]
    events.write_text("".join(kept))


def test_a_run_that_ended_but_could_not_close_keeps_its_reason_on_recovery(tmp_path):
    _, first = _run(_sim_setup(tmp_path, laps=1))
    m = json.loads((first.path / "manifest.json").read_text())
    m.update(status="running", process={"pid": 999999999, "host": socket.gethostname()})
    (first.path / "manifest.json").write_text(json.dumps(m))  # as if the last write failed
    assert recover_crashed(tmp_path) == [first.path]
    m = json.loads((first.path / "manifest.json").read_text())
    assert m["status"] == "completed"
    assert m["exit_reason"].startswith("1 laps driven (the session could not be closed")


def test_a_dead_session_with_a_short_row_is_recovered_and_the_next_run_starts(tmp_path):
    _, first = _run(_sim_setup(tmp_path, laps=1))
    _dead(first.path)
    samples = first.path / "samples.csv"
    lines = samples.read_text().splitlines(keepends=True)
    lines.insert(5, "1.0,1,straight\n")  # one short row in the middle
    samples.write_text("".join(lines))
    result, second = _run(_sim_setup(tmp_path, laps=1))  # recovery runs first; it must not fail
    assert result.status == "completed"
    m = json.loads((first.path / "manifest.json").read_text())
    assert m["status"] == "crashed"
    assert m["rows_skipped"] == {"samples.csv": 1}
    assert m["samples_written"] == len(lines) - 2  # header and the short row
    assert load_session(first.path).rows_skipped == {"samples.csv": 1}


def test_a_row_with_text_in_a_number_column_is_skipped_and_counted(tmp_path):
    from core.session.reader import read_csv_table, recompute_summary

    _, w = _run(_sim_setup(tmp_path, laps=1))
    samples = w.path / "samples.csv"
    lines = samples.read_text().splitlines(keepends=True)
    header = lines[0].rstrip("\n").split(",")
    row = lines[7].rstrip("\n").split(",")
    row[header.index("lat_dev_mm")] = "garbage"
    lines[7] = ",".join(row) + "\n"
    samples.write_text("".join(lines))
    columns, skipped = read_csv_table(samples)
    assert skipped == [8] and columns["lat_dev_mm"].dtype.kind == "f"
    summary = recompute_summary(w.path)
    assert summary["rows_skipped"] == 1 and summary["samples"] == len(lines) - 2


def test_an_unrecoverable_session_is_reported_not_raised(tmp_path):
    _, first = _run(_sim_setup(tmp_path, laps=1))
    _dead(first.path)
    (first.path / "samples.csv").write_bytes(b"t_s,lap\n\xff\xfe,1\n")  # not UTF-8
    damaged = []
    assert recover_crashed(tmp_path, damaged=damaged) == []
    assert damaged and damaged[0][0] == first.path and "UTF-8" in damaged[0][1]
    result, _ = _run(_sim_setup(tmp_path, laps=1))
    assert result.status == "completed"


def test_list_shows_dead_and_damaged_folders(tmp_path, capsys):
    _, first = _run(_sim_setup(tmp_path, laps=1))
    _dead(first.path)
    broken = tmp_path / "20990101T000000Z_broken"
    broken.mkdir()
    (broken / "samples.csv").write_text("t_s\n")
    (broken / "manifest.json").write_text("{not json")
    rows = {r["name"]: r for r in list_sessions(tmp_path)}
    assert rows[first.path.name]["status"] == "crashed?"
    assert rows[broken.name]["status"] == "damaged"
    assert "not valid JSON" in rows[broken.name]["exit_reason"]
    assert main(["sessions", "list", "--sessions-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "crashed?" in out and f"damaged: {broken.name}" in out


def test_a_malformed_summary_is_a_clear_message(tmp_path, capsys):
    _, w = _run(_sim_setup(tmp_path, laps=1))
    (w.path / "summary.json").write_text("[1, 2]\n")
    assert main(["sessions", "show", str(w.path)]) == 1
    err = capsys.readouterr().err
    assert "summary.json is not a session summary" in err and "internal" not in err


def test_a_cut_samples_file_is_detected_and_recomputed(tmp_path, capsys):
    _, w = _run(_sim_setup(tmp_path, laps=2))
    samples = w.path / "samples.csv"
    text = samples.read_text()
    samples.write_text(text[:len(text) // 2])  # half of it, cut mid-line
    assert main(["sessions", "show", str(w.path)]) == 0
    out = capsys.readouterr().out
    assert "summary.json is stale" in out
    (row,) = list_sessions(tmp_path)
    assert "cut short" in row["status"] and row["total_rms_mm"] is None


def test_export_into_a_folder(tmp_path, capsys):
    _, w = _run(_sim_setup(tmp_path / "s", laps=1))
    out_dir = tmp_path / "exports"
    out_dir.mkdir()
    assert main(["sessions", "export", str(w.path), f"{out_dir}/"]) == 0
    zip_path = out_dir / f"{w.path.name}.zip"
    assert zip_path.is_file() and not (tmp_path / "exports.zip").exists()
    assert f"{w.path.name}/manifest.json" in zipfile.ZipFile(zip_path).namelist()


def test_a_vanished_folder_mid_run_stops_and_keeps_the_summary(tmp_path):
    setup = _sim_setup(tmp_path, laps=3)
    gone = []

    def vanish(message: str) -> None:  # at the end of lap 1
        if not gone:
            gone.append(message)
            shutil.rmtree(writer_box[0].path)

    writer_box = []
    runner, writer, inst = prepare_run(setup, VirtualClock(), vanish)
    writer_box.append(writer)
    try:
        result = runner.run()
    finally:
        inst.close()
    assert gone
    assert result.status == "aborted" and "cannot be written" in result.reason
    assert "no longer exists" in result.reason and "was removed" in result.reason
    assert "Free disk space" not in result.reason, result.reason  # not a full disk
    assert inst.sink.stopped
    assert writer.summary is not None and writer.summary["samples"] > 0  # in memory


def test_a_failure_while_setting_up_closes_the_session_as_aborted(tmp_path, monkeypatch):
    import core.runner

    def no_memory(*args, **kwargs):
        raise MemoryError("test: no memory for the runner")

    monkeypatch.setattr(core.runner, "Runner", no_memory)
    try:
        prepare_run(_sim_setup(tmp_path), VirtualClock())
    except MemoryError:
        pass
    else:
        raise AssertionError("the MemoryError was swallowed")
    (path,) = tmp_path.glob("*/manifest.json")
    m = json.loads(path.read_text())
    assert m["status"] == "aborted" and "MemoryError" in m["exit_reason"]


CTRL_C_AT_THE_START = """
import os, signal, sys
from dozer_tui.cli import main
from dozer_tui.commands import batch

attach = batch.SignalStop.attach

def ctrl_c_then_attach(self, runner):  # the operator presses ctrl+c as the run starts
    os.kill(os.getpid(), signal.SIGINT)
    attach(self, runner)

batch.SignalStop.attach = ctrl_c_then_attach
sys.exit(main(sys.argv[1:]))
"""


def test_ctrl_c_in_batch_is_a_stop_and_exits_1(tmp_path):
    out = subprocess.run([sys.executable, "-c", CTRL_C_AT_THE_START, "--batch", "--laps", "1",
                          "--sessions-dir", str(tmp_path)], capture_output=True, text=True,
                         timeout=120, cwd=ROOT)
    assert out.returncode == 1, out.stderr
    assert "run stopped: stopped by signal SIGINT" in out.stderr
    (path,) = tmp_path.glob("*/manifest.json")
    assert json.loads(path.read_text())["status"] == "stopped"


VANISH_IN_BATCH = """
import shutil, sys
from dozer_tui.cli import main
from dozer_tui.commands import batch

said = batch.stderr_line

def stderr_line(text):  # the session folder vanishes when lap 1 is done
    said(text)
    if text.startswith("session "):
        stderr_line.folder = text.split(":", 1)[0].split(" ", 1)[1]
    elif text.startswith("lap 1 of"):
        shutil.rmtree(stderr_line.folder)

batch.stderr_line = stderr_line
sys.exit(main(sys.argv[1:]))
"""


def test_a_vanished_folder_in_batch_prints_the_summary_and_exits_1(tmp_path):
    out = subprocess.run([sys.executable, "-c", VANISH_IN_BATCH, "--batch", "--laps", "3",
                          "--speed", "0.2", "--sessions-dir", str(tmp_path)],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 1, out.stderr
    assert "internal error" not in out.stderr and "Traceback" not in out.stderr
    assert "run aborted: the session files cannot be written" in out.stderr
    assert "no longer exists" in out.stderr and "Free disk space" not in out.stderr
    assert "(no longer exists: the summary above is from memory)" in out.stdout
    assert "Lap 2" in out.stdout and "All Laps" in out.stdout  # the in-memory summary
    assert not list(tmp_path.iterdir())


def test_instrument_track_with_the_prism_never_found_exits_non_zero(monkeypatch, capsys):
    import functools

    from dozer_tui.commands import instrument
    from drivers.geocom import GeoComSetup
    from drivers.geocom_emulator import serve_on_pty
    from drivers.prism_paths import static_point

    # the prism 0.5 m from the station: closer than the ATR can lock (1.5 m), never found
    monkeypatch.setattr(instrument, "GeoComSetup",
                        functools.partial(GeoComSetup, acquire_timeout_s=2.0))
    emu, path = serve_on_pty(prism_at=static_point(0.5, 0.0, 0.0))
    try:
        assert main(["instrument", "track", "--port", path, "--seconds", "1"]) == 1
    finally:
        emu.close()
    assert "no lock on the prism" in capsys.readouterr().err


FILE_SIZE_LIMIT = """
import resource, signal, sys
from dozer_tui.cli import main

# a write past the limit fails with EFBIG, as a full disk fails with ENOSPC, at the same place
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (300_000, 300_000))
sys.exit(main(sys.argv[1:]))
"""


def test_a_full_disk_mid_run_stops_closes_the_session_and_prints_the_summary(tmp_path, capsys):
    out = subprocess.run([sys.executable, "-c", FILE_SIZE_LIMIT, "--batch", "--laps", "3",
                          "--speed", "0.2", "--sessions-dir", str(tmp_path)],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 1, out.stderr
    assert "internal error" not in out.stderr
    assert "All Laps" in out.stdout
    (path,) = [p.parent for p in tmp_path.glob("*/manifest.json")]
    m = json.loads((path / "manifest.json").read_text())
    # aborted whether the loop saw the error mid-run or the writer met it only while the close
    # drained its queue (the run then drove all its laps: how far the writer lags is timing)
    assert m["status"] == "aborted" and "File too large" in m["exit_reason"]
    # summary.json is the one of the rows on disk (fewer than the run's, kept beside it)
    summary = json.loads((path / "summary.json").read_text())
    assert summary == json.loads(json.dumps(recompute_summary(path)))
    assert m["samples_written"] == summary["samples"] < m["run_samples"]
    assert not (path / ".space-reserve").exists()
    assert main(["sessions", "show", str(path)]) == 0
    assert "summary.json is stale" not in capsys.readouterr().out
