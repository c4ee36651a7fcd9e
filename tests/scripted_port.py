"""A scripted pyserial-like port for byte-exact driver tests (PyMeasure's `expected_protocol` idea).

`ScriptedPort([(expected_tx, rx[, hook]), ...])`: each expected TX, once fully written, calls its
hook (if any) and releases its RX bytes to the reader. A wrong byte or a byte beyond the script
is recorded and raised; `assert_done()` re-raises it (the driver may swallow exceptions on a
stop path) and fails on unsent requests, unread replies or a partial request left over.
Reads block up to `timeout` like a real port with a read timeout.
"""

from __future__ import annotations

import threading


class ScriptedPort:
    def __init__(self, script, timeout: float = 0.01) -> None:
        self.script = list(script)
        self.timeout = timeout
        self.rx = bytearray()
        self.tx = bytearray()
        self.failures: list[str] = []
        self.closed = False
        self.cv = threading.Condition()

    def _fail(self, msg: str) -> None:
        self.failures.append(msg)
        raise AssertionError(msg)

    def write(self, data: bytes) -> int:
        with self.cv:
            self.tx += data
            while self.tx:
                if not self.script:
                    self._fail(f"unexpected bytes written: {bytes(self.tx)!r}")
                expected = self.script[0][0]
                n = min(len(expected), len(self.tx))
                if bytes(self.tx[:n]) != expected[:n]:
                    self._fail(f"wrote {bytes(self.tx)!r}, expected {expected!r}")
                if n < len(expected):
                    break
                step = self.script.pop(0)
                del self.tx[:n]
                if len(step) > 2:
                    step[2]()
                self.rx += step[1]
                self.cv.notify_all()
        return len(data)

    def read(self, size: int = 1) -> bytes:
        with self.cv:
            if not self.rx:
                self.cv.wait(self.timeout)
            out = bytes(self.rx[:size])
            del self.rx[:size]
            return out

    @property
    def in_waiting(self) -> int:
        return len(self.rx)

    def flush(self) -> None:
        pass

    def reset_input_buffer(self) -> None:
        with self.cv:
            self.rx.clear()

    def close(self) -> None:
        self.closed = True

    def assert_done(self) -> None:
        assert not self.failures, self.failures
        assert not self.script, f"scripted requests never sent: {self.script[:3]}"
        assert not self.rx, f"reply bytes never read: {bytes(self.rx)!r}"
        assert not self.tx, f"partial request left: {bytes(self.tx)!r}"
