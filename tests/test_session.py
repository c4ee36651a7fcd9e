"""Session folders: writer round trip, partial lines, crash recovery with a real killed process,
atomic manifest, listing, export, and the `sessions` subcommand."""

import argparse
import csv
import io
import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from waits import wait_until

from core.analysis import SEGMENT_TYPES, summary_from_columns
from core.interfaces import DozerError, Measurement
from core.session import writer as writer_mod
from core.session.catalog import export_session, list_sessions, resolve_sessions_dir
from core.session.liveness import process_start_ticks
from core.session.reader import load_session, read_csv_columns, recompute_summary
from core.session.recovery import recover_crashed
from core.session.schema import MEASUREMENT_COLUMNS, SAMPLE_COLUMNS, SessionError, format_value
from core.session.writer import SessionWriter
from dozer_tui.commands import sessions as sessions_command


def make_rows(n, seed=3):
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        rows.append({
            "t_s": i * 0.05,
            "lap": 1 + i * 4 // n,
            "segment": SEGMENT_TYPES[(i // 7) % 3],
            "station_m": float(rng.uniform(0, 9)),
            "lat_dev_mm": float(rng.normal(0, 2)) if i % 17 else float("nan"),
            "p": np.float64(rng.uniform(60, 140)),  # numpy scalars are written as plain numbers
            "v_left_mps": np.float32(0.1),
            "gate_accepted": bool(i % 2),
            "clipped": None,
            "true_lat_dev_mm": float(rng.normal(0, 1)),
        })
    return rows


def manifest_of(path):
    return json.loads((Path(path) / "manifest.json").read_text())


# --------------------------------------------------------------------------------- sessions folder

def test_resolve_sessions_dir_precedence(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DOZER_TUI_SESSIONS", raising=False)
    assert resolve_sessions_dir(None) == (tmp_path / "sessions").resolve()
    monkeypatch.setenv("DOZER_TUI_SESSIONS", str(tmp_path / "from_env"))
    assert resolve_sessions_dir(None) == (tmp_path / "from_env").resolve()
    assert resolve_sessions_dir(str(tmp_path / "cli")) == (tmp_path / "cli").resolve()
    assert (tmp_path / "cli").is_dir()


def test_resolve_sessions_dir_error_names_the_path(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(SessionError, match="a_file"):
        resolve_sessions_dir(str(blocker / "sub"))
    with pytest.raises(DozerError, match="a_file"):
        resolve_sessions_dir(str(blocker))


# ------------------------------------------------------------------------------------ round trip

def test_writer_round_trip(tmp_path):
    rows = make_rows(240)
    w = SessionWriter(tmp_path, "oval lab/2", {"config": {"run": {"excluded_laps": [1]}},
                                               "seed": 7, "trajectory": {"name": "oval"}})
    assert w.path.parent == tmp_path and w.path.name.endswith("_oval_lab_2")
    assert manifest_of(w.path)["status"] == "running"
    for i, row in enumerate(rows):
        w.sample(row)
        if i % 10 == 0:
            w.measurement(Measurement(t_meas_s=i * 0.05, t_arrival_s=i * 0.05 + 0.1, e_m=1.0 / 3,
                                      n_m=-2.5, instrument_time_ms=None, source="sim"))
        if i in (59, 119, 179):
            w.lap_end(1 + i * 4 // 240, row["t_s"])
    w.event("operator", 1.5, note="päuse, \"quoted\"", value=float("nan"))
    w.write_file("trajectory.csv", "s_m,e_m\n0,0\n")
    w.close("completed", "all laps driven")
    w.close("aborted", "second call is a no-op")

    s = load_session(w.path)
    m = s.manifest
    assert m["status"] == "completed" and m["exit_reason"] == "all laps driven"
    assert m["seed"] == 7 and m["laps_completed"] == 3 and m["samples_written"] == 240
    assert m["ended_utc"] and m["session_id"] and m["pid"] == os.getpid()
    assert [c["name"] for c in m["columns"]["samples.csv"]] == SAMPLE_COLUMNS
    units = {c["name"]: c["unit"] for c in m["columns"]["samples.csv"]}
    assert units["lat_dev_mm"] == "mm" and units["v_left_mps"] == "m/s" and units["t_s"] == "s"

    assert s.samples["lap"].dtype.kind == "i" and s.samples["segment"].dtype.kind == "U"
    np.testing.assert_array_equal(s.samples["t_s"], [r["t_s"] for r in rows])
    np.testing.assert_array_equal(s.samples["lap"], [r["lap"] for r in rows])
    np.testing.assert_array_equal(s.samples["segment"], [r["segment"] for r in rows])
    np.testing.assert_array_equal(s.samples["lat_dev_mm"], [r["lat_dev_mm"] for r in rows])
    np.testing.assert_array_equal(s.samples["p"], [float(r["p"]) for r in rows])
    np.testing.assert_array_equal(s.samples["v_left_mps"], np.float32(0.1).item())
    np.testing.assert_array_equal(s.samples["gate_accepted"],
                                  [float(r["gate_accepted"]) for r in rows])
    assert np.isnan(s.samples["clipped"]).all() and np.isnan(s.samples["meas_e_m"]).all()

    assert list(s.measurements) == MEASUREMENT_COLUMNS
    np.testing.assert_array_equal(s.measurements["e_m"], 1.0 / 3)
    assert list(s.measurements["source"]) == ["sim"] * 24

    kinds = [e["type"] for e in s.events]
    assert kinds.count("lap_end") == 3 and "operator" in kinds
    op = next(e for e in s.events if e["type"] == "operator")
    assert op["note"] == "päuse, \"quoted\"" and op["value"] is None and op["t_utc"].endswith("Z")
    assert (w.path / "trajectory.csv").read_text() == "s_m,e_m\n0,0\n"

    # summary.json equals the summary recomputed from samples.csv alone, and the in-memory one
    assert s.summary == recompute_summary(w.path)
    in_memory = summary_from_columns({k: np.array([r[k] for r in rows]) for k in
                                      ("lap", "segment", "lat_dev_mm", "true_lat_dev_mm")})
    assert s.summary["rms_mm"] == in_memory["rms_mm"]
    assert s.summary["true_rms_mm"] == in_memory["true_rms_mm"]
    assert m["total_rms_mm"] == in_memory["rms_mm"]["all"]["total"]


def test_csv_is_plain_utf8_with_full_precision(tmp_path):
    w = SessionWriter(tmp_path, "fmt", {})
    w.sample({"t_s": 0.1 + 0.2, "lap": 2, "segment": "circle", "lat_dev_mm": 1e-7,
              "p": float("nan"), "clipped": True, "not_a_column": 1})
    w.close("aborted", "test")
    raw = (w.path / "samples.csv").read_bytes()
    assert not raw.startswith(b"\xef\xbb\xbf") and b"\r" not in raw
    header, row = raw.decode().splitlines()
    assert header == ",".join(SAMPLE_COLUMNS)
    cells = dict(zip(SAMPLE_COLUMNS, row.split(",")))
    assert cells["t_s"] == "0.30000000000000004" and cells["lap"] == "2"
    assert cells["lat_dev_mm"] == "1e-07" and cells["p"] == "" and cells["clipped"] == "1"
    events = load_session(w.path).events
    assert any("not_a_column" in e.get("message", "") for e in events)


def _appended_as_csv_writer_writes(tmp_path, cols, rows) -> str:
    """Append the rows with the session writer's appender; assert the file's text is what
    csv.writer writes over format_value, and return it."""
    app = writer_mod._CsvAppender(tmp_path / "x.csv", cols)
    for r in rows:
        app.append(r)
    app.close()
    ref = io.StringIO()
    w = csv.writer(ref, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([format_value(r.get(c)) for c in cols])
    assert (tmp_path / "x.csv").read_bytes().decode("utf-8") == ref.getvalue()
    return ref.getvalue()


def test_rows_are_what_csv_writer_writes_quoting_included(tmp_path):
    cols = ["t_s", "segment", "source", "rc", "filt_used"]
    rows = [{"t_s": 0.1, "segment": "circle", "source": "sim", "rc": 0, "filt_used": True},
            {"t_s": float("nan"), "segment": 'say "hi"', "source": "a,b", "rc": None},
            {"t_s": -0.0, "segment": "two\nlines", "source": "tab\there", "rc": np.int64(7)},
            {"t_s": 1e300, "segment": "", "source": " spaced ", "rc": 3}]
    text = _appended_as_csv_writer_writes(tmp_path, cols, rows)
    back = list(csv.reader(io.StringIO(text)))
    assert back[2][1:3] == ['say "hi"', "a,b"] and back[3][1] == "two\nlines"


def test_plain_csv_lines_are_what_csv_writer_writes(tmp_path):
    """The writer joins str() of the cells when every one is a float, int or str: the bytes are
    those of csv.writer over format_value, NaN, quoting and missing columns included."""
    rnd = random.Random(5)
    cols = ["a", "b", "c", "d", "e"]
    cells = [0.1 + 0.2, -0.0, 1e-300, 1e300, math.inf, -math.inf, math.nan, 3, -7, 0, "circle",
             "banana", "a,b", 'say "hi"', "two\nlines", "", " nan ", 12345678901234567890]
    rows = [{c: rnd.choice(cells) for c in cols if rnd.random() < 0.9} for _ in range(3000)]
    _appended_as_csv_writer_writes(tmp_path, cols, rows)


def test_summary_given_by_caller_is_written(tmp_path):
    w = SessionWriter(tmp_path, "given", {})
    w.sample({"t_s": 0.0, "lap": 2, "segment": "straight", "lat_dev_mm": 1.0})
    w.close("completed", "done", summary={"rms_mm": {"all": {"total": 42.0}}, "note": "mine"})
    assert load_session(w.path).summary["note"] == "mine"
    assert manifest_of(w.path)["total_rms_mm"] == 42.0


def test_close_rejects_unknown_status(tmp_path):
    w = SessionWriter(tmp_path, "x", {})
    with pytest.raises(ValueError, match="finished"):
        w.close("finished", "?")
    w.close("completed", "ok")


def test_folder_name_collision_gets_suffix(tmp_path, monkeypatch):
    a = SessionWriter(tmp_path, "same", {})
    b = SessionWriter(tmp_path, "same", {})
    a.close("completed", "a")
    b.close("completed", "b")
    if a.path.name[:16] == b.path.name[:16]:  # same second
        assert b.path.name == a.path.name + "_2"
    assert a.path != b.path


# ------------------------------------------------------------------------------ writer behaviour

def test_control_thread_calls_do_not_wait_for_the_disk(tmp_path, monkeypatch):
    gate = threading.Event()
    original = writer_mod._CsvAppender.append

    def stalled_append(self, row):
        gate.wait(5)
        return original(self, row)

    monkeypatch.setattr(writer_mod._CsvAppender, "append", stalled_append)
    w = SessionWriter(tmp_path, "stall", {})
    t0 = time.perf_counter()
    for i in range(200):
        w.sample({"t_s": i * 0.01, "lap": 1, "segment": "straight", "lat_dev_mm": 0.0})
        w.event("tick", i * 0.01)
    elapsed = time.perf_counter() - t0
    gate.set()
    w.close("completed", "ok")
    assert elapsed < 0.1, f"enqueueing 400 items took {elapsed:.3f} s with the disk stalled"
    assert load_session(w.path).n_samples == 200


def _fsynced_paths(monkeypatch):
    seen = []
    real = os.fsync

    def spy(fd):
        try:
            seen.append(os.path.basename(os.readlink(f"/proc/self/fd/{fd}")))
        except OSError:
            pass
        return real(fd)

    monkeypatch.setattr(os, "fsync", spy)
    return seen


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc")
def test_lap_end_forces_fsync(tmp_path, monkeypatch):
    monkeypatch.setattr(writer_mod, "FSYNC_PERIOD_S", 3600.0)
    seen = _fsynced_paths(monkeypatch)
    w = SessionWriter(tmp_path, "lap", {})
    w.sample({"t_s": 0.0, "lap": 1, "segment": "straight", "lat_dev_mm": 0.0})
    w.lap_end(1, 0.0)
    assert wait_until(lambda: manifest_of(w.path)["laps_completed"] == 1, timeout_s=10.0), \
        "lap end not processed"
    assert "samples.csv" in seen and "events.jsonl" in seen
    w.close("completed", "ok")


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc")
def test_periodic_fsync_without_lap_end(tmp_path, monkeypatch):
    monkeypatch.setattr(writer_mod, "FSYNC_PERIOD_S", 0.05)
    seen = _fsynced_paths(monkeypatch)
    w = SessionWriter(tmp_path, "tick", {})
    w.sample({"t_s": 0.0, "lap": 1, "segment": "straight", "lat_dev_mm": 0.0})
    assert wait_until(lambda: "samples.csv" in seen, timeout_s=2.0), "no periodic fsync"
    w.close("completed", "ok")


def test_manifest_is_replaced_atomically(tmp_path, monkeypatch):
    replaced = []
    real_replace = os.replace

    def spy(src, dst):
        replaced.append((Path(src).name, Path(dst).name))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    w = SessionWriter(tmp_path, "atomic", {})
    failures = []
    stop = threading.Event()

    def reader():
        while not stop.is_set():
            try:
                json.loads((w.path / "manifest.json").read_text())
            except (ValueError, OSError) as exc:
                failures.append(exc)

    t = threading.Thread(target=reader)
    t.start()
    try:
        for i in range(60):
            w.update_manifest(progress=i, blob="x" * 500)
        w.close("completed", "ok")
    finally:
        stop.set()
        t.join()
    assert failures == []
    assert manifest_of(w.path)["progress"] == 59
    manifest_writes = [src for src, dst in replaced if dst == "manifest.json"]
    assert len(manifest_writes) >= 62 and all(src.startswith(".manifest.json.tmp") for src in
                                               manifest_writes)
    assert [f.name for f in w.path.iterdir() if f.name.startswith(".")] == []


# -------------------------------------------------------------------------------- partial lines

def test_partial_last_line_is_dropped(tmp_path):
    w = SessionWriter(tmp_path, "partial", {})
    for row in make_rows(20):
        w.sample(row)
    w.event("a", 0.0)
    w.close("completed", "ok")
    with open(w.path / "samples.csv", "a") as fh:
        fh.write("99.5,3,stra")
    with open(w.path / "events.jsonl", "a") as fh:
        fh.write('{"t_s": 1.0, "ty')
    s = load_session(w.path)
    assert s.n_samples == 20 and s.samples["t_s"][-1] == 19 * 0.05
    assert [e["type"] for e in s.events][-1] == "a"


def test_a_malformed_middle_row_is_skipped_and_counted(tmp_path):
    from core.session.reader import read_csv_table

    w = SessionWriter(tmp_path, "bad", {})
    w.close("completed", "ok")
    with open(w.path / "samples.csv", "a") as fh:
        fh.write("1,2\n")
        fh.write(",".join(["1"] * len(SAMPLE_COLUMNS)) + "\n")
    columns, skipped = read_csv_table(w.path / "samples.csv")
    assert skipped == [2] and len(columns["t_s"]) == 1
    assert len(read_csv_columns(w.path / "samples.csv")["t_s"]) == 1
    assert load_session(w.path).rows_skipped == {"samples.csv": 1}


def test_not_a_session_folder(tmp_path):
    (tmp_path / "plain").mkdir()
    with pytest.raises(SessionError, match="plain.*not a session folder"):
        load_session(tmp_path / "plain")
    with pytest.raises(SessionError, match="missing"):
        load_session(tmp_path / "missing")


# ------------------------------------------------------------------------------- crash recovery

CHILD = r"""
import sys, time
from core.session import SessionWriter
segments = ("straight", "clothoid", "circle")
w = SessionWriter(sys.argv[1], "killed", {"config": {"run": {"excluded_laps": [1]}}})
print(w.path, flush=True)
i = 0
while True:
    w.sample({"t_s": i * 0.01, "lap": 1 + i // 100, "segment": segments[(i // 10) % 3],
              "lat_dev_mm": (i % 7) - 3.0, "true_lat_dev_mm": (i % 5) * 0.5})
    if i % 100 == 99:
        w.lap_end(1 + i // 100, i * 0.01)
    i += 1
    if i % 50 == 0:
        time.sleep(0.002)
"""


def expected_columns(n):
    i = np.arange(n)
    return {"t_s": i * 0.01, "lap": 1 + i // 100,
            "segment": np.array([SEGMENT_TYPES[(k // 10) % 3] for k in i]),
            "lat_dev_mm": (i % 7) - 3.0, "true_lat_dev_mm": (i % 5) * 0.5}


def test_recover_after_sigkill_keeps_every_row(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path)], stdout=subprocess.PIPE,
                            text=True)
    try:
        path = Path(proc.stdout.readline().strip())
        samples = path / "samples.csv"
        assert wait_until(lambda: samples.exists() and samples.read_bytes().count(b"\n") > 350,
                          timeout_s=10.0), "rows not on disk"
        assert recover_crashed(tmp_path) == []  # the writer is still alive: not touched
        assert manifest_of(path)["status"] == "running"
        seen_before_kill = samples.read_bytes().count(b"\n") - 1
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(5)
        proc.stdout.close()
    with open(samples, "a") as fh:  # as if the kill had cut a write in half
        fh.write("12.5,2,circ")

    assert recover_crashed(tmp_path) == [path]
    s = load_session(path)
    m = s.manifest
    assert m["status"] == "crashed"
    assert m["exit_reason"].startswith("process ended without closing the session (recovered ")
    n = s.n_samples
    assert n >= seen_before_kill
    assert samples.read_bytes().endswith(b"\n")
    exp = expected_columns(n)
    for key, values in exp.items():
        np.testing.assert_array_equal(s.samples[key], values)
    assert m["laps_completed"] >= 3
    assert s.summary == recompute_summary(path)
    assert s.summary["rms_mm"] == summary_from_columns(exp)["rms_mm"]
    assert s.events[-1]["type"] == "recovered"
    assert recover_crashed(tmp_path) == []  # already closed


def test_recover_never_touches_a_live_session_of_this_process(tmp_path):
    w = SessionWriter(tmp_path, "live", {})
    w.sample({"t_s": 0.0, "lap": 1, "segment": "straight", "lat_dev_mm": 1.0})
    try:
        assert recover_crashed(tmp_path) == []
        assert manifest_of(w.path)["status"] == "running"
        assert not (w.path / "summary.json").exists()
    finally:
        w.close("completed", "ok")
    assert manifest_of(w.path)["status"] == "completed"


@pytest.mark.skipif(process_start_ticks(os.getpid()) is None, reason="needs /proc")
def test_recover_sees_a_reused_pid(tmp_path):
    w = SessionWriter(tmp_path, "reused", {})
    w.close("completed", "ok")
    m = manifest_of(w.path)
    m["status"] = "running"
    m["process"]["start_ticks"] -= 1  # same pid, but started at another time: another process
    (w.path / "manifest.json").write_text(json.dumps(m))
    assert recover_crashed(tmp_path) == [w.path]
    assert manifest_of(w.path)["status"] == "crashed"


def test_recover_leaves_other_hosts_alone_unless_asked(tmp_path):
    w = SessionWriter(tmp_path, "remote", {})
    w.close("completed", "ok")
    m = manifest_of(w.path)
    m.update(status="running", host="another-pc")
    m["process"]["host"] = "another-pc"
    (w.path / "manifest.json").write_text(json.dumps(m))
    assert recover_crashed(tmp_path) == []
    assert recover_crashed(tmp_path, other_hosts=True) == [w.path]


# ------------------------------------------------------------------------------ listing, export

def test_list_sessions_newest_first_skips_other_folders_names_damaged_ones(tmp_path):
    paths = []
    for label, traj in (("first", "oval"), ("second", "figure8"), ("third", "kidney")):
        w = SessionWriter(tmp_path, label, {"trajectory": {"name": traj},
                                            "config": {"run": {"sim_profile": "nominal"},
                                                       "controller": {"precontrol": True},
                                                       "filter": {"enabled": False}}})
        w.sample({"t_s": 0.0, "lap": 2, "segment": "circle", "lat_dev_mm": 3.0})
        w.close("completed", "ok")
        paths.append(w.path)
    (tmp_path / "not_a_session").mkdir()
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "manifest.json").write_text("{not json")
    rows = list_sessions(tmp_path)
    assert [r["path"] for r in rows] == paths[::-1] + [tmp_path / "broken"]
    assert rows[-1]["status"] == "damaged" and "not valid JSON" in rows[-1]["exit_reason"]
    top = rows[0]
    assert top["label"] == "third" and top["trajectory"] == "kidney"
    assert top["status"] == "completed" and top["precontrol"] is True and top["filter"] is False
    assert top["sim_profile"] == "nominal" and top["total_rms_mm"] == 3.0


def test_export_zip(tmp_path):
    w = SessionWriter(tmp_path / "s", "exp", {})
    w.sample({"t_s": 0.0, "lap": 2, "segment": "circle", "lat_dev_mm": 3.0})
    w.close("completed", "ok")
    out = export_session(w.path, tmp_path / "out.zip")
    with zipfile.ZipFile(out) as zf:
        names = set(zf.namelist())
    assert {f"{w.path.name}/{n}" for n in ("manifest.json", "samples.csv", "measurements.csv",
                                           "events.jsonl", "summary.json")} <= names


# ------------------------------------------------------------------------- `sessions` subcommand

def run_cli(argv, capsys):
    parser = argparse.ArgumentParser()
    sessions_command.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    exit_code = args.func(args)
    return exit_code, capsys.readouterr().out


def test_sessions_command(tmp_path, capsys):
    w = SessionWriter(tmp_path, "cli", {"trajectory": "oval"})
    for row in make_rows(40):
        w.sample(row)
    w.close("completed", "ok")
    exit_code, out = run_cli(["sessions", "list", "--sessions-dir", str(tmp_path)], capsys)
    assert exit_code == 0 and w.path.name in out and "completed" in out
    exit_code, out = run_cli(["sessions", "show", w.path.name, "--sessions-dir", str(tmp_path)], capsys)
    assert exit_code == 0 and "All Laps" in out and "True RMS" in out
    assert "            straight  clothoid    circle     total" in out
    exit_code, out = run_cli(["sessions", "recover", "--sessions-dir", str(tmp_path)], capsys)
    assert exit_code == 0 and "no crashed sessions" in out
    exit_code, out = run_cli(["sessions", "export", str(w.path), str(tmp_path / "x.zip"),
                       "--sessions-dir", str(tmp_path)], capsys)
    assert exit_code == 0 and (tmp_path / "x.zip").is_file()
    with pytest.raises(DozerError, match="nothing_here"):
        run_cli(["sessions", "show", "nothing_here", "--sessions-dir", str(tmp_path)], capsys)


def test_session_modules_import_no_ui_or_drivers():
    code = ("import sys, core.session, core.analysis; "
            "bad = [m for m in ('textual', 'rich', 'dozer_tui', 'drivers') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


# ------------------------------------------------------------------------------ schema versions

def test_a_schema_1_session_reads_under_todays_names(tmp_path):
    """Schema 1 named the filter's CG prediction filt_e_m/filt_n_m/filt_heading_rad and the gate's
    verdict filt_used; the reader maps them to the names that say what they hold."""
    folder = tmp_path / "20250101T000000Z_old"
    folder.mkdir()
    (folder / "manifest.json").write_text(json.dumps({"schema_version": 1, "status": "completed"}))
    (folder / "samples.csv").write_text(
        "t_s,lap,segment,lat_dev_mm,filt_e_m,filt_n_m,filt_heading_rad,filt_used\n"
        "0.1,1,straight,1.5,2.0,3.0,0.25,1\n"
        "0.2,2,circle,-0.5,2.1,3.1,0.5,0\n")
    (folder / "measurements.csv").write_text(
        "t_meas_s,t_arrival_s,e_m,n_m,h_m,instrument_time_ms,rc,source\n"
        "0.05,0.09,2.0,3.0,0.0,,0,sim\n")
    s = load_session(folder)
    assert not {"filt_e_m", "filt_n_m", "filt_heading_rad", "filt_used"} & set(s.samples)
    np.testing.assert_array_equal(s.samples["pred_cg_e_m"], [2.0, 2.1])
    np.testing.assert_array_equal(s.samples["pred_cg_n_m"], [3.0, 3.1])
    np.testing.assert_array_equal(s.samples["pred_heading_rad"], [0.25, 0.5])
    np.testing.assert_array_equal(s.samples["gate_accepted"], [1.0, 0.0])
    assert "filt_prism_e_m" not in s.measurements and s.measurements["e_m"][0] == 2.0


def test_a_current_session_keeps_its_names(tmp_path):
    from core.session import SAMPLE_COLUMNS, SCHEMA_VERSION, SessionWriter
    w = SessionWriter(tmp_path, "now")
    w.sample({"t_s": 0.1, "lap": 1, "segment": "straight", "lat_dev_mm": 1.0,
              "pred_cg_e_m": 4.0, "gate_accepted": 1})
    w.close("completed", "test")
    s = load_session(w.path)
    assert s.manifest["schema_version"] == SCHEMA_VERSION >= 2
    assert list(s.samples) == SAMPLE_COLUMNS and s.samples["pred_cg_e_m"][0] == 4.0


def test_docs_name_every_column_with_its_unit():
    from core.session import MEASUREMENT_COLUMN_INFO, SAMPLE_COLUMN_INFO
    doc = (Path(__file__).resolve().parent.parent / "docs" / "session-files.md").read_text()
    for name, unit, _ in SAMPLE_COLUMN_INFO + MEASUREMENT_COLUMN_INFO:
        assert f"| `{name}` | {unit} |" in doc, name
