"""The control loop and the lap run.

Rooms: `loop` (`ControlLoop`: the one loop every run goes round, its loop guards and its safe
stop), `guards` (each stop check with its reason), `laps` (`Runner`: the lap run's cycle in named
stages), `envelope` (the lap run's safety limits), `curvature` (the curvature table of the
cycle's fast path), `records` (`Stop`, `RunResult`, `RunnerSnapshot`). A calibration's drives
are the other run kind: `core.calibration.procedure`.
"""

from .curvature import CurvatureLookup
from .envelope import Envelope
from .laps import Runner
from .loop import ControlLoop, StopRequested
from .records import RunnerSnapshot, RunResult, Stop

__all__ = ["ControlLoop", "CurvatureLookup", "Envelope", "RunResult", "Runner", "RunnerSnapshot",
           "Stop", "StopRequested"]
