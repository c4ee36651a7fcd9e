"""What the control loop hands out: how a run ended (`Stop`, `RunResult`) and what a UI shows of
a lap run (`RunnerSnapshot`)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Stop:
    """The end of a run: its status (completed / stopped / aborted), the reason the session
    records, and the name of the guard or end condition that ended it (for a reader and tests)."""

    status: str
    reason: str
    guard: str = ""


@dataclass(frozen=True)
class RunnerSnapshot:
    """What the UI shows; an immutable copy taken under the runner's lock."""

    t_s: float
    phase: str  # idle / running / stopping / completed / aborted
    lap: int
    laps_total: int
    segment: str
    station_m: float
    lat_dev_mm: float
    p: float
    v_left_mps: float
    v_right_mps: float
    meas_rate_hz: float
    meas_age_s: float
    lock_state: str
    filter_enabled: bool
    precontrol: bool
    clipped: bool
    lap_rms_mm: dict
    warnings: tuple[str, ...]
    reason: str
    path_e: tuple[float, ...] = ()
    path_n: tuple[float, ...] = ()
    dev_t: tuple[float, ...] = ()
    dev_mm: tuple[float, ...] = ()
    dozer_pose: tuple[float, float, float] | None = None
    effective_factor: float | None = None  # paced simulation: virtual s per wall s, recent
    speed_factor: float | None = None  # paced simulation: the maximum
    late_s: float = 0.0  # lateness of the last cycle's wake-up (real time), control-clock s
    late_cycles: int = 0  # cycles that woke more than half a measurement period late
    lap_rms_lap: int = 0  # the lap `lap_rms_mm` sums (Table 2's rows of that lap)
    lap_rms_finished: bool = False  # True: that lap is done (the run's last), not in progress


@dataclass
class RunResult:
    status: str  # completed / stopped / aborted
    reason: str
    laps_completed: int  # laps, or drives for a calibration
    cycles: int
    sim_time_s: float
    cycle_compute_s: list[float] = field(default_factory=list)
    lateness_s: list[float] = field(default_factory=list)
    guard: str = ""  # the guard or end condition that ended the run ("" after an exception)
