"""The interface box's side of docs/rc-box-protocol.md, for tests and `dozer-tui emulate box`.

`InterfaceBoxEmulator.receive(bytes) -> bytes` is the whole box: it can sit on any pair of byte streams.
`serve_on_pty()` puts it on a pseudo-terminal so the real driver talks to it through serial.Serial.
Applied voltages are turned back into track speeds with the same VoltageConfig (inverse map) and
handed to the plant callback `apply(t_s, v_left_mps, v_right_mps)`; standstill is exactly (0, 0).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from core.config import VoltageConfig

from .emulator_link import PtyServed
from .interface_box import (
    FLAG_CLAMP_L,
    FLAG_CLAMP_R,
    FLAG_STANDSTILL,
    FLAG_WATCHDOG,
    MAX_LINE_BYTES,
    NAK_RANGE,
    NAK_SYNTAX,
    NAK_UNKNOWN,
    FrameError,
    build_frame,
    format_volts,
    parse_frame,
    parse_seq,
    parse_volts,
    quantise_volts,
    speed_for_volts,
    standstill_volts,
)
from .serial_lines import LineSplitter

ApplyFn = Callable[[float, float, float], None]

FAULTS = (None, "silent", "garble", "wrong_seq", "nak")
WATCHDOG_MIN_MS = 50
WATCHDOG_MAX_MS = 5000


class InterfaceBoxEmulator(PtyServed):
    """A stateful interface box.

    fault: None (normal), "silent" (read but never answer), "garble" (answers with a wrong
    checksum), "wrong_seq" (answers with seq - 1), "nak" (answers every frame with NAK 4). Faults
    affect only the replies; frames are still applied, as a box with a broken TX line would.
    simulate_wire_s_per_byte: delay replies by this per byte (10 / baud on a real wire; 0 = off).
    """

    def __init__(self, voltage_cfg: VoltageConfig = VoltageConfig(), apply: ApplyFn | None = None,
                 watchdog_ms: int = 300, *, clock: Callable[[], float] = time.monotonic,
                 u_min_v: float = 0.0, u_max_v: float = 2.5, name: str = "DOZER-RCBOX",
                 firmware: str = "1.0.0", serial: str = "RCB-0001",
                 simulate_wire_s_per_byte: float = 0.0) -> None:
        self.voltage_cfg = voltage_cfg
        self._apply = apply
        self.watchdog_ms = int(watchdog_ms)
        self._clock = clock
        self.u_min_v = u_min_v
        self.u_max_v = u_max_v
        self.name, self.firmware, self.serial = name, firmware, serial
        self.wire_s_per_byte = simulate_wire_s_per_byte
        self.fault: str | None = None
        self.standstill_v = standstill_volts(voltage_cfg)
        self.u_left_v, self.u_right_v = self.standstill_v
        self.at_standstill = True
        self.watchdog_trips = 0
        self._wdg_flag = False
        self.frames_ok = 0
        self.frames_bad = 0
        self._last_valid_s = clock()
        self._rx = LineSplitter(4 * MAX_LINE_BYTES)  # noise without line ends is dropped
        self._lock = threading.RLock()

    # -- the box -----------------------------------------------------------------------------------

    def receive(self, data: bytes) -> bytes:
        """Bytes from the PC -> bytes the box sends back (zero or more complete frames)."""
        out = bytearray()
        with self._lock:
            for line, _ in self._rx.feed(data, 0.0):
                if line.strip():
                    out += self._handle_line(line)
        return bytes(out)

    def tick(self) -> None:
        """Watchdog check; call every 10 ms or so."""
        with self._lock:
            now = self._clock()
            if not self.at_standstill and now - self._last_valid_s > self.watchdog_ms / 1000.0:
                self.watchdog_trips += 1
                self._wdg_flag = True
                self._go_standstill(now)

    def outputs(self) -> tuple[float, float]:
        with self._lock:
            return self.u_left_v, self.u_right_v

    def _handle_line(self, line: bytes) -> bytes:
        try:
            frame = parse_frame(line)
            reply = self._dispatch(frame)
        except FrameError as exc:
            self.frames_bad += 1
            seq = "" if exc.seq is None else exc.seq
            return self._emit(build_frame("NAK", seq, exc.code, _field_text(str(exc))))
        self.frames_ok += 1
        self._last_valid_s = self._clock()
        return self._emit(reply)

    def _dispatch(self, frame) -> bytes:
        f = frame.fields
        seq_text = f[0] if f else ""
        seq = parse_seq(seq_text)

        def need(n: int) -> None:
            if len(f) != n:
                raise FrameError(f"{frame.name} needs {n} fields", NAK_SYNTAX, seq)

        if frame.name == "ID":
            need(1)
            return build_frame("IDR", seq, self.name, self.firmware, self.serial,
                               format_volts(self.u_min_v), format_volts(self.u_max_v),
                               self.watchdog_ms, format_volts(self.standstill_v[0]),
                               format_volts(self.standstill_v[1]))
        if frame.name == "SET":
            need(3)
            u_l, u_r = parse_volts(f[1], seq), parse_volts(f[2], seq)
            c_l, c_r = self._clamp(u_l), self._clamp(u_r)
            flags = (FLAG_CLAMP_L if c_l != quantise_volts(u_l) else 0) | (
                FLAG_CLAMP_R if c_r != quantise_volts(u_r) else 0)
            self.at_standstill = False
            self._set_outputs(c_l, c_r)
            return self._ack(seq, flags)
        if frame.name == "STOP":
            need(1)
            self._go_standstill(self._clock())
            return self._ack(seq, 0)
        if frame.name == "WDG":
            need(2)
            try:
                ms = int(f[1])
            except ValueError:
                raise FrameError(f"bad watchdog time {f[1]!r}", NAK_SYNTAX, seq) from None
            if not WATCHDOG_MIN_MS <= ms <= WATCHDOG_MAX_MS:
                raise FrameError(f"watchdog {ms} ms outside {WATCHDOG_MIN_MS}..{WATCHDOG_MAX_MS}",
                                 NAK_RANGE, seq)
            self.watchdog_ms = ms
            return build_frame("WDR", seq, ms)
        if frame.name == "NEU":
            need(3)
            self.standstill_v = (self._clamp(parse_volts(f[1], seq)),
                                 self._clamp(parse_volts(f[2], seq)))
            if self.at_standstill:
                self._go_standstill(self._clock())
            return build_frame("NER", seq, format_volts(self.standstill_v[0]),
                               format_volts(self.standstill_v[1]))
        raise FrameError(f"unknown frame {frame.name}", NAK_UNKNOWN, seq)

    def _ack(self, seq: int, flags: int) -> bytes:
        if self._wdg_flag:
            flags |= FLAG_WATCHDOG
            self._wdg_flag = False
        if self.at_standstill:
            flags |= FLAG_STANDSTILL
        return build_frame("ACK", seq, format_volts(self.u_left_v), format_volts(self.u_right_v),
                           f"{flags:02X}")

    def _clamp(self, u_v: float) -> float:
        return quantise_volts(min(max(quantise_volts(u_v), self.u_min_v), self.u_max_v))

    def _go_standstill(self, now_s: float) -> None:
        self.at_standstill = True
        self.u_left_v, self.u_right_v = self.standstill_v
        if self._apply is not None:
            self._apply(now_s, 0.0, 0.0)

    def _set_outputs(self, u_l: float, u_r: float) -> None:
        self.u_left_v, self.u_right_v = u_l, u_r
        if self._apply is not None:
            cfg = self.voltage_cfg
            self._apply(self._clock(), speed_for_volts(cfg.left, u_l, self.standstill_v[0]),
                        speed_for_volts(cfg.right, u_r, self.standstill_v[1]))

    def _emit(self, frame: bytes) -> bytes:
        if self.fault == "silent":
            return b""
        if self.fault == "garble":
            star = frame.index(b"*")
            cs = int(frame[star + 1:star + 3], 16) ^ 0x5A
            return frame[:star + 1] + f"{cs:02X}".encode() + b"\r\n"
        if self.fault == "wrong_seq":
            parts = frame[1:frame.index(b"*")].decode().split(",")
            if len(parts) > 1 and parts[1].isdigit():
                parts[1] = str((int(parts[1]) - 1) % 65536)
            return build_frame(parts[0], *parts[1:])
        if self.fault == "nak":
            parts = frame[1:frame.index(b"*")].decode().split(",")
            return build_frame("NAK", parts[1] if len(parts) > 1 else "", NAK_RANGE, "injected fault")
        return frame

    # -- on a pty ----------------------------------------------------------------------------------

    def serve_pty(self) -> str:
        """Start serving on a new pty; returns the slave path for the driver."""
        return self._serve(self._on_pty_data, tick_s=0.01)

    def _on_pty_data(self, data: bytes) -> None:
        reply = self.receive(data)
        if reply and self._pty is not None:
            if self.wire_s_per_byte > 0:
                time.sleep(self.wire_s_per_byte * len(reply))
            self._pty.write(reply)


def _field_text(text: str) -> str:
    return "".join(c if c.isprintable() and c not in "$*," else " " for c in text)[:40]


def serve_on_pty(voltage_cfg: VoltageConfig = VoltageConfig(), apply: ApplyFn | None = None,
                 watchdog_ms: int = 300, **kwargs) -> tuple[InterfaceBoxEmulator, str]:
    """A running emulator on a new pty and the slave path to open. Call `emulator.close()`."""
    emu = InterfaceBoxEmulator(voltage_cfg, apply, watchdog_ms, **kwargs)
    return emu, emu.serve_pty()


