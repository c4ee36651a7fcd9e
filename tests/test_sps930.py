"""SPS930 line stream: record parsing, time labels, HAVASD geometry, emulator -> driver over a pty."""

from __future__ import annotations

import math
import time

import pytest

from core.interfaces import ConfigError, InstrumentError, LockState, PositionSource
from drivers.prism_paths import circle_path
from drivers.serial_lines import read_raw_log
from drivers.sps930 import (
    InstrumentClock,
    RecordParser,
    Sps930Settings,
    Sps930Stream,
    enh_to_polar,
    format_time_of_day,
    parse_line,
    parse_time_of_day_s,
    polar_to_enh,
    record_position,
)
from drivers.sps930_emulator import format_record, serve_on_pty

XYZ = Sps930Settings()
STATION = dict(station_e_m=-3.0, station_n_m=0.76, station_h_m=0.2, instrument_height_m=1.5,
               reflector_height_m=0.0, orientation_rad=0.3)


from waits import wait_until  # noqa: E402


def check_against_sent(emu, got, pos_tol_m: float = 3e-4, median_tol_s: float = 0.05) -> None:
    """Every position is the scripted path at an epoch the emulator sampled, and the stamps sit on
    those epochs. Timing is checked loosely (median, maximum): on a loaded 2-CPU box the emulator
    thread can stall for tens of ms and then writes its records late. The exact stamping rule is
    tested with a fake clock in test_stream_stamps_arrival_minus_latency."""
    errors = []
    for m in got:
        epoch, pos = min(emu.sent, key=lambda tp: math.dist(tp[1][:2], (m.e_m, m.n_m)))
        assert math.dist(pos[:2], (m.e_m, m.n_m)) < pos_tol_m
        assert m.h_m == pytest.approx(pos[2], abs=pos_tol_m)
        assert pos == pytest.approx(circle(epoch))
        errors.append(abs(m.t_meas_s - epoch))
    errors.sort()
    assert errors[len(errors) // 2] < median_tol_s, errors
    assert errors[-1] < 0.5, errors


circle = circle_path(center_e_m=1.0, center_n_m=2.0, radius_m=1.0, speed_mps=0.1, h_m=0.05)


# -- parsing ---------------------------------------------------------------------------------------


def test_parse_line():
    assert parse_line("37=1234.567\r") == (37, "1234.567")
    assert parse_line("0") == (0, "")
    assert parse_line("0=complete") == (0, "complete")
    assert parse_line(" 38 = -12.5 ") == (38, "-12.5")
    for junk in ("", "abc", "=5", "37", "x37=1", "12345=1"):
        assert parse_line(junk) is None, junk


def test_xyz_record():
    p = RecordParser(XYZ)
    recs = p.feed(b"0\r\n37=1002.5000\r\n38=501.2500\r\n39=99.1250\r\n", 7.0)
    assert len(recs) == 1 and recs[0].t_arrival_s == 7.0
    assert record_position(recs[0], XYZ) == (501.25, 1002.5, 99.125)  # E, N, H


def test_record_completes_without_waiting_for_the_next():
    p = RecordParser(XYZ)
    assert p.feed(b"0\r\n37=1\r\n38=2\r\n", 1.0) == []
    assert len(p.feed(b"39=3\r\n", 1.1)) == 1  # the last label closes it, no trailing `0` needed


def test_records_of_one_burst_keep_distinct_stamps():
    rec = b"0\r\n37=10.0\r\n38=20.0\r\n39=30.0\r\n"
    recs = RecordParser(XYZ).feed(rec * 2, 5.0, s_per_byte=10 / 9600)
    assert recs[1].t_arrival_s == 5.0
    assert recs[0].t_arrival_s == pytest.approx(5.0 - len(rec) * 10 / 9600)


def test_partial_lines_across_chunks():
    data = b"0\r\n37=10.0\r\n38=20.0\r\n39=30.0\r\n" * 3
    p = RecordParser(XYZ)
    recs = []
    for i in range(0, len(data), 5):
        recs += p.feed(data[i:i + 5], float(i))
    assert [record_position(r, XYZ) for r in recs] == [(20.0, 10.0, 30.0)] * 3


def test_garbage_and_broken_records_are_dropped():
    p = RecordParser(XYZ)
    stream = (b"\xff\x00noise\r\n"
              b"38=5.0\r\n"                          # outside a record: ignored
              b"0\r\n37=1.0\r\n38=zz\r\n39=3.0\r\n"   # bad value: record spoiled
              b"0\r\n37=1.0\r\n"                     # lost lines: incomplete
              b"0\r\n37=1.0\r\n37=1.1\r\n38=2\r\n39=3\r\n"  # duplicate label: spoiled
              b"0=ok\r\n37=4.0\r\n38=5.0\r\n39=6.0\r\n"     # good
              + b"9" * 500 + b"\r\n")                       # over-long line
    recs = p.feed(stream, 0.0)
    assert [record_position(r, XYZ) for r in recs] == [(5.0, 4.0, 6.0)]
    assert recs[0].status == "ok"
    assert p.dropped == 3 and p.garbage_lines == 2


def test_havasd_geometry_degrees_and_gon():
    for unit in ("deg", "gon"):
        s = Sps930Settings(record_format="havasd", angle_unit=unit, **STATION)
        ha, va, sd = enh_to_polar(2.0, 3.0, 0.1, s)
        assert polar_to_enh(ha, va, sd, s) == pytest.approx((2.0, 3.0, 0.1), abs=1e-9)
    s = Sps930Settings(record_format="havasd", angle_unit="gon")
    # due east of the station, level: HA 100 gon, VA 100 gon
    assert polar_to_enh(100.0, 100.0, 10.0, s) == pytest.approx((10.0, 0.0, 0.0), abs=1e-9)
    s = Sps930Settings(record_format="havasd", angle_unit="deg")
    assert polar_to_enh(90.0, 90.0, 10.0, s) == pytest.approx((10.0, 0.0, 0.0), abs=1e-9)


def test_havasd_record():
    s = Sps930Settings(record_format="havasd", angle_unit="gon", **STATION)
    p = RecordParser(s)
    recs = p.feed(format_record(2.0, 3.0, 0.1, s), 0.0)
    assert record_position(recs[0], s) == pytest.approx((2.0, 3.0, 0.1), abs=2e-4)


def test_unknown_format_is_a_config_error():
    with pytest.raises(ConfigError, match="angle unit"):
        Sps930Settings(angle_unit="mil")
    with pytest.raises(ConfigError, match="record format"):
        Sps930Settings(record_format="nmea")


def test_time_of_day_formats():
    assert parse_time_of_day_s("13.254512", "hms") == pytest.approx(13 * 3600 + 25 * 60 + 45.12)
    assert parse_time_of_day_s("0.0005", "hms") == pytest.approx(5.0)
    assert parse_time_of_day_s("48345.25", "seconds") == 48345.25
    with pytest.raises(ValueError):
        parse_time_of_day_s("13.6100", "hms")
    for t in (0.0, 59.99, 3600.5, 86399.99):
        assert parse_time_of_day_s(format_time_of_day(t, "hms"), "hms") == pytest.approx(t, abs=0.006)


def test_time_label_record_waits_for_time():
    s = Sps930Settings(time_label=51)
    p = RecordParser(s)
    assert p.feed(b"0\r\n37=1\r\n38=2\r\n39=3\r\n", 0.0) == []
    recs = p.feed(b"51=13.254512\r\n", 0.01)
    assert recs[0].values[51] == "13.254512"
    # a record without its time line is still used, at the next record start
    assert p.feed(b"0\r\n37=1\r\n38=2\r\n39=3\r\n", 0.1) == []
    assert len(p.feed(b"0\r\n", 0.2)) == 1


def test_instrument_clock_min_delay_and_midnight():
    c = InstrumentClock(latency_s=0.02)
    # arrival = epoch + 0.02 .. 0.05 s; instrument clock 1000 s ahead of the control clock
    for i, extra in enumerate([0.03, 0.0, 0.02, 0.01]):
        t_epoch = 5.0 + 0.1 * i
        t_meas = c.map(t_epoch + 1000.0, t_epoch + 0.02 + extra)
    assert t_meas == pytest.approx(t_epoch, abs=1e-9)
    assert c.unwrap(86399.9) == 86399.9
    assert c.unwrap(0.1) == pytest.approx(86400.1)


# -- driver with a fake transport --------------------------------------------------------------------


class ChunkTransport:
    """Hands out scripted chunks, one per read, then nothing (a read timeout)."""

    def __init__(self, chunks) -> None:
        self.chunks = list(chunks)
        self.in_waiting = 0

    def read(self, size: int = 1) -> bytes:
        if self.chunks:
            return self.chunks.pop(0)
        time.sleep(0.005)
        return b""

    def close(self) -> None:
        pass


def test_stream_stamps_arrival_minus_latency():
    t = [10.0]
    port = ChunkTransport([b"0\r\n37=2.0\r\n38=1.0\r\n39=0.5\r\n"])
    src = Sps930Stream("fake://sps", Sps930Settings(latency_s=0.08), clock=lambda: t[0],
                       transport=port)
    assert isinstance(src, PositionSource)
    src.start(10.0)
    assert wait_until(lambda: src.records == 1)
    (m,) = src.poll(10.0)
    assert (m.e_m, m.n_m, m.h_m) == (1.0, 2.0, 0.5)
    assert m.t_arrival_s == 10.0 and m.t_meas_s == pytest.approx(9.92)
    assert m.instrument_time_ms is None and m.source == "sps930"
    assert src.lock_state() == LockState.LOCKED
    t[0] = 10.6
    assert src.lock_state() == LockState.LOST
    assert src.poll(10.6) == []
    src.stop()
    src.stop()


# -- emulator -> driver over a pty -------------------------------------------------------------------


@pytest.mark.parametrize("fmt, unit", [("xyz", "deg"), ("havasd", "deg"), ("havasd", "gon")])
def test_pty_positions_match_the_scripted_path(fmt, unit):
    s = Sps930Settings(record_format=fmt, angle_unit=unit, latency_s=0.05,
                       **(STATION if fmt == "havasd" else {}))
    emu, path = serve_on_pty(circle, s, rate_hz=20.0, latency_s=0.05)
    src = Sps930Stream(path, s)
    try:
        src.start(time.monotonic())
        got = []
        assert wait_until(lambda: got.extend(src.poll(time.monotonic())) or len(got) >= 6)
        assert src.lock_state() == LockState.LOCKED
        check_against_sent(emu, got)
        assert all(m.t_arrival_s - m.t_meas_s == pytest.approx(0.05) for m in got)
        assert all(b.t_meas_s > a.t_meas_s for a, b in zip(got, got[1:]))
    finally:
        src.stop()
        emu.close()


def test_pty_time_label_maps_instrument_epochs():
    s = Sps930Settings(time_label=51, time_format="hms", latency_s=0.03)
    emu, path = serve_on_pty(circle, s, rate_hz=20.0, latency_s=0.03,
                             time_of_day_offset_s=86400.0 - 0.2 - time.monotonic())
    src = Sps930Stream(path, s)
    try:
        src.start(time.monotonic())
        got = []
        assert wait_until(lambda: got.extend(src.poll(time.monotonic())) or len(got) >= 8)
        assert all(m.instrument_time_ms is not None for m in got)
        # the instrument epochs (10 ms resolution in hh.mmssss) map back onto the sampled epochs,
        # even for records the emulator wrote late: the time label is what makes that possible
        # The envelope only tightens, so a stalled early record can bias the first stamps late,
        # never early (beyond the 5 ms rounding of the time); later ones sit on their epochs.
        errors = []
        for m in got:
            epoch, _ = min(emu.sent, key=lambda tp: math.dist(tp[1][:2], (m.e_m, m.n_m)))
            errors.append(m.t_meas_s - epoch)
        assert min(errors) > -0.006, errors
        assert max(abs(x) for x in errors[len(errors) // 2:]) < 0.02, errors
        # crossing midnight keeps the instrument time increasing
        inst = [m.instrument_time_ms for m in got]
        assert inst == sorted(inst) and inst[-1] > 86400e3
    finally:
        src.stop()
        emu.close()


def test_pty_garbage_and_split_writes():
    emu, path = serve_on_pty(circle, XYZ, rate_hz=20.0)
    emu.garbage_every = 2
    emu.split_writes = True
    src = Sps930Stream(path, XYZ)
    try:
        src.start(time.monotonic())
        got = []
        assert wait_until(lambda: got.extend(src.poll(time.monotonic())) or len(got) >= 5)
        assert src.garbage_lines >= 1
        check_against_sent(emu, got, median_tol_s=0.08)  # a piecewise record arrives ~10 ms later
    finally:
        src.stop()
        emu.close()


def test_pty_lock_lost_after_silence_and_back():
    s = Sps930Settings(lost_after_s=0.2)
    emu, path = serve_on_pty(circle, s, rate_hz=20.0)
    src = Sps930Stream(path, s)
    try:
        src.start(time.monotonic())
        assert wait_until(lambda: src.lock_state() == LockState.LOCKED)
        emu.silent = True
        assert wait_until(lambda: src.lock_state() == LockState.LOST)
        assert time.monotonic() - src.last_arrival_s > 0.2
        emu.silent = False
        assert wait_until(lambda: src.lock_state() == LockState.LOCKED)
    finally:
        src.stop()
        emu.close()


def test_no_records_at_all_goes_from_unknown_to_lost():
    s = Sps930Settings(lost_after_s=0.1)
    emu, path = serve_on_pty(circle, s, rate_hz=20.0)
    emu.silent = True
    src = Sps930Stream(path, s)
    try:
        src.start(time.monotonic())
        assert src.lock_state() == LockState.UNKNOWN
        assert wait_until(lambda: src.lock_state() == LockState.LOST)
    finally:
        src.stop()
        emu.close()


def test_pty_port_vanishing_raises_naming_the_port():
    emu, path = serve_on_pty(circle, XYZ, rate_hz=20.0)
    src = Sps930Stream(path, XYZ)
    try:
        src.start(time.monotonic())
        assert wait_until(lambda: src.records >= 1)
        emu.vanish()

        def failed() -> bool:
            try:
                src.poll(time.monotonic())
            except InstrumentError as exc:
                assert path in str(exc) and ("gone" in str(exc) or "failed on read" in str(exc))
                return True
            return False

        assert wait_until(failed)
        assert src.lock_state() == LockState.LOST
    finally:
        src.stop()
        emu.close()


def test_open_missing_port(tmp_path):
    with pytest.raises(InstrumentError, match=f"cannot open SPS930 port {tmp_path / 'nope'}"):
        Sps930Stream(str(tmp_path / "nope"), XYZ).start(0.0)


def test_raw_log_has_one_row_per_line(tmp_path):
    log = tmp_path / "sps.log"
    port = ChunkTransport([b"0\r\n37=2.0\r\n38=1", b".0\r\n39=0.5\r\n"])
    src = Sps930Stream("fake://sps", XYZ, transport=port, raw_log_path=log)
    src.start(0.0)
    assert wait_until(lambda: src.records == 1)
    src.stop()
    rows = read_raw_log(log)
    assert [r.line for r in rows] == ["0", "37=2.0", "38=1.0", "39=0.5"]
    assert {r.direction for r in rows} == {"RX"}


def test_cli_emulate_sps930_streams_a_circle():
    import subprocess
    import sys

    from dozer_tui.commands.emulate import SPS930_PATH

    proc = subprocess.Popen([sys.executable, "-m", "dozer_tui", "emulate", "sps930", "--rate", "20",
                             "--seconds", "10"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        first = proc.stdout.readline()
        assert first.startswith("port: ")
        src = Sps930Stream(first.split(": ", 1)[1].strip(), XYZ)
        src.start(time.monotonic())
        got = []
        try:
            assert wait_until(lambda: got.extend(src.poll(time.monotonic())) or len(got) >= 5,
                              timeout_s=5)
        finally:
            src.stop()
        for m in got:  # on the circle (its phase is the emulator's own clock)
            ce, cn = 0.0, 0.7638
            assert math.hypot(m.e_m - ce, m.n_m - cn) == pytest.approx(1.0, abs=1e-3)
        assert SPS930_PATH(0.0) == pytest.approx((1.0, 0.7638, 0.05))
        proc.terminate()
        assert proc.wait(timeout=5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_lap_session_setup_takes_the_sps930_settings_from_the_config(tmp_path):
    from core.config import build_config
    from core.interfaces import RealClock
    from core.trajectory import load_trajectory
    from dozer_tui.instruments import open_instruments
    from dozer_tui.options import Setup

    cfg_file = tmp_path / "lab.toml"
    cfg_file.write_text('[sps930]\nrecord_format = "havasd"\nangle_unit = "gon"\nlatency_s = 0.08\n'
                        '[total_station]\nstation_e_m = 1.5\n')
    cfg = build_config(config_file=cfg_file)
    setup = Setup(cfg=cfg, trajectory=load_trajectory("oval"), sessions_dir=tmp_path,
                  total_station="sps930:/dev/null-does-not-exist", box_port="/dev/null-neither")
    inst = open_instruments(setup, RealClock(), tmp_path)
    try:
        s = inst.source.settings
        assert (s.record_format, s.angle_unit, s.latency_s, s.station_e_m) == ("havasd", "gon", 0.08, 1.5)
    finally:
        inst.close()
