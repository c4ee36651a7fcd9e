"""Typed messages that cross from worker threads (and between screens) to the app.

Threads only ever `post_message` these (non-blocking); the control loop posts nothing at all: the
app polls `Runner.snapshot()` and notices the end of a run itself.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from textual.message import Message

if TYPE_CHECKING:
    from core.calibration import Calibration
    from core.session import Session
    from dozer_tui.services import RepositionRequest


@dataclass
class RunStarted(Message):
    """The session folder exists, the instruments are open and the control thread runs."""

    session_path: Path


@dataclass
class RunFailedToStart(Message):
    reason: str


@dataclass
class RunFinished(Message):
    """The runner closed its session (completed or aborted)."""

    status: str
    reason: str
    session_path: Path
    laps_completed: int


@dataclass
class ConnectionTested(Message):
    """Result of the Connect screen's test: identity lines, or what went wrong in plain words."""

    ok: bool
    lines: list[str] = field(default_factory=list)


@dataclass
class SessionLoaded(Message):
    """A session read from disk for the Summary screen (core.session.Session), or an error."""

    path: Path
    session: Session | None
    error: str = ""


@dataclass
class ReportWritten(Message):
    """`dozer-tui sessions report` run from the Summary: the report.md written, or an error."""

    path: Path | None
    error: str = ""


@dataclass
class ComparisonLoaded(Message):
    """Summaries of several sessions for the Table 3 comparison: label -> summary dict."""

    summaries: dict
    errors: list[str] = field(default_factory=list)


@dataclass
class CalibrationProgress(Message):
    """One progress dict of `core.calibration.drives.run_calibration` (throttled to ~5 a second;
    every fitted drive, the ones with a "result", is posted)."""

    info: dict


@dataclass
class CalibrationFinished(Message):
    """The calibration job ended: the fitted calibration, or why not (tracks are stopped)."""

    calibration: Calibration | None
    error: str = ""
    aborted: bool = False


@dataclass
class RepositionRequested(Message):
    """The calibration job waits until the operator has put the dozer at `request.pose`."""

    request: RepositionRequest


@dataclass
class CalibrationSaved(Message):
    """Accepted and written to the library (json + png), or why saving failed."""

    calibration: Calibration | None
    path: Path | None
    error: str = ""
