"""The interface box: codec vectors, byte-exact driver exchanges, driver vs emulator over a pty."""

from __future__ import annotations

import os
import threading
import time

import pytest
import serial
from scripted_port import ScriptedPort

from core.config import VoltageConfig, VoltageMap
from core.interfaces import InstrumentError, TrackCommand, TrackCommandSink
from drivers import interface_box
from drivers.interface_box import (
    FLAG_CLAMP_L,
    FLAG_CLAMP_R,
    FLAG_STANDSTILL,
    FLAG_WATCHDOG,
    Ack,
    FrameError,
    IdReply,
    InterfaceBox,
    Nak,
    build_frame,
    checksum,
    parse_frame,
    parse_reply,
    set_frame,
    speed_for_volts,
)
from drivers.interface_box_emulator import InterfaceBoxEmulator, serve_on_pty
from drivers.serial_lines import read_raw_log

LAB = VoltageConfig()
# Over a pty the ACK wait is generous: a loaded test machine can stall a thread for tens of ms.
# The 50 ms default is exercised by the fault tests, which expect it to expire.
PTY_ACK_S = 0.5


from waits import wait_until  # noqa: E402

# -- codec ------------------------------------------------------------------------------------------


def test_checksum_is_xor_of_body():
    assert checksum("ID,1") == "10"
    body = "SET,12,0.860,1.075"
    x = 0
    for b in body.encode():
        x ^= b
    assert checksum(body) == f"{x:02X}" == "60"


def test_build_frame_vectors():
    assert interface_box.id_frame(1) == b"$ID,1*10\r\n"
    assert set_frame(12, 0.86, 1.075) == b"$SET,12,0.860,1.075*60\r\n"
    assert interface_box.stop_frame(14) == b"$STOP,14*31\r\n"
    assert interface_box.wdg_frame(15, 100) == b"$WDG,15,100*61\r\n"
    with pytest.raises(ValueError):
        build_frame("NAK", 1, 2, "a,b")


def test_parse_ack_and_lowercase_checksum():
    ack = parse_reply(parse_frame(b"$ACK,13,2.500,0.000,03*4f\r\n"))
    assert ack == Ack(13, 2.5, 0.0, FLAG_CLAMP_L | FLAG_CLAMP_R)


def test_leading_noise_is_ignored():
    assert parse_frame(b"\x00\xff$ACK,12,0.860,1.075,00*47").name == "ACK"


@pytest.mark.parametrize("line, code", [
    (b"$ACK,12,0.860,1.075,00*48", interface_box.NAK_CHECKSUM),
    (b"$ACK,12,0.860,1.075,00", interface_box.NAK_CHECKSUM),
    (b"ACK,12", interface_box.NAK_SYNTAX),
    (b"$" + b"A" * 90 + b"*00", interface_box.NAK_OVERFLOW),
])
def test_bad_frames_rejected(line, code):
    with pytest.raises(FrameError) as info:
        parse_frame(line)
    assert info.value.code == code


def test_bad_checksum_keeps_seq_for_nak():
    with pytest.raises(FrameError) as info:
        parse_frame(b"$SET,16,0.860,1.075*00")
    assert info.value.seq == 16


def test_parse_nak_and_idr():
    assert parse_reply(parse_frame(build_frame("NAK", 17, 3, "unknown frame FOO"))) == Nak(
        17, 3, "unknown frame FOO")
    assert parse_reply(parse_frame(build_frame("NAK", "", 1, "checksum"))).seq is None
    idr = parse_reply(parse_frame(b"$IDR,1,DOZER-RCBOX,1.0.0,RCB-0001,0.000,2.500,300,0.538,0.538*17"))
    assert isinstance(idr, IdReply) and idr.watchdog_ms == 300 and idr.u_max_v == 2.5


def test_ack_with_wrong_field_count_rejected():
    with pytest.raises(FrameError):
        parse_reply(parse_frame(build_frame("ACK", 1, "0.5")))


def test_speed_for_volts_is_zero_at_standstill():
    m = VoltageMap()
    assert speed_for_volts(m, 0.538, 0.538) == 0.0
    assert speed_for_volts(m, 1.075, 0.538) == pytest.approx(0.10)


# -- emulator as a pure function (the doc's test vectors) --------------------------------------------


def test_emulator_vectors():
    emu = InterfaceBoxEmulator(LAB)
    vectors = [
        (b"$ID,1*10\r\n", b"$IDR,1,DOZER-RCBOX,1.0.0,RCB-0001,0.000,2.500,300,0.538,0.538*17\r\n"),
        (b"$SET,12,0.860,1.075*60\r\n", b"$ACK,12,0.860,1.075,00*47\r\n"),
        (b"$SET,13,3.100,-0.200*41\r\n", b"$ACK,13,2.500,0.000,03*4F\r\n"),
        (b"$STOP,14*31\r\n", b"$ACK,14,0.538,0.538,08*44\r\n"),
        (b"$WDG,15,100*61\r\n", b"$WDR,15,100*74\r\n"),
        (b"$SET,16,0.860,1.075*00\r\n", b"$NAK,16,1,checksum*53\r\n"),
        (b"$FOO,17*6C\r\n", b"$NAK,17,3,unknown frame FOO*0E\r\n"),
    ]
    for tx, rx in vectors:
        assert emu.receive(tx) == rx, tx


def test_emulator_split_input_and_range_errors():
    emu = InterfaceBoxEmulator(LAB)
    frame = set_frame(3, 0.9, 0.9)
    assert emu.receive(frame[:7]) == b""
    assert emu.receive(frame[7:]).startswith(b"$ACK,3,0.900,0.900,00*")
    assert b"$NAK,4,4," in emu.receive(interface_box.wdg_frame(4, 10))
    assert b"$NAK,5,4," in emu.receive(build_frame("SET", 5, "nan", "0.5"))
    assert emu.outputs() == (0.9, 0.9)  # refused frames change nothing


def test_emulator_watchdog_with_virtual_clock():
    t = [0.0]
    applied = []
    emu = InterfaceBoxEmulator(LAB, apply=lambda *a: applied.append(a), watchdog_ms=300, clock=lambda: t[0])
    emu.receive(set_frame(1, 1.075, 0.860))
    assert applied[-1] == pytest.approx((0.0, 0.10, 0.06))
    t[0] = 0.29
    emu.tick()
    assert not emu.at_standstill
    t[0] = 0.31
    emu.tick()
    assert emu.at_standstill and applied[-1] == (0.31, 0.0, 0.0) and emu.watchdog_trips == 1
    ack = parse_reply(parse_frame(emu.receive(set_frame(2, 0.9, 0.9))))
    assert ack.flags & FLAG_WATCHDOG
    ack = parse_reply(parse_frame(emu.receive(set_frame(3, 0.9, 0.9))))
    assert not ack.flags & FLAG_WATCHDOG  # reported once


# -- byte-exact exchanges with a fake transport ----------------------------------------------------


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


OPEN_SCRIPT = [
    (b"$ID,1*10\r\n", b"$IDR,1,DOZER-RCBOX,1.0.0,RCB-0001,0.000,2.500,300,0.538,0.538*17\r\n"),
    (b"$NEU,2,0.538,0.538*40\r\n", b"$NER,2,0.538,0.538*47\r\n"),
    (b"$WDG,3,300*54\r\n", b"$WDR,3,300*41\r\n"),
]


def fake_box(script, **kwargs):
    clock = FakeClock()
    port = ScriptedPort(OPEN_SCRIPT + list(script), timeout=0.005)
    box = InterfaceBox("fake://box", LAB, clock=clock, transport=port, **kwargs).open()
    return box, port, clock


def test_open_sequence_and_identity():
    box, port, _ = fake_box([])
    port.assert_done()
    ident = box.identity()
    assert ident["name"] == "DOZER-RCBOX" and ident["serial"] == "RCB-0001"
    assert ident["port"] == "fake://box" and ident["u_max_v"] == 2.5
    assert ident["standstill_left_v"] == 0.538
    assert isinstance(box, TrackCommandSink)


def test_send_exact_bytes_and_return_value():
    box, port, _ = fake_box([
        (b"$SET,4,1.075,0.860*57\r\n", b"$ACK,4,1.075,0.860,00*70\r\n"),
    ])
    cmd = box.send(5.0, 0.10, 0.06)
    port.assert_done()
    assert cmd == TrackCommand(5.0, pytest.approx(0.10), pytest.approx(0.06), 1.075, 0.860)


def test_send_reports_clamped_values():
    box, port, _ = fake_box([
        (b"$SET,4,3.762,0.538*54\r\n", b"$ACK,4,2.500,0.538,01*75\r\n"),
    ])
    cmd = box.send(1.0, 0.6, 0.0)
    port.assert_done()
    assert cmd.u_left_v == 2.5 and cmd.v_left_mps == pytest.approx(VoltageMap().speed(2.5))
    assert cmd.v_right_mps == 0.0
    assert box.last_ack.flags == FLAG_CLAMP_L


def test_stale_and_garbled_lines_are_skipped(tmp_path):
    log = tmp_path / "box.log"
    box, port, _ = fake_box([
        (b"$SET,4,0.860,0.860*5A\r\n",
         b"$ACK,3,0.1,0.1,00*00\r\n"  # garbled
         b"$ACK,2,0.860,0.860,00*7B\r\n"  # stale seq
         b"$ACK,4,0.860,0.860,00*7D\r\n"),
    ], raw_log_path=log)
    assert box.send(0.0, 0.06, 0.06).u_left_v == 0.86
    port.assert_done()
    notes = [r.note for r in read_raw_log(log) if r.direction == "RX"][-3:]
    assert notes[0].startswith("skipped: garbled") and notes[1] == "skipped: waiting for seq 4"
    assert notes[2] == ""


def test_emulate_rc_is_the_old_name_of_emulate_box(capsys):
    from dozer_tui.cli import main

    assert main(["emulate", "rc", "--seconds", "0"]) == 0
    assert capsys.readouterr().out.startswith("port: ")


def test_one_late_ack_is_tolerated_the_second_in_a_row_raises_naming_the_port():
    box, port, clock = fake_box([(b"$SET,4,0.860,0.860*5A\r\n", b""),
                                 (b"$SET,5,0.860,0.860*5B\r\n", b"")])
    t0 = time.monotonic()
    cmd = box.send(0.0, 0.06, 0.06)  # the first miss: carried on, not acknowledged
    assert 0.05 <= time.monotonic() - t0 < 0.5  # the 50 ms ACK wait, on the host clock
    assert (cmd.u_left_v, cmd.u_right_v) == (0.86, 0.86) and box.missed_acks == 1
    with pytest.raises(InstrumentError, match="fake://box.*SET seq 5.*2 in a row"):
        box.send(0.1, 0.06, 0.06)
    port.assert_done()


def test_a_good_ack_resets_the_tolerance():
    box, port, _ = fake_box([(b"$SET,4,0.860,0.860*5A\r\n", b""),
                             (b"$SET,5,0.860,0.860*5B\r\n", b"$ACK,5,0.860,0.860,00*7C\r\n"),
                             (b"$SET,6,0.860,0.860*58\r\n", b"")])
    box.send(0.0, 0.06, 0.06)
    box.send(0.1, 0.06, 0.06)
    box.send(0.2, 0.06, 0.06)  # a miss again, but not two in a row
    assert box.missed_acks == 2
    port.assert_done()


def test_wrong_seq_only_raises_when_it_persists():
    box, port, _ = fake_box([(b"$SET,4,0.860,0.860*5A\r\n", b"$ACK,3,0.860,0.860,00*7A\r\n"),
                             (b"$SET,5,0.860,0.860*5B\r\n", b"$ACK,3,0.860,0.860,00*7A\r\n")])
    box.send(0.0, 0.06, 0.06)
    with pytest.raises(InstrumentError, match="ACK seq 3"):
        box.send(0.1, 0.06, 0.06)
    port.assert_done()


def test_nak_raises():
    box, port, _ = fake_box([(b"$SET,4,0.860,0.860*5A\r\n", build_frame("NAK", 4, 4, "range"))])
    with pytest.raises(InstrumentError, match="fake://box refused SET seq 4: NAK 4"):
        box.send(0.0, 0.06, 0.06)
    port.assert_done()


def test_stop_retries_once_and_never_raises():
    box, port, _ = fake_box([
        (b"$STOP,4*00\r\n", b""),
        (b"$STOP,5*01\r\n", b"$ACK,5,0.538,0.538,08*74\r\n"),
    ])
    box.stop_tracks(1.0)
    port.assert_done()
    assert box.stopped and box.last_ack.flags == FLAG_STANDSTILL


def test_stop_gives_up_quietly():
    box, port, _ = fake_box([(b"$STOP,4*00\r\n", b""), (b"$STOP,5*01\r\n", b"")])
    box.stop_tracks(1.0)  # must not raise
    port.assert_done()


def test_watchdog_flag_is_counted():
    box, port, _ = fake_box([(b"$SET,4,0.860,0.860*5A\r\n", b"$ACK,4,0.860,0.860,04*79\r\n")])
    box.send(0.0, 0.06, 0.06)
    port.assert_done()
    assert box.watchdog_trips == 1


def test_raw_log_records_tx_and_rx(tmp_path):
    log = tmp_path / "interface_box.log"
    box, port, _ = fake_box([
        (b"$SET,4,0.860,0.860*5A\r\n", b"$ACK,4,0.860,0.860,00*7D\r\n"),
        (b"$STOP,5*01\r\n", b"$ACK,5,0.538,0.538,08*74\r\n"),
    ], raw_log_path=log)
    box.send(0.0, 0.06, 0.06)
    box.close()
    port.assert_done()
    rows = [r for r in read_raw_log(log) if r.direction != "EV"]
    assert [r.direction for r in rows] == ["TX", "RX"] * 5
    assert rows[6].line == "$SET,4,0.860,0.860*5A" and rows[6].t_s >= 100.0
    assert rows[7].line == "$ACK,4,0.860,0.860,00*7D" and rows[7].note == ""


def test_close_stops_moving_tracks():
    box, port, _ = fake_box([
        (b"$SET,4,0.860,0.860*5A\r\n", b"$ACK,4,0.860,0.860,00*7D\r\n"),
        (b"$STOP,5*01\r\n", b"$ACK,5,0.538,0.538,08*74\r\n"),
    ])
    box.send(0.0, 0.06, 0.06)
    box.close()
    port.assert_done()


# -- driver against the emulator over a pty, through a real serial.Serial -------------------------


@pytest.fixture
def emulated():
    applied = []
    lock = threading.Lock()

    def apply(t, vl, vr):
        with lock:
            applied.append((t, vl, vr))

    emu, path = serve_on_pty(LAB, apply=apply, watchdog_ms=300)
    yield emu, path, applied
    emu.close()


def test_pty_identify_set_clamp_stop(emulated):
    emu, path, applied = emulated
    with InterfaceBox(path, LAB, ack_timeout_s=PTY_ACK_S) as box:
        assert box.identity()["name"] == "DOZER-RCBOX"
        cmd = box.send(0.0, 0.10, 0.06)
        assert (cmd.u_left_v, cmd.u_right_v) == (1.075, 0.86)
        assert emu.outputs() == (1.075, 0.86)
        assert applied[-1][1:] == pytest.approx((0.10, 0.06))
        cmd = box.send(0.1, 1.0, -0.2)  # beyond both ends of 0..2.5 V
        assert (cmd.u_left_v, cmd.u_right_v) == (2.5, 0.0)
        assert box.last_ack.flags == FLAG_CLAMP_L | FLAG_CLAMP_R
        box.stop_tracks(0.2)
        assert emu.at_standstill and applied[-1][1:] == (0.0, 0.0)


def test_pty_box_watchdog_stops_tracks(emulated):
    emu, path, applied = emulated
    with InterfaceBox(path, LAB, watchdog_ms=100, ack_timeout_s=PTY_ACK_S) as box:
        assert emu.watchdog_ms == 100
        box.send(0.0, 0.10, 0.10)
        assert not emu.at_standstill
        assert wait_until(lambda: emu.at_standstill, timeout_s=5.0)
        # the silence on the box's own clock, from the command applied to the standstill (a
        # loaded host delays the acknowledgement and the test's wake-up, not the box's clock)
        (t_cmd, *cmd), (t_stop, *stop) = applied[-2:]
        assert min(cmd) > 0.0  # the command moved the tracks
        assert stop == [0.0, 0.0] and emu.watchdog_trips == 1
        assert 0.1 <= t_stop - t_cmd < 2.0
        box.send(0.3, 0.10, 0.10)
        assert box.watchdog_trips == 1  # the next ACK reports it


def test_pty_steady_commands_keep_the_watchdog_quiet(emulated):
    emu, path, _ = emulated
    with InterfaceBox(path, LAB, watchdog_ms=300, ack_timeout_s=PTY_ACK_S) as box:
        for i in range(10):
            box.send(i * 0.02, 0.08, 0.08)
            time.sleep(0.02)
        assert emu.watchdog_trips == 0 and not emu.at_standstill


@pytest.mark.parametrize("fault", ["silent", "garble", "wrong_seq"])
def test_pty_box_not_acknowledging(emulated, fault):
    emu, path, _ = emulated
    with InterfaceBox(path, LAB, ack_timeout_s=0.05) as box:
        emu.fault = fault
        box.send(0.0, 0.06, 0.06)  # one late acknowledgement is tolerated
        with pytest.raises(InstrumentError) as info:
            box.send(0.05, 0.06, 0.06)
        assert path in str(info.value) and "no acknowledgement" in str(info.value)
        emu.fault = None
        box.ack_timeout_s = PTY_ACK_S
        box.send(0.1, 0.06, 0.06)  # recovers: the stale reply (if any) is skipped by SEQ


def test_pty_nak_fault(emulated):
    emu, path, _ = emulated
    with InterfaceBox(path, LAB, ack_timeout_s=PTY_ACK_S) as box:
        emu.fault = "nak"
        with pytest.raises(InstrumentError, match="refused"):
            box.send(0.0, 0.06, 0.06)


def test_pty_port_vanishing(emulated):
    emu, path, _ = emulated
    box = InterfaceBox(path, LAB, ack_timeout_s=PTY_ACK_S).open()
    box.send(0.0, 0.06, 0.06)
    emu.vanish()
    with pytest.raises(InstrumentError, match=f"port {path} gone"):
        box.send(0.1, 0.06, 0.06)
    t0 = time.monotonic()
    box.stop_tracks(0.2)  # never raises, does not hang
    assert time.monotonic() - t0 < 2.0
    box.close()


def test_open_missing_port_is_clear(tmp_path):
    missing = str(tmp_path / "no-such-tty")
    with pytest.raises(InstrumentError, match=f"cannot open interface box port {missing}"):
        InterfaceBox(missing, LAB).open()


def test_open_silent_box_fails_naming_the_port(emulated):
    emu, path, _ = emulated
    emu.fault = "silent"
    with pytest.raises(InstrumentError, match=f"{path}: no acknowledgement of ID"):
        InterfaceBox(path, LAB, open_timeout_s=0.05).open()


def test_dtr_rts_are_left_alone(emulated, monkeypatch):
    _, path, _ = emulated
    touched = []
    monkeypatch.setattr(serial.Serial, "dtr", property(lambda s: True, lambda s, v: touched.append(v)),
                        raising=False)
    with InterfaceBox(path, LAB, ack_timeout_s=PTY_ACK_S) as box:
        box.send(0.0, 0.06, 0.06)
    assert touched == []


def test_slave_is_a_tty(emulated):
    _, path, _ = emulated
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    try:
        assert os.isatty(fd)
    finally:
        os.close(fd)


# -- `dozer-tui emulate box` as a process ----------------------------------------------------------


def test_cli_emulate_box_drives_the_plant():
    import queue
    import signal
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-m", "dozer_tui", "emulate", "box", "--seconds", "20"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()
    try:
        first = lines.get(timeout=10)
        assert first.startswith("port: ")
        path = first.split(": ", 1)[1].strip()
        with InterfaceBox(path, LAB, ack_timeout_s=PTY_ACK_S) as box:
            deadline = time.monotonic() + 1.5
            while time.monotonic() < deadline:
                box.send(0.0, 0.10, 0.10)
                time.sleep(0.05)
            box.stop_tracks(0.0)
        status = []
        while not any("STANDSTILL" in s and "prism E" in s for s in status[-1:]):
            status.append(lines.get(timeout=3))
        e_values = [float(s.split("prism E ")[1].split()[0]) for s in status]
        assert max(e_values) > 0.1  # started at E 0.07 facing east; drove about 0.15 m
        assert any("driving" in s for s in status)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_first_send_opens_the_box(emulated):
    """The TrackCommandSink protocol has no open(): the first command connects."""
    emu, path, applied = emulated
    box = InterfaceBox(path, voltage=LAB, ack_timeout_s=PTY_ACK_S)
    try:
        assert box.identity()["name"] == ""  # nothing opened by the constructor
        cmd = box.send(0.0, 0.10, 0.10)
        assert cmd.u_left_v == 1.075 and box.identity()["name"] == "DOZER-RCBOX"
    finally:
        box.close()
    assert emu.at_standstill  # close() stopped the moving tracks
    with pytest.raises(InstrumentError, match="closed"):
        box.send(0.1, 0.1, 0.1)
    box.stop_tracks(0.2)  # no-op after close, never raises


def test_stop_before_anything_else_opens_and_stops(emulated):
    emu, path, _ = emulated
    emu.receive(set_frame(900, 1.0, 1.0))  # somebody left the tracks running
    box = InterfaceBox(path, LAB, ack_timeout_s=PTY_ACK_S)
    box.stop_tracks(0.0)
    assert emu.at_standstill and box.identity()["serial"] == "RCB-0001"
    assert box.stopped and box.last_ack.flags & FLAG_STANDSTILL
    box.close()
