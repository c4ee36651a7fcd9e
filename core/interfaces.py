"""The types that cross layer boundaries: measurements, the instrument interfaces, the clock.

Drivers (real or simulated) implement `PositionSource` and `TrackCommandSink`; the runner cannot
tell which it was given. Every time here is on the control clock (monotonic seconds, or virtual
seconds in a simulation); instrument epochs are mapped onto it by the driver.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, TypeVar, runtime_checkable

_T = TypeVar("_T")


def with_fast_of(cls: type[_T]) -> type[_T]:
    """Class decorator for a frozen dataclass (put it above `@dataclass(frozen=True)`): adds
    `cls.of(**fields)`, which builds the same instance as `cls(**fields)` (equal, frozen, the same
    repr and hash) in 40 % of the instructions. The dataclass's `__init__` sets each field
    through `object.__setattr__` (0.3-0.5 us a field here), and the simulated loop builds several
    such records per cycle; `of` fills the instance's dict at once. It takes every field by name
    (no defaults). Its source is generated as dataclasses generate `__init__`, with keyword-only
    parameters, so that Python's own call refuses a missing or unknown name at no cost."""
    names = list(cls.__dataclass_fields__)
    source = (f"def of(*, {', '.join(names)}):\n"
              f"    obj = new(cls)\n"
              f"    obj.__dict__.update({', '.join(f'{n}={n}' for n in names)})\n"
              f"    return obj\n")
    namespace = {"new": object.__new__, "cls": cls}
    exec(source, namespace)
    of = namespace["of"]
    of.__qualname__ = f"{cls.__qualname__}.of"  # what a TypeError names
    cls.of = staticmethod(of)
    return cls


class DozerError(Exception):
    """An error a lab user can act on; the CLI prints its message as one line."""


class ConfigError(DozerError):
    """A configuration file or value is wrong; the message names the file, key or value."""


class InstrumentError(DozerError):
    """An instrument did not answer, answered nonsense, or its port vanished."""


@with_fast_of
@dataclass(frozen=True)
class Measurement:
    """One prism position from the total station.

    t_meas_s: epoch the position refers to (instrument time mapped to the control clock).
    t_arrival_s: control-clock time the position reached the PC.
    """

    t_meas_s: float
    t_arrival_s: float
    e_m: float
    n_m: float
    h_m: float = 0.0
    instrument_time_ms: float | None = None
    rc: int = 0  # GeoCOM return code of the reading (0 = GRC_OK; other sources leave 0)
    source: str = ""


class LockState:
    LOCKED = "locked"
    PREDICTION = "prediction"
    LOST = "lost"
    UNKNOWN = "unknown"


@runtime_checkable
class PositionSource(Protocol):
    """A total station (GeoCOM, SPS930 stream) or its simulation."""

    def identity(self) -> dict:
        """Instrument name, serial number, firmware, port: recorded in the session manifest."""

    def start(self, now_s: float) -> None:
        """Acquire the prism and begin producing measurements."""

    def poll(self, now_s: float) -> list[Measurement]:
        """Measurements that arrived since the last call, oldest first. Never blocks long."""

    def lock_state(self) -> str:
        """One of the LockState values."""

    def next_arrival_hint(self, now_s: float) -> float | None:
        """Control-clock time of the next arrival if the source knows it (simulation), else None."""

    def stop(self) -> None:
        """Stop measuring and release the instrument. Safe to call twice."""


@with_fast_of
@dataclass(frozen=True)
class TrackCommand:
    """What was sent to the tracks: speeds in m/s and the voltages they map to."""

    t_s: float
    v_left_mps: float
    v_right_mps: float
    u_left_v: float
    u_right_v: float


@runtime_checkable
class TrackCommandSink(Protocol):
    """The remote-control interface box (or its simulation): sets one speed per track."""

    def identity(self) -> dict:
        ...

    def send(self, now_s: float, v_left_mps: float, v_right_mps: float) -> TrackCommand:
        """Command both tracks; returns what was applied (after the voltage map and clamping)."""

    def stop_tracks(self, now_s: float) -> None:
        """Immediate standstill. Must work in any state, including after errors."""

    def close(self) -> None:
        ...


class Clock(Protocol):
    def now(self) -> float:
        ...

    def sleep_until(self, t_s: float) -> None:
        ...


class RealClock:
    """Monotonic wall clock, optionally running `speed_factor` times faster (simulator in the TUI)."""

    def __init__(self, speed_factor: float = 1.0) -> None:
        if speed_factor <= 0:
            raise ConfigError(f"speed factor must be positive, got {speed_factor}")
        self.speed_factor = speed_factor
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) * self.speed_factor

    def sleep_until(self, t_s: float) -> None:
        wait = (t_s - self.now()) / self.speed_factor
        if wait > 0:
            time.sleep(wait)


@dataclass
class VirtualClock:
    """Simulated time that jumps to each deadline at once: batch runs go as fast as the CPU allows."""

    t_s: float = 0.0

    def now(self) -> float:
        return self.t_s

    def sleep_until(self, t_s: float) -> None:
        if t_s > self.t_s:
            self.t_s = t_s


class PacedClock:
    """Virtual time paced against the wall clock: lockstep simulation at a maximum speed factor.

    Like `VirtualClock`, the time jumps to each deadline and moves only when the loop sleeps, so
    the plant and the simulated instruments see the same times (and the run the same bytes) as
    on a virtual clock. `sleep_until` also waits until the wall clock has caught up with
    virtual seconds / `max_factor`. When the host is late it does not sleep: the run runs
    slower. A lag of more than `CATCH_UP_S` wall seconds (a busy host, a SIGSTOP ... SIGCONT)
    re-bases the pacing at the present instead of racing to catch up.

    `effective_factor`: virtual seconds per wall second over the last `WINDOW_S` wall seconds
    (None before two wake-ups). `wall_lateness_s`: per wake-up, how many wall seconds the clock
    woke after its paced target (0 when it slept), the host's share of the lateness.
    """

    CATCH_UP_S = 0.05
    WINDOW_S = 2.0

    def __init__(self, max_factor: float, wall: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if not max_factor > 0:
            raise ConfigError(f"speed factor must be positive, got {max_factor}")
        self.speed_factor = float(max_factor)
        self.t_s = 0.0
        self._wall, self._sleep = wall, sleep
        self._base = (wall(), 0.0)  # (wall, virtual) the pacing counts from
        self._recent: deque[tuple[float, float]] = deque()  # (wall, virtual) of recent wake-ups
        self.effective_factor: float | None = None
        self.wall_lateness_s: deque[float] = deque(maxlen=100_000)
        self.rebases = 0

    def now(self) -> float:
        return self.t_s

    def sleep_until(self, t_s: float) -> None:
        if t_s <= self.t_s:
            return
        wall0, virt0 = self._base
        target = wall0 + (t_s - virt0) / self.speed_factor
        w = self._wall()
        if target > w:
            self._sleep(target - w)
            self.wall_lateness_s.append(0.0)
            w = max(self._wall(), target)
        else:
            self.wall_lateness_s.append(w - target)
            if w - target > self.CATCH_UP_S:
                self._base = (w, t_s)
                self.rebases += 1
        self.t_s = t_s
        recent = self._recent
        recent.append((w, t_s))
        while len(recent) > 2 and w - recent[0][0] > self.WINDOW_S:
            recent.popleft()
        span = w - recent[0][0]
        if span > 0:
            self.effective_factor = (t_s - recent[0][1]) / span

    def interpolated_now(self) -> float:
        """Virtual time as far as the wall clock has got towards the next deadline (for a UI's
        timing only; the loop uses `now`)."""
        wall0, virt0 = self._base
        return max(self.t_s, virt0 + (self._wall() - wall0) * self.speed_factor)


@with_fast_of
@dataclass(frozen=True)
class TruthSample:
    """Simulation only: the true CG pose and prism position at a control-clock time."""

    t_s: float
    cg_e_m: float
    cg_n_m: float
    heading_rad: float
    prism_e_m: float
    prism_n_m: float


@runtime_checkable
class TruthProvider(Protocol):
    def truth(self, t_s: float) -> TruthSample:
        ...


@dataclass
class Identity:
    kind: str
    name: str = ""
    serial: str = ""
    firmware: str = ""
    port: str = ""
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        d = {"kind": self.kind, "name": self.name, "serial": self.serial,
             "firmware": self.firmware, "port": self.port}
        d.update(self.extra)
        return d
