"""The control loop and the lap run.

Rooms: `loop` (`ControlLoop`: the one loop every run goes round, its loop guards and its safe
stop), `guards` (each stop check with its reason), `laps` (`Runner`: the lap run's cycle in named
stages), `envelope` (the lap run's safety limits), `curvature` (the curvature table of the
cycle's fast path), `records` (`Stop`, `RunResult`, `RunnerSnapshot`), `plan` (a lap run's settings resolved once:
guided point, calibration, columns). A calibration's drives
are the other run kind: `core.calibration.procedure`.
"""

from .curvature import CurvatureLookup
from .envelope import Envelope
from .laps import Runner
from .loop import ControlLoop, StopRequested
from .plan import LapRunPlan, plan_lap_run
from .records import RunnerSnapshot, RunResult, Stop

__all__ = ["ControlLoop", "CurvatureLookup", "Envelope", "LapRunPlan", "RunResult", "Runner",
           "RunnerSnapshot", "Stop", "StopRequested", "plan_lap_run"]
