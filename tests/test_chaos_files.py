"""Files, folders and processes under accident and attack (the companion of test_chaos.py): a
session's export and report never read or write outside its folder, a session is completed only
if every row reached the disk, what is written is written whole, what is read is bounded by the
bytes read (devices and pipes too), bad files are one line and exit 2, and the emulators idle
and leave on a signal. Faults are injected (a disk that fills, a file that refuses), seeded where
they are drawn, and every wait is bounded."""

from __future__ import annotations

import builtins
import contextlib
import errno
import io
import json
import os
import random
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
from waits import wait_until

import core.files
import core.session.writer as writer_mod
from core.config import build_config
from core.interfaces import VirtualClock
from core.session.writer import WAKE_ROWS, SessionWriter
from core.trajectory import load_trajectory
from core.trajectory.export import export_csv
from core.trajectory.geometry import TrajectoryError
from dozer_tui.assembly import prepare_run
from dozer_tui.cli import main
from dozer_tui.options import Setup
from tests.faults import FullDisk

ROOT = Path(__file__).resolve().parent.parent
SEED = 20261224


def _cli(*args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(list(args))
    return status, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    """One short simulated session (an open path of 0.6 m, virtual time)."""
    root = tmp_path_factory.mktemp("chaos-files")
    points = root / "short-open.txt"
    points.write_text("0 0\n0.2 0\n0.4 0.01\n0.6 0.03\n")
    cfg = build_config("nominal", overrides={"run": {"laps": 1, "excluded_laps": []}})
    setup = Setup(cfg=cfg, trajectory=load_trajectory(str(points)), sessions_dir=root / "sessions")
    runner, writer, inst = prepare_run(setup, VirtualClock())
    try:
        assert runner.run().status == "completed"
    finally:
        inst.close()
    return writer.path


# ------------------------------------------------------------- nothing outside its place (export)

def test_export_never_follows_a_link_out_of_the_session_and_says_so(session, tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("not the session's")
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "more.txt").write_text("not the session's either")
    (session / "stolen.txt").symlink_to(secret)
    (session / "stolen-folder").symlink_to(outside, target_is_directory=True)
    try:
        status, out, _ = _cli("sessions", "export", str(session), str(tmp_path / "s.zip"))
    finally:
        (session / "stolen.txt").unlink()
        (session / "stolen-folder").unlink()
    assert status == 0
    with zipfile.ZipFile(tmp_path / "s.zip") as zf:
        names = zf.namelist()
        contents = b"".join(zf.read(n) for n in names)
    assert f"{session.name}/manifest.json" in names
    assert not any("stolen" in n for n in names), names
    assert b"not the session's" not in contents
    assert f"not exported (a link, never followed): stolen.txt -> {secret}" in out
    assert "stolen-folder ->" in out


def test_export_names_entries_after_the_session_whatever_the_current_folder(session, tmp_path,
                                                                            monkeypatch):
    report_dir = session / "cwd-here"
    report_dir.mkdir()
    monkeypatch.chdir(report_dir)
    try:
        assert _cli("sessions", "export", "..", str(tmp_path / "out.zip"))[0] == 0
    finally:
        monkeypatch.chdir(tmp_path)
        report_dir.rmdir()
    names = zipfile.ZipFile(tmp_path / "out.zip").namelist()
    assert f"{session.name}/manifest.json" in names
    assert all(n.startswith(f"{session.name}/") for n in names), names


# ------------------------------------------------------------- nothing outside its place (report)

def test_a_report_folder_that_is_a_link_is_refused(session, tmp_path):
    target = tmp_path / "elsewhere"
    target.mkdir()
    (target / "report.md").write_text("the user's own report")
    link = session / "report"
    link.symlink_to(target, target_is_directory=True)
    try:
        status, _, err = _cli("sessions", "report", str(session))
        status_out, _, err_out = _cli("sessions", "report", str(session), "--out", str(link))
    finally:
        link.unlink()
    assert status == status_out == 2
    assert "is a symbolic link" in err and "refused" in err and len(err.splitlines()) == 1
    assert "is a symbolic link" in err_out
    assert (target / "report.md").read_text() == "the user's own report"
    assert sorted(p.name for p in target.iterdir()) == ["report.md"]


def test_a_report_replaces_a_linked_file_never_writes_through_it_and_cleans_temporaries(
        session, tmp_path):
    out = tmp_path / "report"
    out.mkdir()
    victim = tmp_path / "victim.md"
    victim.write_text("keep me")
    (out / "report.md").symlink_to(victim)
    stale = [out / ".figure-8-deviation.png.tmp-4242-99", out / ".report.md.tmp-4242-99"]
    for tmp in stale:
        tmp.write_bytes(b"left by a killed report")
    mine = out / ".notes.tmp-1"  # not one of the report's: let be
    mine.write_text("the user's")
    status, _, err = _cli("sessions", "report", str(session), "--out", str(out))
    assert status == 0, err
    assert victim.read_text() == "keep me"
    assert not (out / "report.md").is_symlink() and "Table 2" in (out / "report.md").read_text()
    assert not any(tmp.exists() for tmp in stale)
    assert mine.exists()


class _FullFile:
    """A file on a disk with `room[0]` bytes left: a write that does not fit writes what fits
    and fails with ENOSPC."""

    def __init__(self, fh, room: list[int]) -> None:
        self._fh, self._room = fh, room

    def write(self, data) -> int:
        fit = max(0, min(len(data), self._room[0]))
        self._room[0] -= fit
        self._fh.write(data[:fit])
        if fit < len(data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return fit

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self._fh.close()

    def __getattr__(self, name):
        return getattr(self._fh, name)


def full_disk(monkeypatch, free_bytes: int) -> None:
    """Every file core.files writes (the atomic replacements) lands on a disk with `free_bytes`
    left: deterministic, unlike filling a real file system."""
    room = [free_bytes]

    def opener(file, mode="r", *args, **kwargs):
        fh = builtins.open(file, mode, *args, **kwargs)
        return _FullFile(fh, room) if "w" in mode else fh

    monkeypatch.setattr(core.files, "open", opener, raising=False)


def test_a_report_into_a_full_disk_is_one_line_exit_1_and_keeps_the_old_files(
        session, tmp_path, monkeypatch):
    out = tmp_path / "report"
    out.mkdir()
    (out / "report.md").write_text("the last report")
    (out / "figure-8-deviation.png").write_bytes(b"the last figure")
    full_disk(monkeypatch, free_bytes=random.Random(SEED).randrange(0, 20_000))
    status, _, err = _cli("sessions", "report", str(session), "--out", str(out))
    assert status == 1
    assert len(err.strip().splitlines()) == 1 and "No space left on device" in err, err
    assert "internal error" not in err and "figure-8-deviation.png" in err
    assert (out / "report.md").read_text() == "the last report"
    assert (out / "figure-8-deviation.png").read_bytes() == b"the last figure"
    assert not [p.name for p in out.iterdir() if ".tmp-" in p.name]


def test_trajectory_export_on_a_full_disk_keeps_the_file_it_would_replace(tmp_path, monkeypatch):
    out = tmp_path / "oval.csv"
    export_csv(load_trajectory("oval"), out)
    before = out.read_bytes()
    full_disk(monkeypatch, free_bytes=len(before) // 3)
    with pytest.raises(TrajectoryError, match="No space left on device"):
        export_csv(load_trajectory("oval"), out, spacing_m=0.05)
    assert out.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["oval.csv"]


# ------------------------------------------------- a session is completed only if its rows are on disk

@pytest.fixture
def slow_writer(monkeypatch):
    """The writer thread's period made a minute: it wakes only when asked to."""
    monkeypatch.setattr(writer_mod, "WRITER_PERIOD_S", 60.0)


def test_an_error_first_met_while_close_drains_the_queue_aborts_the_session(tmp_path,
                                                                            slow_writer):
    disk = FullDisk(10 ** 9)
    writer = SessionWriter(tmp_path, "drain", disk=disk)
    disk.free_bytes = 100  # fills up while the rows still wait in the queue
    for i in range(5):
        writer.sample({"t_s": 0.1 * i, "lap": 1})
    status, reason = writer.close("completed", "1 laps driven")
    m = json.loads((writer.path / "manifest.json").read_text())
    assert status == m["status"] == "aborted"
    assert reason == m["exit_reason"]
    assert reason.startswith("1 laps driven, but the session files could not all be written")
    assert "No space left on device" in reason and "Free disk space" in reason
    assert writer.close("completed", "again") == (status, reason)  # the second call: the first's


def test_the_writer_meets_a_write_error_without_waiting_for_its_period(tmp_path, slow_writer):
    disk = FullDisk(10 ** 9)
    writer = SessionWriter(tmp_path, "prompt", disk=disk)
    disk.free_bytes = 100
    try:
        for i in range(WAKE_ROWS):
            writer.sample({"t_s": 0.1 * i, "lap": 1})
        assert wait_until(lambda: writer.error is not None, timeout_s=10.0)
        assert "No space left on device" in writer.error
    finally:
        writer.close("aborted", "test over")


def test_a_batch_run_on_a_full_disk_never_ends_completed(tmp_path, monkeypatch):
    """However far the writer lags (here: it only writes when closing), the run's status is the
    close's: not "completed", and the exit status is 1."""
    monkeypatch.setattr(writer_mod, "WRITER_PERIOD_S", 60.0)
    monkeypatch.setattr(writer_mod, "WAKE_ROWS", 10 ** 9)
    disk = FullDisk(10 ** 9)
    points = tmp_path / "short.txt"
    points.write_text("0 0\n0.2 0\n0.4 0.01\n0.6 0.03\n")
    cfg = build_config("nominal", overrides={"run": {"laps": 1, "excluded_laps": []}})
    setup = Setup(cfg=cfg, trajectory=load_trajectory(str(points)), sessions_dir=tmp_path / "s")

    def writer_class(*args, **kwargs):
        writer = SessionWriter(*args, disk=disk, **kwargs)
        disk.free_bytes = 5000  # the header and the first manifest are written
        return writer

    runner, writer, inst = prepare_run(setup, VirtualClock(), writer_class=writer_class)
    try:
        result = runner.run()
    finally:
        inst.close()
    m = json.loads((writer.path / "manifest.json").read_text())
    assert result.status == m["status"] == "aborted", result.reason
    assert "could not all be written" in result.reason and result.reason == m["exit_reason"]


# --------------------------------------------------------------- what is read: whole and bounded

@pytest.mark.parametrize("cut", ["mid-number", "missing-field"])
def test_a_point_file_cut_mid_record_is_refused_naming_the_line(tmp_path, cut):
    """A survey's E N H points: each loaded as a shorter (or wrong) path before."""
    pts = load_trajectory("oval").points(0.5)
    lines = ["E,N,H\n"] + [f"{e:.4f},{n:.4f},0.0500\n" for e, n in zip(pts["e_m"], pts["n_m"])]
    k = random.Random(f"{SEED}-{cut}").randrange(10, len(lines) - 1)
    if cut == "mid-number":  # the file ends inside a record: no line end
        cut_text = "".join(lines[:k]) + lines[k][:len(lines[k]) // 2]
    else:  # a record lost its last field, the file goes on
        cut_text = "".join(lines[:k]) + ",".join(lines[k].split(",")[:2]) + "\n" + \
            "".join(lines[k + 1:])
    path = tmp_path / "cut.csv"
    path.write_text(cut_text)
    status, _, err = _cli("trajectory", "show", str(path))
    assert status == 2, err
    assert f"{path}:{k + 1}:" in err and "cut mid-record" in err and len(err.splitlines()) == 1


def _peak_rss_mib(args: list[str], timeout_s: float = 60.0) -> tuple[int, float, str, float]:
    """Run `dozer-tui ARGS` in a fresh process: (exit status, peak RSS MiB, stderr, seconds)."""
    code = ("import resource, sys\nfrom dozer_tui.cli import main\nrc = main(sys.argv[1:])\n"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)\n"
            "sys.exit(rc)")
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                         timeout=timeout_s, cwd=ROOT)
    *lines, rss_kib = out.stderr.strip().splitlines()
    return out.returncode, int(rss_kib) / 1024, "\n".join(lines), time.monotonic() - t0


@pytest.mark.parametrize("what", ["trajectory", "trajectory-link", "landxml-link", "config",
                                  "calibration"])
def test_a_device_that_never_ends_is_refused_at_the_byte_limit(tmp_path, what):
    zero = "/dev/zero"
    if what == "calibration":  # a device is not a calibration file: a sparse GiB of zeros is
        zero = str(tmp_path / "huge.json")
        with open(zero, "wb") as fh:
            fh.truncate(2**30)
    if what.endswith("-link"):
        link = tmp_path / ("zero.xml" if what.startswith("landxml") else "zero.txt")
        link.symlink_to(zero)
        zero = str(link)
    args = {"trajectory": ["trajectory", "show", zero],
            "trajectory-link": ["--batch", "--trajectory", zero, "--sessions-dir", str(tmp_path)],
            "landxml-link": ["trajectory", "show", zero],
            "config": ["--batch", "--config", zero, "--sessions-dir", str(tmp_path)],
            "calibration": ["calibration", "show", zero]}[what]
    status, rss_mib, err, _ = _peak_rss_mib(args)
    assert status == 2, err
    assert len(err.splitlines()) == 1 and "internal error" not in err
    # LandXML is parsed while it is read: zeros are no XML at the first byte
    bounded = "not well-formed" if what == "landxml-link" else "more than"
    assert (bounded in err or "a line longer than" in err) and Path(zero).name in err, err
    assert rss_mib < 300, f"peak RSS {rss_mib:.0f} MiB"


def test_a_pipe_without_a_writer_is_read_as_empty_not_waited_on(tmp_path):
    fifo = tmp_path / "points.txt"
    os.mkfifo(fifo)
    status, _, err, seconds = _peak_rss_mib(["trajectory", "show", str(fifo)], timeout_s=60.0)
    assert status == 2 and "0 point(s)" in err, err


# ------------------------------------------------------------ emulators: idle, and gone on a signal

def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process `pid` (/proc/PID/stat, fields 14 and 15)."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.parametrize("device, sig, client", [("geocom", signal.SIGTERM, True),
                                                 ("geocom", signal.SIGINT, False),
                                                 ("lab", signal.SIGTERM, True),
                                                 ("lab", signal.SIGINT, False)])
def test_an_emulator_idles_and_exits_within_a_second_of_a_signal(device, sig, client):
    import serial

    proc = subprocess.Popen([sys.executable, "-m", "dozer_tui", "emulate", device],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        port = proc.stdout.readline().rsplit(": ", 1)[-1].strip()  # the GeoCOM port comes first
        assert port.startswith("/dev/"), proc.stderr.read()
        time.sleep(0.5)  # the emulator settles into its wait
        cpu0, t0 = _cpu_s(proc.pid), time.monotonic()
        time.sleep(2.0)
        idle = (_cpu_s(proc.pid) - cpu0) / (time.monotonic() - t0)
        assert idle < 0.1, f"{device} idles at {idle:.0%} of a core"
        if client:
            with serial.Serial(port, 19200 if device == "geocom" else 115200, timeout=5) as s:
                s.write(b"\n%R1Q,5003:\r\n")  # the instrument's serial number
                assert s.readline().startswith(b"%R1P,0,0:0,")
                s.write(b"\n%R1Q,2008:1,0\r\n")  # a measurement, left unanswered in flight
                proc.send_signal(sig)  # the port still open
                t_sig = time.monotonic()
                proc.wait(timeout=5)
        else:
            proc.send_signal(sig)
            t_sig = time.monotonic()
            proc.wait(timeout=5)
        assert time.monotonic() - t_sig < 1.0, f"{device} took {time.monotonic() - t_sig:.2f} s"
        assert proc.returncode == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()


# ------------------------------------------- a disk remounted read-only: the reason is not lost

def test_a_disk_remounted_read_only_keeps_the_reason_for_the_screen_and_the_recovery(tmp_path):
    """Nothing of the end reaches the folder (EROFS on every write): the stop record is kept in
    the state folder, so the listing and a reader (the Summary screen's) say how the run ended,
    and the recovery, once the disk is writable again, closes it so, never as crashed."""
    import functools

    from core.session import list_sessions, load_session, read_events, recover_session
    from core.session.unclosed import stop_record
    from tests.faults import CallbackClock, RefusingDisk

    disk = RefusingDisk(errno.EROFS)
    cfg = build_config("nominal", overrides={"run": {"laps": 1, "excluded_laps": []}})
    setup = Setup(cfg=cfg, trajectory=load_trajectory("oval"), sessions_dir=tmp_path)
    runner, writer, inst = prepare_run(setup, CallbackClock(50, lambda: setattr(disk, "refusing",
                                                                                True)),
                                       writer_class=functools.partial(SessionWriter, disk=disk))
    try:
        result = runner.run()
    finally:
        inst.close()
    assert result.status == "aborted" and "Read-only file system" in result.reason
    assert "how the run ended is kept in" in result.reason  # the screen's words say where
    raw = json.loads((writer.path / "manifest.json").read_text())
    assert raw["status"] == "running"  # the folder took nothing of the end
    shown = load_session(writer.path).manifest
    assert shown["status"] == "aborted" and shown["exit_reason"].startswith(
        "the session files cannot be written")
    (row,) = list_sessions(tmp_path)
    assert row["status"] == "aborted" and row["exit_reason"] == shown["exit_reason"]
    disk.refusing = False  # remounted read-write by the operator
    m = recover_session(writer.path)
    assert m["status"] == "aborted" and m["exit_reason"].startswith(shown["exit_reason"])
    assert "Read-only file system" in m["exit_reason"]
    (recovered,) = [e for e in read_events(writer.path / "events.jsonl")
                    if e["type"] == "recovered"]
    assert recovered["reason"] == m["exit_reason"]
    assert stop_record(raw) is None  # taken by the folder, forgotten


# ------------------------------------------ everything from a file through the config's bounds

@pytest.fixture(scope="module")
def calibration_file(tmp_path_factory) -> Path:
    from core.calibration.model import Calibration, CurvePoint, SpeedCurve
    from core.calibration.store import save_calibration
    from core.vehicle import curvature_from_p

    points = tuple(CurvePoint(float(curvature_from_p(p, 0.184)), float(p), 0.01, 2, 0.01)
                   for p in (60, 80, 100, 120, 140))
    cal = Calibration(name="hand", created_utc="2026-01-02T03:04:05Z",
                      instrument={"kind": "sim"}, vehicle={"track_gauge_m": 0.16},
                      speeds=(0.1,), drives=(), curves=(SpeedCurve(0.1, points),), meta={},
                      actuator_lag_s=0.2)
    return save_calibration(cal, tmp_path_factory.mktemp("cal") / "hand.json")


@pytest.mark.parametrize("key, value", [("actuator_lag_s", -1.0), ("actuator_lag_s", 1e308),
                                        ("actuator_lag_s", float("nan"))])
def test_a_hand_edited_calibration_goes_through_the_config_bounds(calibration_file, tmp_path,
                                                                  key, value):
    data = json.loads(calibration_file.read_text())
    data[key] = value
    edited = tmp_path / "edited.json"
    edited.write_text(json.dumps(data))
    status, _, err = _cli("calibration", "show", str(edited))
    assert status == 2, err
    assert len(err.splitlines()) == 1
    assert f"calibration file {edited}: {key} = " in err and "out of range" in err


@pytest.mark.parametrize("edit, where", [
    (lambda d: d.__setitem__("effective_gauge_m", float("inf")), "effective_gauge_m = inf"),
    (lambda d: d["curves"][0].__setitem__("effective_gauge_m", float("nan")),
     "curves[0].effective_gauge_m = nan"),
    (lambda d: d["curves"][0]["points"][1].__setitem__("sigma_kappa", float("-inf")),
     "curves[0].points[1].sigma_kappa = -inf"),
])
def test_a_calibration_number_that_is_not_finite_is_refused_naming_it(calibration_file, tmp_path,
                                                                      edit, where):
    """Python's json reads NaN and Infinity; these were accepted and a run completed with them."""
    data = json.loads(calibration_file.read_text())
    edit(data)
    edited = tmp_path / "edited.json"
    edited.write_text(json.dumps(data))
    status, _, err = _cli("calibration", "show", str(edited))
    assert status == 2, err
    assert err.strip().endswith(f"calibration file {edited}: {where} is not a finite number"), err


def test_calibration_show_of_a_file_creates_no_sessions_folder(calibration_file, tmp_path,
                                                               monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DOZER_TUI_SESSIONS", raising=False)
    status, out, err = _cli("calibration", "show", str(calibration_file))
    assert status == 0, err
    assert "calibration 'hand'" in out
    assert list(tmp_path.iterdir()) == []


def test_a_voltage_map_with_equal_voltages_is_a_config_error(tmp_path):
    config = tmp_path / "equal.toml"
    config.write_text("[voltage.right]\nvolt_a_v = 1.0\nvolt_b_v = 1.0\n")
    status, _, err = _cli("--batch", "--config", str(config), "--sessions-dir",
                          str(tmp_path / "s"))
    assert status == 2 and len(err.splitlines()) == 1, err
    assert "voltage.right: the two calibration voltages must differ" in err
    assert not (tmp_path / "s").exists() or not list((tmp_path / "s").iterdir())


def test_deeply_nested_toml_is_a_config_error(tmp_path):
    depth = random.Random(SEED).randrange(5_000, 50_000)
    config = tmp_path / "deep.toml"
    config.write_text("a = " + "[" * depth + "]" * depth + "\n")
    status, _, err = _cli("--batch", "--config", str(config), "--sessions-dir",
                          str(tmp_path / "s"))
    assert status == 2 and len(err.splitlines()) == 1, err
    assert "nested too deeply" in err


def test_sessions_list_and_show_on_a_read_only_archive_write_nothing(session, monkeypatch):
    """As root, chmod does not stop a write: every file opened for writing, folder made or file
    removed under the archive while listing and showing is caught by an audit hook instead."""
    archive = session.parent
    written: list[str] = []
    watching = [True]

    def audit(event: str, args) -> None:
        if not watching[0]:
            return
        if event == "open" and args[0] is not None and str(args[0]).startswith(str(archive)):
            mode, flags = args[1], args[2]
            if (mode and any(c in mode for c in "wax+")) or (flags or 0) & (os.O_WRONLY | os.O_RDWR):
                written.append(f"open {args[0]}")
        elif event in ("os.mkdir", "os.remove", "os.rename") \
                and str(args[0]).startswith(str(archive)):
            written.append(f"{event} {args[0]}")

    sys.addaudithook(audit)  # cannot be removed: `watching` turns it off
    try:
        listed = _cli("sessions", "list", "--sessions-dir", str(archive))
        shown = _cli("sessions", "show", session.name, "--sessions-dir", str(archive))
    finally:
        watching[0] = False
    assert listed[0] == 0 and session.name in listed[1], listed
    assert shown[0] == 0 and "All Laps" in shown[1], shown
    assert written == []
