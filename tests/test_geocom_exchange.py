"""Byte-exact exchanges of the GeoCOM driver against a scripted fake transport (exchange rules,
the tracking sequence, the clock map).

The fake fails on any byte the driver writes that the script does not expect, and the test fails
if scripted requests or reply bytes are left over at the end.
"""

import time

import pytest
from scripted_port import ScriptedPort

from core.interfaces import InstrumentError, LockState, PositionSource
from drivers.geocom import GRC_COM_TIMEDOUT, GeoComSetup, GeoComTotalStation
from drivers.serial_lines import read_raw_log


def Q(text):
    return text.encode() + b"\r\n"


IDENTIFY = [
    (b"\n", b""),
    (Q("%R1Q,0,1:"), Q("%R1P,0,1:0")),
    (Q("%R1Q,110,2:"), Q("%R1P,0,2:0,1,50,0")),
    (Q("%R1Q,5004,3:"), Q('%R1P,0,3:0,"TCRP1201 R300"')),
    (Q("%R1Q,5003,4:"), Q("%R1P,0,4:0,123456")),
    (Q("%R1Q,5034,5:"), Q("%R1P,0,5:0,8,50,0")),
    (Q("%R1Q,107,6:6"), Q("%R1P,0,6:0")),
]

SETUP = GeoComSetup(station=(100.0, 200.0, 10.5, 1.55), orientation_rad=0.7853981633974483,
                    prism_type=3, reflector_height_m=1.3, edm_mode=9, lost_lock_after_s=30.0,
                    lock_status_every_s=60.0, timeout_scale=0.1, silent_error_s=30.0)

CONFIGURE = [
    (Q("%R1Q,2008,7:3,1"), Q("%R1P,0,7:0")),
    (Q("%R1Q,2010,8:100.0,200.0,10.5,1.55"), Q("%R1P,0,8:0")),
    (Q("%R1Q,2113,9:0.7853981633974483"), Q("%R1P,0,9:0")),
    (Q("%R1Q,17008,10:3"), Q("%R1P,0,10:0")),
    (Q("%R1Q,2012,11:1.3"), Q("%R1P,0,11:0")),
    (Q("%R1Q,2020,12:9"), Q("%R1P,0,12:0")),
    (Q("%R1Q,18005,13:1"), Q("%R1P,0,13:0")),
    (Q("%R1Q,18007,14:1"), Q("%R1P,0,14:0")),
]

ACQUIRE = [
    (Q("%R1Q,9037,15:0.05,0.05,0"), Q("%R1P,0,15:0")),
    (Q("%R1Q,9013,16:"), Q("%R1P,0,16:0")),
    (Q("%R1Q,2008,17:1,1"), Q("%R1P,0,17:0")),
    (Q("%R1Q,6021,18:"), Q("%R1P,0,18:0,2")),
    (Q("%R1Q,6021,19:"), Q("%R1P,0,19:0,1")),
]


def coord(trid, rc, e, coord_time, cont_time):
    return Q(f"%R1P,0,{trid}:{rc},{e},200.5,9.25,{coord_time},{e},200.5,9.25,{cont_time}")


def shutdown(first):
    return [
        (Q(f"%R1Q,18007,{first}:0"), Q(f"%R1P,0,{first}:0")),
        (Q(f"%R1Q,2020,{first + 1}:2"), Q(f"%R1P,0,{first + 1}:0")),
        (Q(f"%R1Q,2008,{first + 2}:3,1"), Q(f"%R1P,0,{first + 2}:0")),
    ]


def test_full_sequence_open_setup_acquire_poll_shutdown_byte_exact():
    holder = {}
    clock = {"t": 1.0}

    def poll(trid, rc, e, coord_time, cont_time, stop=False):
        rx = coord(trid, rc, e, coord_time, cont_time)

        def hook():  # host receive time = instrument epoch + 5 s + this reply's wire time
            clock["t"] = cont_time / 1000.0 + 5.0 + 10 * len(rx) / 19200
            if stop:
                holder["drv"]._stop_req.set()

        return (Q(f"%R1Q,2082,{trid}:100,1"), rx, hook)

    polls = [
        poll(20, 1284, 100.25, 95182, 95230),
        poll(21, 1284, 100.25, 95182, 95280),  # same CoordTime: deduped
        poll(22, 0, 100.5, 95332, 95340),
        poll(23, 1285, 100.75, 95332, 95400),  # angles only: not a position
        (Q("%R1Q,6021,24:"), Q("%R1P,0,24:0,1")),  # status read on ANGLES_ONLY
        poll(25, 1284, 101.0, 95482, 95490, stop=True),
    ]
    fake = ScriptedPort(IDENTIFY + CONFIGURE + ACQUIRE + polls + shutdown(26))
    drv = GeoComTotalStation("fake0", 19200, SETUP, transport=fake, clock=lambda: clock["t"])
    holder["drv"] = drv
    assert isinstance(drv, PositionSource)
    ident = drv.identity()
    assert ident == {"kind": "geocom", "name": "TCRP1201 R300", "serial": "123456",
                     "firmware": "8.50.0", "port": "fake0", "geocom_version": "1.50.0",
                     "baud": 19200}
    drv.start(0.0)
    assert drv._done.wait(3.0)
    ms = drv.poll(0.0)
    drv.stop()
    drv.stop()  # twice is fine
    fake.assert_done()
    assert fake.closed
    assert [m.e_m for m in ms] == [100.25, 100.5, 101.0]  # deduped, 1285 not used
    assert [m.instrument_time_ms for m in ms] == [95182, 95332, 95482]
    assert [m.rc for m in ms] == [1284, 0, 1284]
    for m in ms:
        assert (m.n_m, m.h_m) == (200.5, 9.25)
    # mapped epoch = CoordTime + the 5 s offset; arrival = start-of-reply estimate
    assert [m.t_meas_s for m in ms] == pytest.approx([100.182, 100.332, 100.482], abs=1e-9)
    assert [m.t_arrival_s for m in ms] == pytest.approx([100.230, 100.340, 100.490], abs=1e-9)
    st = drv.stats_dict()
    assert st["duplicates"] == 1 and st["measurements"] == 3 and st["coord_replies"] == 5


def test_minimal_setup_uses_prism_correction_and_skips_station():
    setup = GeoComSetup(station=None, orientation_rad=None, prism_corr_m=0.0175, edm_mode=7,
                        search_at_start=True, search_window_rad=0.25, timeout_scale=0.1)
    script = IDENTIFY + [
        (Q("%R1Q,2008,7:3,1"), Q("%R1P,0,7:0")),
        (Q("%R1Q,2024,8:0.0175"), Q("%R1P,0,8:0")),
        (Q("%R1Q,2020,9:7"), Q("%R1P,0,9:0")),
        (Q("%R1Q,18005,10:1"), Q("%R1P,0,10:0")),
        (Q("%R1Q,18007,11:1"), Q("%R1P,0,11:0")),
        (Q("%R1Q,9029,12:0.25,0.25,0"), Q("%R1P,0,12:0")),
        (Q("%R1Q,9037,13:0.05,0.05,0"), Q("%R1P,0,13:0")),
        (Q("%R1Q,9013,14:"), Q("%R1P,0,14:0")),
        (Q("%R1Q,2008,15:1,1"), Q("%R1P,0,15:0")),
    ]
    holder = {}
    script.append((Q("%R1Q,6021,16:"), Q("%R1P,0,16:0,1"), lambda: holder["d"]._stop_req.set()))
    fake = ScriptedPort(script + shutdown(17))
    drv = GeoComTotalStation("fake1", 19200, setup, transport=fake)
    holder["d"] = drv
    drv.open()
    drv._start_req.set()
    assert drv._done.wait(3.0)
    drv.stop()
    fake.assert_done()


def test_setup_error_is_reported_with_port_and_return_code_name():
    script = IDENTIFY + [(Q("%R1Q,2008,7:3,1"), Q("%R1P,0,7:0")),
                         (Q("%R1Q,2010,8:100.0,200.0,10.5,1.55"), Q("%R1P,0,8:1293"))]
    fake = ScriptedPort(script)
    drv = GeoComTotalStation("fake2", 19200, SETUP, transport=fake)
    with pytest.raises(InstrumentError, match=r"fake2: TMC_SetStation failed: GRC_TMC_BUSY \(1293\)"):
        drv.start(0.0)
    drv.stop()
    fake.assert_done()
    assert drv.lock_state() == LockState.LOST


def test_licence_missing_is_a_clear_error():
    script = IDENTIFY + CONFIGURE + [(Q("%R1Q,9037,15:0.05,0.05,0"), Q("%R1P,0,15:27"))]
    fake = ScriptedPort(script)
    drv = GeoComTotalStation("fake3", 19200, SETUP, transport=fake)
    with pytest.raises(InstrumentError, match="robotics licence"):
        drv.start(0.0)
    fake.assert_done()


# ---- exchange rules on a bare transport (no I/O thread) ----------------------------------------

def _bare(script, **kw):
    fake = ScriptedPort(script)
    drv = GeoComTotalStation("fake", 19200, GeoComSetup(timeout_scale=0.05, **kw), transport=fake)
    return fake, drv


def test_late_reply_with_old_trid_is_discarded():
    fake, drv = _bare([
        (Q("%R1Q,0,1:"), b""),  # times out
        (Q("%R1Q,0,2:"), Q("%R1P,0,1:0") + Q("%R1P,0,2:0")),  # late id 1 first, then id 2
    ])
    r1 = drv.exchange(0)
    assert (r1.com_return_code, r1.synthetic, r1.trid) == (GRC_COM_TIMEDOUT, True, 1)
    r2 = drv.exchange(0)
    assert (r2.com_return_code, r2.return_code, r2.trid, r2.synthetic) == (0, 0, 2, False)
    assert drv.stats.late_replies == 1 and drv.stats.timeouts == 1
    drv.stop()
    fake.assert_done()


def test_garbage_lines_and_prefix_noise_are_discarded():
    fake, drv = _bare([
        (Q("%R1Q,5003,1:"), b"\x00\xff\r\n" + Q("hello") + b"\x11\x13%R1P,0,1:0,42\r\n"),
    ])
    r = drv.exchange(5003)
    assert r.values == ("42",)
    assert drv.stats.garbage_lines == 3
    drv.stop()
    fake.assert_done()


def test_reply_time_is_corrected_by_wire_time():
    fake, drv = _bare([(Q("%R1Q,0,1:"), Q("%R1P,0,1:0"))])
    r = drv.exchange(0)
    assert r.t_rx_s - r.t_rx_corr_s == pytest.approx(10 * 12 / 19200)
    drv.stop()
    fake.assert_done()


def test_trid_wraps_from_32767_to_1():
    fake, drv = _bare([(Q("%R1Q,0,32767:"), Q("%R1P,0,32767:0")), (Q("%R1Q,0,1:"), Q("%R1P,0,1:0"))])
    drv._trid = 32766
    assert drv.exchange(0).trid == 32767
    assert drv.exchange(0).trid == 1
    drv.stop()
    fake.assert_done()


def test_per_rpc_timeout_override_and_scale():
    fake, drv = _bare([(Q("%R1Q,9037,1:0.1,0.1,0"), b"")], timeouts_s={9037: 2.0})
    t0 = time.monotonic()
    r = drv.exchange(9037, (0.1, 0.1, 0))
    dt = time.monotonic() - t0
    assert r.com_return_code == GRC_COM_TIMEDOUT
    assert 0.09 <= dt < 0.5  # 2.0 s * 0.05
    drv.stop()
    fake.assert_done()


def test_raw_log_records_tx_rx_and_discards(tmp_path):
    path = tmp_path / "raw.tsv"
    fake = ScriptedPort([(Q("%R1Q,0,1:"), Q("%R1P,0,9:0") + Q("%R1P,0,1:0"))])
    drv = GeoComTotalStation("fake", 19200, transport=fake, raw_log_path=str(path))
    drv._open_port()
    drv.exchange(0)
    drv._close_port()
    assert path.read_text().splitlines()[0] == "# t_s\tdir\tline\tnote"
    rows = read_raw_log(path)
    assert [(r.direction, r.line) for r in rows] == [
        ("TX", "%R1Q,0,1:"), ("RX", "%R1P,0,9:0"), ("RX", "%R1P,0,1:0")]
    assert rows[1].note == "discarded: TrId 9 != 1" and rows[2].note == ""
    assert all(r.t_s > 0 for r in rows) and rows[0].t_s <= rows[1].t_s <= rows[2].t_s


def test_instrument_that_never_answers_open_fails_with_port_and_hint():
    fake = ScriptedPort([(b"\n", b""), (Q("%R1Q,0,1:"), b""), (Q("%R1Q,0,2:"), b""),
                          (Q("%R1Q,0,3:"), b"")])
    drv = GeoComTotalStation("/dev/ttyUSB9", 19200, GeoComSetup(timeout_scale=0.05), transport=fake)
    with pytest.raises(InstrumentError, match=r"/dev/ttyUSB9.*GeoCOM mode"):
        drv.identity()
    drv.stop()
    fake.assert_done()
