"""GeoCOM codec as pure functions, conformance vectors, and the clock mapping."""

import math
import subprocess
import sys

import pytest

from drivers.geocom import (
    InstrumentClockMap,
    Result,
    build_request,
    classify,
    decode_bool,
    decode_byte,
    decode_double,
    decode_long,
    decode_string,
    default_timeout_s,
    encode_param,
    format_double,
    format_reply,
    parse_reply,
    parse_request,
    return_code_name,
    split_values,
    wrap_delta_ms,
)
from drivers.geocom_emulator import EmulatorConfig, GeoComEmulator, static_point

# ---- requests ---------------------------------------------------------------------------------

def test_build_request_frames():
    assert build_request(0, 1) == b"%R1Q,0,1:\r\n"
    assert build_request(2082, 3, (100, 1)) == b"%R1Q,2082,3:100,1\r\n"
    assert build_request(18007, 9, (True,)) == b"%R1Q,18007,9:1\r\n"
    assert build_request(18007, 9, (False,)) == b"%R1Q,18007,9:0\r\n"


def test_doubles_keep_full_precision_never_fixed_decimals():
    assert encode_param(0.1) == "0.1"
    assert encode_param(1.0) == "1.0"
    assert encode_param(1234567.123456789) == "1234567.123456789"
    assert encode_param(1e-7) == "1e-07"
    x = 0.3141592653589793
    assert float(encode_param(x)) == x  # round trip: repr
    assert build_request(2010, 4, (0.0, 0.0, 0.0, 1.5)) == b"%R1Q,2010,4:0.0,0.0,0.0,1.5\r\n"
    with pytest.raises(ValueError):
        encode_param(math.nan)


def test_parse_request_ignores_leading_lf_and_missing_trid():
    r = parse_request(b"\n%R1Q,2108:1000,1\r\n")
    assert (r.rpc, r.trid, r.params) == (2108, None, ("1000", "1"))
    r = parse_request("%R1Q,5008:")
    assert (r.rpc, r.trid, r.params) == (5008, None, ())
    assert parse_request("%R1Q,0,11,12345:").trid == 11  # optional CRC field
    assert parse_request("hello") is None
    assert parse_request("%R1Q,x:") is None


# ---- replies ----------------------------------------------------------------------------------

def test_reply_regex_groups_and_trid_default():
    r = parse_reply("%R1P,0,1:0\r\n")
    assert (r.com_return_code, r.trid, r.return_code, r.values) == (0, 1, 0, ())
    r = parse_reply(b"%R1P,0:5")
    assert (r.com_return_code, r.trid, r.return_code) == (0, 0, 5)
    r = parse_reply("%R1P,0,7,4711:0,1")  # CRC ignored
    assert (r.trid, r.values) == (7, ("1",))
    r = parse_reply("%R1P,0,-32768:0")  # overflowed id echoed by some instruments
    assert r.trid == -32768
    for bad in ("", "%R1Q,0,1:", "R1P,0,1:0", "%R1P,0,1", "%R1P,a,1:0", "\x00\xff"):
        assert parse_reply(bad) is None


def test_vector_name():
    r = parse_reply('%R1P,0,2:0,"TCRP1201 R300"')
    assert (r.trid, r.return_code) == (2, 0)
    assert decode_string(r.values[0]) == "TCRP1201 R300"


def test_vector_emulator_get_coordinate():
    r = parse_reply("%R1P,0,3:1284,4.1711013987870,-3.298025825649888,-0.294882080940466,95182,"
                    "4.171097966262274,-3.298030166851005,-0.294924192611223,95230")
    assert (r.trid, r.return_code) == (3, 1284)
    assert classify(r.com_return_code, r.return_code) is Result.VALID
    e, n, h = (decode_double(v) for v in r.values[:3])
    assert (e, n, h) == (4.171101398787, -3.298025825649888, -0.294882080940466)
    assert decode_long(r.values[3]) == 95182 and decode_long(r.values[7]) == 95230


def test_vector_real_tca1100_without_trid():
    r = parse_reply("%R1P,0,0:1285,4.171101398787006,-3.298025825649888,-0.294882080940466,95182,"
                    "4.171097966262274,-3.298030166851005,-0.294924192611223,98360")
    assert (r.trid, r.return_code, len(r.values)) == (0, 1285, 8)
    assert classify(r.com_return_code, r.return_code) is Result.ANGLES_ONLY


def test_vector_simple_mea_from_manual():
    assert parse_request("%R1Q,2108:1000,1").params == ("1000", "1")
    r = parse_reply("%R1P,0,0:0,0.9973260431694,1.613443448007,1.3581")
    assert [decode_double(v) for v in r.values] == [0.9973260431694, 1.613443448007, 1.3581]


def test_vector_date_time_bytes():
    r = parse_reply("%R1P,0,0:0,1996,'07','19','10','13','2f'")
    assert decode_long(r.values[0]) == 1996
    assert [decode_byte(v) for v in r.values[1:]] == [0x07, 0x19, 0x10, 0x13, 0x2F]


def test_split_values_respects_quotes():
    assert split_values('0,"a,b",\'0A\',2') == ("0", '"a,b"', "'0A'", "2")
    assert split_values('"x\\x22,y"') == ('"x\\x22,y"',)
    assert split_values("") == ()


def test_value_decoders():
    assert decode_long("0x1F") == 31 and decode_long("-12") == -12 and decode_long(" 7 ") == 7
    assert decode_double("1.0e4") == 1e4 and decode_double("-0.1e-07") == -1e-8
    assert decode_double("1") == 1.0
    assert decode_bool("1") is True and decode_bool("0") is False
    with pytest.raises(ValueError):
        decode_bool("2")
    assert decode_byte("'ff'") == 255
    with pytest.raises(ValueError):
        decode_byte("ff")
    assert decode_string('"TS30 0.5\\x22 R1000"') == 'TS30 0.5" R1000'
    assert decode_string('"tab\\x09end"') == "tab\tend"
    with pytest.raises(ValueError):
        decode_string("abc")


def test_string_encoding_round_trip():
    name = 'TS30 0.5" R1000'
    wire = encode_param(name)
    assert '"' not in wire[1:-1]
    assert decode_string(wire) == name


@pytest.mark.parametrize("com_return_code,return_code,expected", [
    (0, 0, Result.VALID), (0, 1283, Result.VALID), (0, 1284, Result.VALID),
    (0, 1285, Result.ANGLES_ONLY), (0, 1288, Result.ANGLES_ONLY), (0, 1289, Result.ANGLES_ONLY),
    (0, 1292, Result.NO_TARGET), (0, 517, Result.NO_TARGET), (0, 524, Result.NO_TARGET),
    (0, 8709, Result.NO_TARGET), (0, 8710, Result.NO_TARGET), (0, 8716, Result.NO_TARGET),
    (0, 1293, Result.RETRY), (0, 13, Result.RETRY),
    (0, 1290, Result.FAIL), (0, 3081, Result.FAIL), (3077, 0, Result.FAIL), (3080, 0, Result.FAIL),
])
def test_classification(com_return_code, return_code, expected):
    assert classify(com_return_code, return_code) is expected


def test_return_code_names():
    assert return_code_name(1285) == "GRC_TMC_ANGLE_OK (1285)"
    assert return_code_name(3077) == "GRC_COM_TIMEDOUT (3077)"
    assert return_code_name(8710) == "GRC_AUT_NO_TARGET (8710)"
    assert return_code_name(517) == "GRC_ATA_NO_TARGETS (517)"
    assert return_code_name(30) == "return code 30"


def test_default_timeouts_follow_7_3():
    assert default_timeout_s(0) == 1.0
    assert default_timeout_s(2082, (100, 1)) == pytest.approx(1.1)
    assert default_timeout_s(2167, (1000, 1)) == pytest.approx(2.0)
    assert default_timeout_s(9037) == 7.0
    assert default_timeout_s(9029) == 30.0
    assert default_timeout_s(9013) == 3.0


# ---- emulator-side formatting -------------------------------------------------------------------

def test_format_double_precision_rule():
    assert format_double(1.99975, 3) == "2.0"
    assert format_double(1.5, 15) == "1.5"
    assert format_double(2.0, 6) == "2.0"
    assert format_double(0.123456789, 6) == "0.123457"
    assert format_double(-3.0, 0) == "-3.0"
    assert format_double(-0.0000001, 6) == "0.0"
    assert format_reply(0, 5, 0, (1.25, 7, "x"), precision=6) == b'%R1P,0,5:0,1.25,7,"x"\r\n'
    assert format_reply(0, None, 5) == b"%R1P,0,0:5\r\n"


# ---- emulator answers to the conformance requests ------------------------------------------------

def _emu(**kw):
    return GeoComEmulator("tcrp1201", 115200, static_point(6.0, 0.0, 0.0),
                          EmulatorConfig(t_fa_s=0.0, **kw))


def test_emulator_conformance_answers():
    emu = _emu()
    assert emu.answer(b"%R1Q,0,1:\r\n") == b"%R1P,0,1:0\r\n"
    assert emu.answer(b"%R1Q,5004,2:\r\n") == b'%R1P,0,2:0,"TCRP1201 R300"\r\n'
    assert emu.answer(b"%R1Q,9013,5:\r\n") == b"%R1P,0,5:8714\r\n"  # lock mode off
    assert emu.answer(b"%R1Q,18007,6:1\r\n") == b"%R1P,0,6:0\r\n"
    assert emu.answer(b"%R1Q,9013,5:\r\n") == b"%R1P,0,5:517\r\n"  # no FineAdjust yet


def test_emulator_set_station_with_real_distance_and_after_clear():
    emu = _emu()
    for line in (b"%R1Q,2020,1:9", b"%R1Q,18007,2:1", b"%R1Q,9037,3:0.05,0.05,0", b"%R1Q,9013,4:",
                 b"%R1Q,2008,5:1,1"):
        assert parse_reply(emu.answer(line)).return_code == 0, line
    emu._record_epoch(emu.now())  # a distance exists
    assert emu.answer(b"%R1Q,2010,4:0.0,0.0,0.0,1.5") == b"%R1P,0,4:1293\r\n"
    assert emu.answer(b"%R1Q,2008,6:3,1") == b"%R1P,0,6:0\r\n"
    assert emu.answer(b"%R1Q,2010,7:0.0,0.0,0.0,1.5") == b"%R1P,0,7:0\r\n"


def test_emulator_conventions_for_bad_requests():
    emu = _emu()
    assert emu.answer(b"%R1Q,4242,9:") == b"%R1P,0,9:3081\r\n"
    assert emu.answer(b"garbage") == b"%R1P,3080,0:0\r\n"
    assert emu.answer(b"%R1Q,107,3:16") == b"%R1P,0,3:2\r\n"
    assert emu.answer(b"%R1Q,2020,3:1,2") == b"%R1P,0,3:2\r\n"  # wrong parameter count
    assert emu.answer(b"%R1Q,111,1:1") == b"%R1P,0,1:5\r\n"
    assert emu.answer(b"%R1Q,0:") == b"%R1P,0,0:0\r\n"  # no TrId -> 0


def test_emulator_licence_off():
    emu = _emu(licence=False)
    assert emu.answer(b"%R1Q,9037,1:0.1,0.1,0") == b"%R1P,0,1:27\r\n"
    assert emu.answer(b"%R1Q,0,2:") == b"%R1P,0,2:0\r\n"


def test_emulator_double_precision_applies_to_replies():
    emu = _emu()
    assert emu.answer(b"%R1Q,2024,1:0.0231") == b"%R1P,0,1:0\r\n"
    assert emu.answer(b"%R1Q,107,2:3") == b"%R1P,0,2:0\r\n"
    assert emu.answer(b"%R1Q,2023,3:") == b"%R1P,0,3:0,0.023\r\n"
    assert emu.answer(b"%R1Q,108,4:") == b"%R1P,0,4:0,3\r\n"


# ---- clock mapping --------------------------------------------------------------------------------

def test_wrap_delta():
    assert wrap_delta_ms(5, 2) == 3
    assert wrap_delta_ms(-(1 << 31), (1 << 31) - 1) == 1
    assert wrap_delta_ms((1 << 31) - 1, -(1 << 31)) == -1


def _signed32(ms):
    ms &= 0xFFFFFFFF
    return ms - (1 << 32) if ms >= (1 << 31) else ms


def test_clock_map_offset_drift_and_wrap():
    """host = 100 s + instr*(1 + 50 ppm) + delay, delay >= 5 ms; the envelope recovers the line."""
    import random

    rnd = random.Random(3)
    start_ms = (1 << 31) - 20_000  # wraps after 20 s
    cm = InstrumentClockMap(window=2000)
    drift = 50e-6
    for k in range(1200):  # 60 s at 20 Hz
        t_i = k * 0.05
        raw = _signed32(start_ms + int(t_i * 1000))
        delay = 0.005 + rnd.expovariate(1 / 0.01)
        cm.add(raw, 100.0 + t_i * (1 + drift) + delay)
    for t_i in (55.0, 59.9):
        raw = _signed32(start_ms + int(t_i * 1000))
        assert cm.map(raw) == pytest.approx(100.0 + t_i * (1 + drift) + 0.005, abs=0.0015)
    # an epoch 150 ms before the last reply (a distance epoch) maps 150 ms earlier
    raw_old = _signed32(start_ms + int(59.8 * 1000))
    raw_new = _signed32(start_ms + int(59.95 * 1000))
    assert cm.map(raw_new) - cm.map(raw_old) == pytest.approx(0.15, abs=1e-4)
    assert cm.unwrap(_signed32(start_ms + 30_000)) == start_ms + 30_000


def test_headless_modules_do_not_import_textual():
    code = ("import sys, drivers.geocom, drivers.geocom_emulator, drivers.emulator_link, "
            "dozer_tui.commands.instrument; print('textual' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
