"""A pseudo-terminal pair for the wire-protocol emulators: the emulator owns the master side, a driver
opens `slave_path` with an ordinary `serial.Serial` (reference/tui-and-lab-practice.md, section 6).

The slave is put in raw mode (no echo, no CR/LF translation) and its descriptor is kept open so the
master does not see EIO between two driver sessions. A pty has no baud timing: emulators that care
simulate wire time themselves. Setting DTR/RTS on a pty raises ENOTTY, so drivers must not touch them.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty
from typing import Callable


class PtyPair:
    """os.openpty() with a reader thread on the master.

    on_data(data: bytes) is called from the reader thread with every chunk the driver wrote;
    on_tick() every `tick_s` seconds (and after each chunk) for timers such as a watchdog.
    """

    def __init__(self, on_data: Callable[[bytes], None] | None = None,
                 on_tick: Callable[[], None] | None = None, tick_s: float = 0.01,
                 name: str = "pty") -> None:
        self._on_data = on_data
        self._on_tick = on_tick
        self._tick_s = tick_s
        self._name = name
        self._master_fd: int | None = None
        self._slave_fd: int | None = None
        self.slave_path = ""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._write_lock = threading.Lock()

    def open(self) -> "PtyPair":
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master_fd, self._slave_fd = master, slave
        self.slave_path = os.ttyname(slave)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"{self._name}-master", daemon=True)
        self._thread.start()
        return self

    @property
    def is_open(self) -> bool:
        return self._master_fd is not None

    def write(self, data: bytes, timeout_s: float = 0.2) -> int:
        """Bytes to the driver; returns how many went out. What does not fit into the pty buffer
        within `timeout_s` (nobody reading) is dropped, as on a serial line without a listener.
        Everything is dropped after vanish()/close() (the cable is gone)."""
        with self._write_lock:
            fd = self._master_fd
            if fd is None:
                return 0
            view = memoryview(data)
            sent = 0
            deadline = time.monotonic() + timeout_s
            while sent < len(view):
                try:
                    sent += os.write(fd, view[sent:])
                except BlockingIOError:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    select.select([], [fd], [], min(left, 0.02))
                except OSError:
                    break
            return sent

    def vanish(self) -> None:
        """Close the master, as if the USB adapter were pulled: the driver's next read/write fails."""
        self._stop.set()
        with self._write_lock:
            fd, self._master_fd = self._master_fd, None
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        if fd is not None:
            os.close(fd)

    def close(self) -> None:
        """Stop the reader thread and close both ends. Safe to call twice."""
        self.vanish()
        fd, self._slave_fd = self._slave_fd, None
        if fd is not None:
            os.close(fd)

    def _run(self) -> None:
        fd = self._master_fd
        while not self._stop.is_set() and fd is not None:
            try:
                ready, _, _ = select.select([fd], [], [], self._tick_s)
            except (OSError, ValueError):
                return
            if self._stop.is_set():
                return
            if ready:
                try:
                    data = os.read(fd, 4096)
                except BlockingIOError:
                    data = b""
                except OSError:  # EIO while no slave is open: wait for the next driver
                    data = b""
                    self._stop.wait(self._tick_s)
                if data and self._on_data is not None:
                    self._on_data(data)
            if self._on_tick is not None:
                self._on_tick()

    def __enter__(self) -> "PtyPair":
        return self.open() if not self.is_open else self

    def __exit__(self, *exc) -> None:
        self.close()
