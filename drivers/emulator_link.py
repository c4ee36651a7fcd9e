"""The emulators' side of a serial line: a pseudo-terminal pair (or any pair of file descriptors)
with a reader thread that hands received bytes to the emulator.

The emulator owns the master side; the driver under test opens `PtyLink.slave_path` with a normal
`serial.Serial`. A reader thread hands received bytes to `on_data(data)` and, if given, calls
`on_tick()` every `tick_s` (timers such as a watchdog or a position stream). Writes never block for
long: what a listener does not take within `write_timeout_s` is dropped, as on a serial line with
nobody reading. `vanish()` closes the master so the driver sees EIO / SerialException, as when a
USB adapter is unplugged. Modem lines (DTR/RTS) are never touched: on a pty they raise ENOTTY.
"""

from __future__ import annotations

import errno
import os
import select
import threading
import time
import tty
from collections.abc import Callable


class FdLink:
    """Reader thread on `read_fd`, writes to `write_fd` (both raw fds; sockets via fileno())."""

    def __init__(self, read_fd: int, write_fd: int | None = None,
                 on_data: Callable[[bytes], None] | None = None, owns_fds: bool = True,
                 keep: object = None, on_tick: Callable[[], None] | None = None,
                 tick_s: float = 0.01, write_timeout_s: float = 0.2) -> None:
        self._rfd = read_fd
        self._wfd = read_fd if write_fd is None else write_fd
        self._owns = owns_fds
        self._keep = keep  # e.g. a socket object whose fileno we use
        self.on_data = on_data
        self.on_tick = on_tick
        self.tick_s = tick_s
        self.write_timeout_s = write_timeout_s
        self._wake_r, self._wake_w = os.pipe()
        self._write_lock = threading.Lock()
        self._closed = False
        self._unplug = threading.Event()  # vanish() asked; the reader thread cuts the link
        self._unplugged = threading.Event()
        self.vanished = False
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._reader, name="link-reader", daemon=True)
            self._thread.start()

    def _reader(self) -> None:
        while not self._closed:
            unplugged = self._unplug.is_set()
            if unplugged and not self.vanished:
                self._unplug_now()  # PtyLink.vanish: here, in the one thread that selects on the fd
                continue
            fds = [self._wake_r] if unplugged else [self._rfd, self._wake_r]
            try:
                ready, _, _ = select.select(fds, [], [], self.tick_s if self.on_tick else 0.5)
            except (OSError, ValueError):
                return
            if self._closed:
                return
            if self._wake_r in ready:
                try:
                    os.read(self._wake_r, 64)
                except OSError:
                    return
                continue  # closing or unplugging: decided at the top
            if self._rfd in ready:
                try:
                    data = os.read(self._rfd, 4096)
                except OSError as exc:
                    if exc.errno not in (errno.EAGAIN, errno.EINTR):
                        return  # EIO: the other side closed; keep quiet, the owner decides
                    data = None
                if data == b"":
                    return
                cb = self.on_data
                if data and cb is not None:
                    cb(data)
            tick = self.on_tick
            if tick is not None:
                tick()

    def write(self, data: bytes) -> bool:
        """Write all bytes; False if the link is gone or nobody took them within
        `write_timeout_s` (the rest is dropped). Never raises."""
        with self._write_lock:
            if self._closed or self.vanished:
                return False
            view = memoryview(data)
            deadline = time.monotonic() + self.write_timeout_s
            while view:
                try:
                    n = os.write(self._wfd, view)
                except (InterruptedError, BlockingIOError):
                    left = deadline - time.monotonic()
                    if left <= 0:
                        return False
                    select.select([], [self._wfd], [], min(left, 0.02))
                    continue
                except OSError:
                    return False
                view = view[n:]
            return True

    def _stop_reader(self) -> None:
        self._closed = True
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=2.0)

    def _close_fds(self, fds) -> None:
        for fd in fds:
            try:
                os.close(fd)
            except OSError:
                pass

    def close(self) -> None:
        """Stop the reader and close everything. Safe to call twice."""
        if self._closed and self._wake_r is None:
            return
        with self._write_lock:
            self._stop_reader()
        if self._keep is not None and hasattr(self._keep, "close"):
            self._keep.close()  # the object owns the fd (e.g. a socket): let it close it
        elif self._owns:
            self._close_fds({self._rfd, self._wfd})
        if self._wake_r is not None:
            self._close_fds((self._wake_r, self._wake_w))
            self._wake_r = self._wake_w = None


class PtyLink(FdLink):
    """A pty pair: the emulator reads/writes the master; `slave_path` is the port for the driver."""

    def __init__(self, on_data: Callable[[bytes], None] | None = None,
                 on_tick: Callable[[], None] | None = None, tick_s: float = 0.01,
                 write_timeout_s: float = 0.2) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no CR/LF translation before the driver opens the port
        os.set_blocking(master, False)  # writes to a port nobody reads must not hang the emulator
        self.master_fd = master
        self.slave_fd = slave  # kept open so the master does not see EIO before the driver opens
        self.slave_path = os.ttyname(slave)
        super().__init__(master, master, on_data=on_data, owns_fds=False, on_tick=on_tick,
                         tick_s=tick_s, write_timeout_s=write_timeout_s)

    def vanish(self) -> None:
        """Unplug the cable: close the master; the driver's next read/write fails with EIO.
        The reader thread closes it (no other thread may select on a closed fd) and keeps
        calling `on_tick`: the device's own timers (the box's watchdog) go on without a host."""
        with self._write_lock:
            self._unplug.set()
            try:
                os.write(self._wake_w, b"u")
            except OSError:
                pass
        if self._thread is not None and self._thread.is_alive():
            self._unplugged.wait(2.0)
        else:
            self._unplug_now()

    def _unplug_now(self) -> None:
        if self.master_fd >= 0:
            self._close_fds((self.master_fd,))
            self.master_fd = -1
        self.vanished = True
        self._unplugged.set()

    def close(self) -> None:
        if self._wake_r is None:
            return
        with self._write_lock:
            self._stop_reader()
        self._close_fds(tuple(fd for fd in (self.master_fd, self.slave_fd) if fd >= 0))
        self.master_fd = self.slave_fd = -1
        self._close_fds((self._wake_r, self._wake_w))
        self._wake_r = self._wake_w = None


class PtyServed:
    """For an emulator served on one PtyLink: start it, unplug it, close it, name its port.
    The emulator provides `tick()` (called every `tick_s` by the link's thread)."""

    _pty: PtyLink | None = None

    def _serve(self, on_data: Callable[[bytes], None] | None, tick_s: float) -> str:
        self._served = (on_data, tick_s)
        self._pty = PtyLink(on_data=on_data, on_tick=self.tick, tick_s=tick_s)
        self._pty.start()
        return self._pty.slave_path

    def replug(self) -> str:
        """Plug the device in again after `vanish()`: a new pty (the old one closed), the
        emulator's state kept; returns the new slave path (put it behind the same symlink)."""
        if self._pty is not None:
            self._pty.close()
        return self._serve(*self._served)

    def vanish(self) -> None:
        """Close the master: the driver sees its port fail, like a pulled USB adapter."""
        if self._pty is not None:
            self._pty.vanish()

    def close(self) -> None:
        if self._pty is not None:
            self._pty.close()
            self._pty = None

    @property
    def slave_path(self) -> str:
        return self._pty.slave_path if self._pty is not None else ""
