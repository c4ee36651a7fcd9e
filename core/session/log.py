"""The project's log records (loggers `core.*` and `drivers.*`) into the record and onto the screen.

Drivers and core log through `logging` (a reader thread's "watchdog stopped the tracks", a stop
that failed). Three places take those records, each through a `LogTap`:
- an open session (`session_tap`, opened by `SessionWriter`): WARNING and above become
  `{"type": "log", "level", "source", "message", "t_s", "t_utc"}` lines of its events.jsonl,
  whatever `--log-level` says;
- the TUI's status line (the app opens a tap; it shows the newest record);
- stderr in the headless commands (`logging_shown`): one line per record, `source: level: message`.

A tap runs in the thread that logged (a reader thread, the control thread) and only hands the
record on: the session writer enqueues it, the status line stores it. Nothing waits on a disk or
a screen. A record reaches every tap open at the time: two sessions open in one process both get
it. `--log-level` (`parse_level`) chooses what is shown; a session always keeps its warnings.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from ..interfaces import ConfigError

PROJECT_LOGGERS = ("core", "drivers")
LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING,
          "error": logging.ERROR}
SESSION_LEVEL = logging.WARNING


def parse_level(text: str) -> int:
    """A `--log-level` value (debug, info, warning, error; any case) as a logging level."""
    try:
        return LEVELS[text.strip().lower()]
    except KeyError:
        raise ConfigError(f"--log-level {text!r}: choose one of {', '.join(LEVELS)}") from None


@dataclass(frozen=True)
class LogEntry:
    """One record as the project shows it: `level` in lower case, `source` the logger's name,
    `message` on one line."""

    level: str
    source: str
    message: str

    @classmethod
    def of(cls, record: logging.LogRecord) -> LogEntry:
        message = record.getMessage()
        if record.exc_info and record.exc_info[1] is not None:
            exc = record.exc_info[1]
            message = f"{message}: {type(exc).__name__}: {exc}"
        return cls(record.levelname.lower(), record.name, " / ".join(message.splitlines()))

    @property
    def severe(self) -> bool:
        return self.level in ("error", "critical")

    def line(self) -> str:
        return f"{self.source}: {self.level}: {self.message}"


class LogTap(logging.Handler):
    """Hands each record of the project's loggers at `level` or above to `deliver(entry)`, in
    the thread that logged it, from now until `close()`. `deliver` must not block; an exception
    in it is reported by logging's own error handling, never raised into the logging thread."""

    def __init__(self, deliver: Callable[[LogEntry], None], level: int = SESSION_LEVEL) -> None:
        super().__init__(level)
        self._deliver = deliver
        for name in PROJECT_LOGGERS:
            logging.getLogger(name).addHandler(self)

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self._deliver(LogEntry.of(record))
        except Exception:  # noqa: BLE001 - a logging call must never fail its caller
            self.handleError(record)

    def close(self) -> None:
        for name in PROJECT_LOGGERS:
            logging.getLogger(name).removeHandler(self)
        super().close()


def session_tap(event: Callable[..., None], clock: Callable[[], float] | None = None) -> LogTap:
    """WARNING and above as `log` events through `event` (a session writer's `event(kind, t_s,
    **fields)`, which puts them into its events.jsonl); `t_s` from `clock` (the run's control
    clock), null without one."""
    def deliver(entry: LogEntry) -> None:
        event("log", clock() if clock is not None else None, level=entry.level,
              source=entry.source, message=entry.message)

    return LogTap(deliver, SESSION_LEVEL)


class _StderrLines(logging.Handler):
    """One line per record on the stderr of the moment (a test's redirection included)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            print(LogEntry.of(record).line(), file=sys.stderr, flush=True)
        except Exception:  # noqa: BLE001
            self.handleError(record)


@contextlib.contextmanager
def logging_shown(level: int = logging.WARNING, to_stderr: bool = True) -> Iterator[None]:
    """For the duration: the project's loggers pass records at `level` and above (and always
    WARNING and above, which sessions keep); with `to_stderr`, each record at `level` or above is
    one line on stderr. The loggers' levels and handlers are as before afterwards."""
    loggers = [logging.getLogger(name) for name in PROJECT_LOGGERS]
    before = [logger.level for logger in loggers]
    handler = _StderrLines(level) if to_stderr else None
    for logger in loggers:
        logger.setLevel(min(level, SESSION_LEVEL))
        if handler is not None:
            logger.addHandler(handler)
    try:
        yield
    finally:
        for logger, old in zip(loggers, before):
            logger.setLevel(old)
            if handler is not None:
                logger.removeHandler(handler)
