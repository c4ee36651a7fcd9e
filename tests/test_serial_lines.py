"""The line-I/O layer: line splitting with arrival times, the raw-log format and its parser,
and the reader thread over a real pty."""

import os
import threading

import serial

from drivers.serial_lines import RAW_LOG_HEADER, LineReader, LineSplitter, RawLog, ReaderThread, read_raw_log


def test_lines_of_one_burst_are_stamped_apart_by_their_wire_time():
    s = LineSplitter()
    got = s.feed(b"ab\r\ncd\nef", 10.0, s_per_byte=0.001)
    assert got == [(b"ab", 10.0 - 0.005), (b"cd", 10.0 - 0.002)]  # CR LF and LF both end a line
    assert s.feed(b"\r\n", 11.0) == [(b"ef", 11.0)]


def test_overlong_lines_are_dropped_and_counted():
    s = LineSplitter(max_line_bytes=4)
    assert s.feed(b"123456", 0.0) == []  # too long already without a line end
    assert s.feed(b"78\nok\n", 1.0) == [(b"ok", 1.0)]  # its tail is dropped with it
    assert s.feed(b"abcdef\nxy\n", 2.0) == [(b"xy", 2.0)]
    assert s.dropped == 2


def test_raw_log_round_trip_escapes_and_notes(tmp_path):
    t = [1.5]
    log = RawLog(tmp_path / "raw.log", lambda: t[0])
    log.write("TX", b"%R1Q,0,1:\r\n")
    log.write("RX", b"a\tb\xff", "discarded: unparsable", t_s=1.25)
    log.write("EV", "timeout")
    log.close()
    log.write("TX", "after close")  # dropped, no error
    text = (tmp_path / "raw.log").read_text()
    assert text.splitlines()[0] == RAW_LOG_HEADER
    rows = read_raw_log(tmp_path / "raw.log")
    assert [(r.t_s, r.direction, r.line, r.note) for r in rows] == [
        (1.5, "TX", "%R1Q,0,1:", ""), (1.25, "RX", "a\\tb\\xff", "discarded: unparsable"),
        (1.5, "EV", "timeout", "")]
    RawLog(tmp_path / "raw.log", lambda: 2.0).close()  # appending: no second header
    assert (tmp_path / "raw.log").read_text().count(RAW_LOG_HEADER) == 1


class Collect(LineReader):
    def __init__(self):
        self.lines, self.lost = [], threading.Event()
        self.got = threading.Condition()

    def handle_line(self, line, t_rx_s):
        with self.got:
            self.lines.append(line)
            self.got.notify_all()
        return "seen" if line == b"note me" else None

    def connection_lost(self, exc):
        self.lost.set()


def test_reader_thread_over_a_pty_logs_both_directions_and_reports_loss(tmp_path):
    master, slave = os.openpty()
    port = serial.Serial(os.ttyname(slave), 115200, timeout=0.02)
    reader = Collect()
    log = RawLog(tmp_path / "raw.log", lambda: 0.0)
    lines = ReaderThread(port, reader, lambda: 0.0, raw_log=log, what="test", url="pty").start()
    lines.write(b"hello\r\n")
    assert os.read(master, 64) == b"hello\r\n"
    os.write(master, b"one\r\nnote me\r\n")
    with reader.got:
        assert reader.got.wait_for(lambda: len(reader.lines) == 2, 2.0)
    assert reader.lines == [b"one", b"note me"]
    os.close(master)  # the cable is pulled
    assert reader.lost.wait(2.0) and lines.error is not None
    lines.close()
    os.close(slave)
    log.close()
    rows = [(r.direction, r.line, r.note) for r in read_raw_log(tmp_path / "raw.log")]
    assert rows[:3] == [("TX", "hello", ""), ("RX", "one", ""), ("RX", "note me", "seen")]
    assert rows[3][0] == "EV" and "failed on read" in rows[3][1]
