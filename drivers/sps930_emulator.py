"""A Trimble controller streaming SPS930 records (drivers/sps930.py has the format), on a pty.

Records are written at `rate_hz` from `prism_at(t_s) -> (e, n[, h])` on the emulator's clock; each
describes the prism `latency_s` before it is written, and carries that epoch in the time label when
one is configured. Fault hooks: `silent` (stop streaming, as when the prism is lost),
`garbage_every` (a line of noise every N records), `split_writes` (records written in pieces).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable

from .emulator_link import PtyServed
from .sps930 import Sps930Settings, enh_to_polar, format_time_of_day

PrismFn = Callable[[float], tuple]


def format_record(e: float, n: float, h: float, s: Sps930Settings, t_inst_s: float | None = None,
                  decimals_m: int = 4, decimals_angle: int = 5) -> bytes:
    """One record as the controller sends it (every line CR LF)."""
    lines = ["0"]
    if s.record_format == "xyz":
        lines += [f"{s.label_n}={n:.{decimals_m}f}", f"{s.label_e}={e:.{decimals_m}f}",
                  f"{s.label_h}={h:.{decimals_m}f}"]
    else:
        ha, va, sd = enh_to_polar(e, n, h, s)
        lines += [f"{s.label_ha}={ha:.{decimals_angle}f}", f"{s.label_va}={va:.{decimals_angle}f}",
                  f"{s.label_sd}={sd:.{decimals_m}f}"]
    if s.time_label is not None and t_inst_s is not None:
        lines.append(f"{s.time_label}={format_time_of_day(t_inst_s, s.time_format)}")
    return "".join(line + "\r\n" for line in lines).encode("ascii")


class Sps930Emulator(PtyServed):
    """Streams records from `prism_at`. `time_of_day_offset_s`: instrument clock = emulator clock
    + this (mod one day), so tests can cross midnight."""

    def __init__(self, prism_at: PrismFn, settings: Sps930Settings = Sps930Settings(), *,
                 rate_hz: float = 10.0, latency_s: float = 0.05,
                 clock: Callable[[], float] = time.monotonic,
                 time_of_day_offset_s: float = 12 * 3600.0, decimals_m: int = 4) -> None:
        if rate_hz <= 0:
            raise ValueError(f"rate must be positive, got {rate_hz}")
        self.prism_at = prism_at
        self.settings = settings
        self.period_s = 1.0 / rate_hz
        self.latency_s = latency_s
        self._clock = clock
        self.time_of_day_offset_s = time_of_day_offset_s
        self.decimals_m = decimals_m
        self.silent = False
        self.garbage_every = 0
        self.split_writes = False
        self.records_sent = 0
        # (epoch, position) of the latest records, for tests
        self.sent: collections.deque[tuple[float, tuple]] = collections.deque(maxlen=10000)
        self._next_s: float | None = None
        self._lock = threading.Lock()

    def record_at(self, t_epoch_s: float) -> bytes:
        pos = tuple(self.prism_at(t_epoch_s))
        e, n = pos[0], pos[1]
        h = pos[2] if len(pos) > 2 else 0.0
        self.sent.append((t_epoch_s, (e, n, h)))
        return format_record(e, n, h, self.settings, t_epoch_s + self.time_of_day_offset_s,
                             decimals_m=self.decimals_m)

    def tick(self) -> None:
        """Write the records that are due (called every few ms by the pty thread)."""
        now = self._clock()
        with self._lock:
            if self._next_s is None:
                self._next_s = now
            while now >= self._next_s:
                due = self._next_s
                self._next_s += self.period_s
                if now - due > 5 * self.period_s:  # stalled: skip ahead instead of bursting
                    continue
                if self.silent:
                    continue
                self._write(self.record_at(due - self.latency_s))

    def _write(self, record: bytes) -> None:
        pty = self._pty  # close() may clear it while a split record is being written
        if pty is None:
            return
        self.records_sent += 1
        if self.garbage_every and self.records_sent % self.garbage_every == 0:
            pty.write(b"\x00\xfe#garbage=;;\r\n37=12a\r\n")
        if self.split_writes:
            for i in range(0, len(record), 7):
                pty.write(record[i:i + 7])
                time.sleep(0.001)
        else:
            pty.write(record)

    def serve_pty(self) -> str:
        return self._serve(None, tick_s=0.005)


def serve_on_pty(prism_at: PrismFn, settings: Sps930Settings = Sps930Settings(),
                 **kwargs) -> tuple[Sps930Emulator, str]:
    """A streaming emulator on a new pty and the slave path to open. Call `emulator.close()`."""
    emu = Sps930Emulator(prism_at, settings, **kwargs)
    return emu, emu.serve_pty()
