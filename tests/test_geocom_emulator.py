"""The GeoCOM emulator over os.openpty() through a real serial.Serial, and the driver against it."""

import math
import re
import threading
import time

import pytest
import serial
from waits import collect_until, raised_within, wait_until

from core.interfaces import InstrumentError, LockState
from drivers.geocom import (
    GRC_COM_TIMEDOUT,
    GeoComSetup,
    GeoComTotalStation,
    build_request,
    decode_double,
    decode_long,
    decode_string,
    parse_reply,
)
from drivers.geocom_emulator import EmulatorConfig, serve_on_pty, serve_on_socket
from drivers.prism_paths import circle_path, static_point
from drivers.serial_lines import read_raw_log

BAUD = 115200
FAST = EmulatorConfig(t_proc_s=0.001, t_proc_meas_s=0.002, t_fa_s=0.02, t_search_min_s=0.02,
                      t_search_per_rad_s=0.02, t_inc_s=0.02, t_single_s=0.03, t_edm_s=0.05,
                      t_pred_s=0.15, t_stale_s=0.5)


@pytest.fixture
def emu_port(request):
    made = []

    def make(prism_at=None, **cfg):
        emu, path = serve_on_pty("tcrp1201", BAUD, prism_at or static_point(6.0, 2.0, 0.5),
                                 EmulatorConfig(**{**FAST.__dict__, **cfg}))
        made.append(emu)
        return emu, path

    yield make
    for emu in made:
        emu.close()


@pytest.fixture
def port(emu_port):
    emu, path = emu_port()
    ser = serial.Serial(path, BAUD, timeout=0.01)
    yield emu, ser
    ser.close()


def rpc(ser, line, timeout=2.0):
    """Send one request line, return the first reply line (without terminator) or None."""
    ser.write(line.encode() + b"\r\n")
    buf = b""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        buf += ser.read(64)
        if b"\n" in buf:
            return buf.split(b"\n")[0].rstrip(b"\r").decode()
    return None


# ---- every RPC the emulator knows, over the pty -------------------------------------------------------

def test_every_rpc_the_emulator_knows(port):
    emu, ser = port
    expect = [  # (request, return code, number of values)
        ("%R1Q,0,1:", 0, 0), ("%R1Q,108,2:", 0, 1), ("%R1Q,107,3:6", 0, 0),
        ("%R1Q,110,4:", 0, 3), ("%R1Q,111,5:1", 5, 0), ("%R1Q,5003,6:", 0, 1),
        ("%R1Q,5004,7:", 0, 1), ("%R1Q,5034,8:", 0, 3), ("%R1Q,5035,9:", 0, 2),
        ("%R1Q,5008,10:", 0, 6), ("%R1Q,6021,11:", 0, 1), ("%R1Q,18006,12:", 0, 1),
        ("%R1Q,18008,13:", 0, 1), ("%R1Q,2006,14:1", 0, 0), ("%R1Q,2021,15:", 0, 1),
        ("%R1Q,2009,16:", 0, 4), ("%R1Q,2010,17:1.0,2.0,0.5,1.5", 0, 0),
        ("%R1Q,2113,18:0.5", 0, 0), ("%R1Q,2012,19:0.2", 0, 0), ("%R1Q,2011,20:", 0, 1),
        ("%R1Q,2024,21:0.01", 0, 0), ("%R1Q,2023,22:", 0, 1), ("%R1Q,17008,23:3", 0, 0),
        ("%R1Q,17009,24:", 0, 1), ("%R1Q,2020,25:9", 0, 0), ("%R1Q,18005,26:1", 0, 0),
        ("%R1Q,18007,27:1", 0, 0), ("%R1Q,9029,28:0.2,0.2,0", 0, 0),
        ("%R1Q,9037,29:0.05,0.05,0", 0, 0), ("%R1Q,9013,30:", 0, 0),
        ("%R1Q,2008,31:1,1", 0, 0), ("%R1Q,2107,32:1", 0, 2), ("%R1Q,2082,33:500,1", None, 8),
        ("%R1Q,2108,34:100,1", None, 3), ("%R1Q,2167,35:100,1", None, 8),
        ("%R1Q,11004,36:", 0, 0), ("%R1Q,2008,37:0,1", 0, 0), ("%R1Q,2008,38:3,1", 0, 0),
    ]
    for line, code, nvalues in expect:
        r = parse_reply(rpc(ser, line))
        assert r is not None, line
        assert r.trid == int(line.split(",")[2].split(":")[0]), line
        if code is not None:
            assert r.return_code == code, (line, r)
        else:
            assert r.return_code in (0, 1284), (line, r)
        assert len(r.values) == nvalues, (line, r)
    assert emu.counters["beeps"] == 1
    # station state came from the RPCs and is read back
    r = parse_reply(rpc(ser, "%R1Q,2009,40:"))
    assert [decode_double(v) for v in r.values] == [1.0, 2.0, 0.5, 1.5]
    assert decode_string(parse_reply(rpc(ser, "%R1Q,5004,41:")).values[0]) == "TCRP1201 R300"


def test_conformance_vectors_over_the_pty(port):
    emu, ser = port
    assert rpc(ser, "%R1Q,0,1:") == "%R1P,0,1:0"
    assert rpc(ser, "%R1Q,5004,2:") == '%R1P,0,2:0,"TCRP1201 R300"'
    assert rpc(ser, "%R1Q,18007,3:1") == "%R1P,0,3:0"
    assert rpc(ser, "%R1Q,9013,5:") == "%R1P,0,5:517"  # no FineAdjust yet
    for line in ("%R1Q,2020,6:9", "%R1Q,9037,7:0.05,0.05,0", "%R1Q,9013,8:", "%R1Q,2008,9:1,1"):
        assert parse_reply(rpc(ser, line)).return_code == 0, line
    assert parse_reply(rpc(ser, "%R1Q,2082,10:500,1")).return_code == 0  # waits for the first distance
    assert rpc(ser, "%R1Q,2010,4:0.0,0.0,0.0,1.5") == "%R1P,0,4:1293"


def test_measurements_match_truth_and_rc_rules(port):
    emu, ser = port
    for line in ("%R1Q,2010,1:0.0,0.0,0.0,0.0", "%R1Q,2020,2:9", "%R1Q,18007,3:1",
                 "%R1Q,9037,4:0.05,0.05,0", "%R1Q,9013,5:"):
        assert parse_reply(rpc(ser, line)).return_code == 0
    r = parse_reply(rpc(ser, "%R1Q,2082,6:100,1"))
    assert r.return_code == 1285  # locked, EDM not started: angles only
    emu.t_edm_s = 0.3  # slow EDM, so the next poll surely falls inside the same epoch
    assert parse_reply(rpc(ser, "%R1Q,2008,7:1,1")).return_code == 0
    r = parse_reply(rpc(ser, "%R1Q,2082,8:1000,1"))  # waits for the first distance
    assert r.return_code == 0  # static prism: no 1284
    e, n, h = (decode_double(v) for v in r.values[:3])
    assert math.dist((e, n, h), (6.0, 2.0, 0.5)) < 0.02
    t1 = decode_long(r.values[3])
    r2 = parse_reply(rpc(ser, "%R1Q,2082,9:100,1"))
    assert decode_long(r2.values[3]) == t1  # polled faster than T_edm: same CoordTime
    assert decode_long(r2.values[7]) >= decode_long(r.values[7])
    full = parse_reply(rpc(ser, "%R1Q,2167,10:100,1"))
    assert decode_double(full.values[6]) == pytest.approx(math.dist((0, 0, 0), (6.0, 2.0, 0.5)),
                                                          abs=0.02)
    emu.faults.occluded = True
    assert wait_until(lambda: parse_reply(rpc(ser, "%R1Q,6021,11:")).values == ("0",))
    r = parse_reply(rpc(ser, "%R1Q,2082,12:100,1"))
    assert r.return_code == 1285 and len(r.values) == 8  # stale values still sent
    assert decode_double(parse_reply(rpc(ser, "%R1Q,2167,13:100,1")).values[6]) == 0.0
    assert parse_reply(rpc(ser, "%R1Q,2008,14:3,1")).return_code == 0
    assert parse_reply(rpc(ser, "%R1Q,2082,15:0,1")).return_code == 1292  # cleared, not locked


def test_malformed_unknown_abort_and_queue(port):
    emu, ser = port
    assert rpc(ser, "%R1Q,abc") == "%R1P,3080,0:0"
    assert rpc(ser, "%R1Q,31337,4:") == "%R1P,0,4:3081"
    # abort a long FineAdjust
    emu.config = emu.config.__class__(**{**emu.config.__dict__, "t_fa_s": 5.0})
    ser.write(b"%R1Q,9037,5:0.05,0.05,0\r\n")
    assert wait_until(lambda: emu.counters["fine_adjusts"] == 1)  # abortable from here on
    t0 = time.monotonic()
    assert rpc(ser, "c") == "%R1P,0,5:8"
    assert time.monotonic() - t0 < 1.0
    # 12 requests at once: one runs, 8 wait, the rest are lost
    before = emu.counters["replies"]
    ser.write(b"".join(build_request(0, 100 + k) for k in range(12)))
    assert wait_until(lambda: emu.counters["replies"] - before + emu.counters["queue_overflow"] == 12)
    replies = emu.counters["replies"] - before
    assert replies in (8, 9)  # 8 queued (+1 already running if the bytes came in two chunks)
    got = ser.read(4096)  # every reply was written before the counter moved
    while got.count(b"\n") < replies:
        more = ser.read(4096)
        assert more, got
        got += more
    assert got.count(b"\n") == replies and ser.read(256) == b""


def test_wire_time_is_simulated(emu_port):
    emu, path = emu_port()
    emu.baud = 9600
    with serial.Serial(path, BAUD, timeout=0.01) as ser:
        t0 = time.monotonic()
        reply = rpc(ser, "%R1Q,5004,1:")
        dt = time.monotonic() - t0
    wire = 10 * (len("%R1Q,5004,1:\r\n") + len(reply) + 2) / 9600
    assert dt >= wire + emu.config.t_proc_s - 0.002


def test_emulator_on_a_socketpair():
    import socket

    a, b = socket.socketpair()
    emu = serve_on_socket(b, config=FAST)
    try:
        a.sendall(b"%R1Q,0,1:\r\n")
        a.settimeout(2.0)
        assert a.recv(64) == b"%R1P,0,1:0\r\n"
    finally:
        emu.close()
        a.close()


# ---- the driver against the emulator -------------------------------------------------------------

def fast_setup(**kw):
    base = dict(station=(0.0, 0.0, 0.0, 0.0), timeout_scale=0.2, lost_lock_after_s=0.3,
                lock_status_every_s=0.2, silent_error_s=1.0, acquire_timeout_s=5.0,
                lock_wait_s=0.5, failures_before_search=2)
    base.update(kw)
    return GeoComSetup(**base)


@pytest.fixture
def tracked(emu_port):
    drivers = []

    def make(prism_at=None, setup=None, raw_log_path=None, **cfg):
        emu, path = emu_port(prism_at, **cfg)
        drv = GeoComTotalStation(path, BAUD, setup or fast_setup(), raw_log_path=raw_log_path)
        drivers.append(drv)
        return emu, drv

    yield make
    for d in drivers:
        d.stop()


def collect(drv, done, timeout_s=5.0):
    return collect_until(lambda: drv.poll(time.monotonic()), done, timeout_s)


def positions_arrive(drv, timeout=3.0):
    return wait_until(lambda: bool(drv.poll(time.monotonic())), timeout)


def test_driver_tracks_a_circle_with_dedupe_and_mapped_epochs(tracked, tmp_path):
    path_fn = circle_path(6.0, 0.0, 2.0, 0.5, 0.0)
    raw = tmp_path / "raw.tsv"
    emu, drv = tracked(path_fn, raw_log_path=str(raw))
    ident = drv.identity()
    assert ident["name"] == "TCRP1201 R300" and ident["port"] == drv.port
    drv.start(time.monotonic())
    assert drv.lock_state() == LockState.LOCKED
    ms = collect(drv, lambda ms: len(ms) >= 15)
    assert len(ms) >= 15
    times = [m.instrument_time_ms for m in ms]
    assert len(set(times)) == len(times) and times == sorted(times)  # one row per new epoch
    assert drv.stats.duplicates > 0  # polled faster than T_edm = 50 ms
    for m in ms[3:]:  # after a few replies the min-delay envelope is tight
        t_true = emu.clock_time(emu.time_of_systime(int(m.instrument_time_ms)))
        assert abs(m.t_meas_s - t_true) < 0.01  # mapped instrument epoch
    for m in ms:
        # never after its arrival; equal when the reply carrying it had the smallest delay seen
        # (the envelope passes through it) and the coordinate's epoch is the reply's own
        assert m.t_meas_s <= m.t_arrival_s
        e, n, h = path_fn(emu.time_of_systime(int(m.instrument_time_ms)))
        assert math.hypot(m.e_m - e, m.n_m - n) < 0.05  # noise + 30 ms angle-distance latency
    drv.stop()
    assert emu.lock_user is False and emu.edm_mode == 2 and emu.last is None  # shutdown sequence
    assert any(r.direction == "TX" and r.line.startswith("%R1Q,2082,") for r in read_raw_log(raw))


def test_time_mapping_across_the_32_bit_wrap(tracked):
    emu, drv = tracked(circle_path(6.0, 0.0, 2.0, 0.5), systime_start_ms=(1 << 31) - 700)
    drv.start(time.monotonic())
    wrap = 1 << 31
    ms = collect(drv, lambda ms: sum(m.instrument_time_ms > wrap for m in ms) >= 8, 4.0)
    t = [m.instrument_time_ms for m in ms]
    assert min(t) < wrap < max(t)  # the instrument clock wrapped to negative SYSTIME in the run
    assert t == sorted(t)  # unwrapped, continuous
    for m in ms[3:]:  # the causal fit needs a few replies before its envelope is tight
        t_true = emu.clock_time(emu.time_of_systime(int(m.instrument_time_ms) & 0xFFFFFFFF))
        assert abs(m.t_meas_s - t_true) < 0.01


def test_lock_loss_and_recovery(tracked):
    emu, drv = tracked(static_point(5.0, 3.0, 0.0))
    drv.start(time.monotonic())
    assert positions_arrive(drv)
    emu.faults.occluded = True
    assert wait_until(lambda: emu.status == 0 and drv.lock_state() == LockState.LOST, 3.0)
    assert wait_until(lambda: emu.counters["beeps"] >= 1)
    drv.poll(time.monotonic())  # epochs measured before the occlusion
    sent = drv.stats.requests
    assert wait_until(lambda: drv.stats.requests >= sent + 4)  # re-acquisition attempts
    assert drv.poll(time.monotonic()) == []  # nothing while the lock is lost
    emu.faults.occluded = False
    assert wait_until(lambda: drv.lock_state() == LockState.LOCKED, 5.0)
    assert positions_arrive(drv)
    kinds = [k for _, k, _ in drv.pop_events()]
    assert "lock_lost" in kinds and "lock_recovered" in kinds
    assert drv.stats.lock_losses >= 1 and drv.stats.recoveries >= 1


def test_recovery_needs_search_when_prism_moved_away(tracked):
    pos = {"e": 5.0, "n": 0.0}
    emu, drv = tracked(lambda t: (pos["e"], pos["n"], 0.0))
    drv.start(time.monotonic())
    assert positions_arrive(drv)
    pos["n"] = 0.6  # jumps 0.12 rad sideways: out of the FOV and the FineAdjust window
    assert wait_until(lambda: drv.lock_state() == LockState.LOST, 3.0)
    assert wait_until(lambda: drv.lock_state() == LockState.LOCKED, 6.0)
    assert any(k == "lock_recovered" for _, k, _ in drv.pop_events())
    assert any(line.startswith("%R1Q,9029") for _, d, line in emu.history if d == "RX")


def test_stray_late_garbage_and_split_replies_through_the_driver(emu_port):
    emu, path = emu_port()
    ser = serial.Serial(path, BAUD, timeout=0.01)
    drv = GeoComTotalStation(path, BAUD, GeoComSetup(timeout_scale=0.2), transport=ser)
    # the late-reply case: id 1 times out, its reply arrives before id 2's
    emu.faults.delay_s = 0.3
    emu.faults.delay_next = 1
    r1 = drv.exchange(0)
    assert r1.com_return_code == GRC_COM_TIMEDOUT and r1.synthetic
    r2 = drv.exchange(0)
    assert (r2.trid, r2.com_return_code, r2.return_code) == (2, 0, 0)
    assert drv.stats.late_replies == 1
    # a garbage line before the reply
    emu.send_garbage(b"\x00\xfe junk\r\n")
    assert drv.exchange(5003).values == ("123456",)
    assert drv.stats.garbage_lines >= 1
    # a reply cut in half with a pause
    emu.faults.split_next, emu.faults.split_pause_s = 1, 0.05
    assert decode_string(drv.exchange(5004).values[0]) == "TCRP1201 R300"
    # a dropped reply: timeout, then the link works again
    emu.faults.drop_next = 1
    assert drv.exchange(0).com_return_code == GRC_COM_TIMEDOUT
    assert drv.exchange(0).return_code == 0
    # a corrupted TrId: the reply is a stray, the request times out
    emu.faults.corrupt_next, emu.faults.corrupt_where = 1, "trid"
    assert drv.exchange(0).com_return_code == GRC_COM_TIMEDOUT
    assert drv.exchange(0).ok
    ser.close()


def test_instrument_going_silent_raises_after_silent_error_s(tracked):
    emu, drv = tracked(static_point())
    drv.start(time.monotonic())
    assert positions_arrive(drv)
    emu.faults.asleep = True
    t0 = time.monotonic()
    assert wait_until(lambda: drv.lock_state() == LockState.LOST, 2.0)
    exc = raised_within(lambda: drv.poll(time.monotonic()), InstrumentError, 5.0)
    assert exc is not None and f"{drv.port} stopped answering" in str(exc)
    assert time.monotonic() - t0 < 4.0
    drv.stop()


def test_short_silence_recovers_without_error(tracked):
    emu, drv = tracked(static_point())
    drv.start(time.monotonic())
    assert positions_arrive(drv)
    emu.faults.asleep = True
    assert wait_until(lambda: drv.stats.timeouts >= 1, 2.0)
    emu.faults.asleep = False
    assert wait_until(lambda: drv.lock_state() == LockState.LOCKED and drv.poll(0.0), 3.0)
    assert drv.error is None


def test_port_vanishing_gives_a_clear_error_without_thread_traceback(tracked, monkeypatch):
    hooked = []
    monkeypatch.setattr(threading, "excepthook", lambda args: hooked.append(args))
    emu, drv = tracked(static_point())
    drv.start(time.monotonic())
    assert positions_arrive(drv)
    emu.unplug()
    t0 = time.monotonic()
    exc = raised_within(lambda: drv.poll(time.monotonic()), InstrumentError, 3.0)
    assert exc is not None and re.search(rf"port {drv.port} gone.*cable", str(exc))
    assert time.monotonic() - t0 < 1.5
    assert drv.lock_state() == LockState.LOST
    drv.stop()
    drv.stop()
    assert hooked == []


def test_start_fails_cleanly_when_prism_not_found(tracked):
    emu, drv = tracked(static_point(), setup=fast_setup(acquire_timeout_s=0.5),
                       initial_pointing=(4.0, 1.5))  # 2.4 rad off: beyond any search
    with pytest.raises(InstrumentError, match="no lock on the prism"):
        drv.start(time.monotonic())
    drv.stop()
    assert emu.counters["requests"] > 0


def test_cli_track_against_the_emulator(emu_port, tmp_path, capsys):
    from dozer_tui.cli import main

    emu, path = emu_port(circle_path(6.0, 0.0, 2.0, 0.3))
    out = tmp_path / "pos.csv"
    rc = main(["instrument", "track", "--port", path, "--baud", str(BAUD), "--seconds", "0.6",
               "--csv", str(out), "--station", "0,0,0,0"])
    assert rc == 0
    rows = out.read_text().splitlines()
    assert rows[0] == "t_s,e_m,n_m,h_m,rc,instrument_time_ms"
    assert len(rows) > 5
    err = capsys.readouterr().err
    assert "TCRP1201 R300" in err and "Hz new epochs" in err


def test_cli_track_bad_port_is_one_line_error(capsys):
    from dozer_tui.cli import main

    assert main(["instrument", "track", "--port", "/dev/does-not-exist", "--seconds", "0.1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/dev/does-not-exist" in err[0]


def test_scripted_prism_stands_until_the_first_lock():
    from types import SimpleNamespace

    from drivers.prism_paths import hold_until_locked

    emu = SimpleNamespace(status=0)
    path = circle_path()
    prism_at = hold_until_locked(emu, path)
    assert prism_at(5.0) == path(0.0) == prism_at(9.0)  # unlocked: the dozer waits
    emu.status = 1
    assert prism_at(10.0) == path(0.0)  # locked now: the motion starts here
    assert prism_at(12.0) == pytest.approx(path(2.0))
    emu.status = 0  # a later lock loss does not reset the motion
    assert prism_at(13.0) == pytest.approx(path(3.0))
