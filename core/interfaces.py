"""The types that cross layer boundaries: measurements, the instrument interfaces, the clock.

Drivers (real or simulated) implement `PositionSource` and `TrackCommandSink`; the runner cannot
tell which it was given. Every time here is on the control clock (monotonic seconds, or virtual
seconds in a simulation); instrument epochs are mapped onto it by the driver.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable


class DozerError(Exception):
    """An error a lab user can act on; the CLI prints its message as one line."""


class ConfigError(DozerError):
    """A configuration file or value is wrong; the message names the file, key or value."""


class InstrumentError(DozerError):
    """An instrument did not answer, answered nonsense, or its port vanished."""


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
