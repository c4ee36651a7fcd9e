"""Simulated instruments on top of the plant: same interfaces as the real drivers.

`SimulatedTotalStation` measures the true prism at its own epochs (rate), with polar noise
(radial along the line of sight, tangential across it), outliers, dropouts, optional lock-loss
episodes, and a latency with jitter between the measurement epoch and its arrival at the PC.
Fault injection: `lock_lost_at_s` (the prism lost for good from then) and `frozen_at_s` (from then,
for `frozen_duration_s` or for good, every position repeats the last one measured before).
`SimulatedRemoteControl` maps track speeds to voltages like the real interface box and hands
the speeds those voltages stand for to the plant. `simulated_rig` builds a plant with both.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from core.config import Config, TotalStationConfig, VoltageConfig
from core.interfaces import Identity, LockState, Measurement, TrackCommand
from core.plant import Plant


class SimulatedTotalStation:
    """PositionSource over the plant. Deterministic for a given seed."""

    def __init__(self, plant: Plant, cfg: TotalStationConfig, seed: int = 0) -> None:
        self.plant = plant
        self.cfg = cfg
        self._rng = np.random.default_rng(np.random.SeedSequence([seed, 202]))
        self._period = 1.0 / cfg.rate_hz
        self._pending: deque[tuple[float, float]] = deque()  # (t_meas, t_arrival), by arrival
        self._next_epoch: float | None = None
        self._lock_until = -math.inf
        self._next_lock_loss = math.inf
        self._running = False
        self._last_arrival = -math.inf
        self._normals: list = []
        self._uniforms: list = []
        self._draw_pos = 0
        self._frozen: Measurement | None = None

    def identity(self) -> dict:
        c = self.cfg
        return Identity(kind="simulated-total-station", name="software simulator",
                        extra={"station_e_m": c.station_e_m, "station_n_m": c.station_n_m,
                               "rate_hz": c.rate_hz, "latency_s": c.latency_s}).as_dict()

    def start(self, now_s: float) -> None:
        self._running = True
        self._next_epoch = now_s + self._period
        self._next_lock_loss = self._draw_lock_loss(now_s)

    def _draw_lock_loss(self, after_s: float) -> float:
        rate = self.cfg.lock_loss_per_min / 60.0
        if rate <= 0:
            return math.inf
        return after_s + float(self._rng.exponential(1.0 / rate))

    def _schedule(self, until_s: float) -> None:
        """Create the epochs (and their arrival times) up to `until_s`."""
        c = self.cfg
        while self._next_epoch is not None and self._next_epoch <= until_s:
            t = self._next_epoch
            self._next_epoch = t + self._period
            if t >= self._next_lock_loss:
                self._lock_until = t + c.lock_loss_duration_s
                self._next_lock_loss = self._draw_lock_loss(self._lock_until)
            if t < self._lock_until or self._lost_for_good(t):
                continue
            if self._rng.random() < c.dropout_prob:
                continue
            # Generator.uniform(lo, hi) computes lo + (hi - lo) * random(): the same bits from
            # the same stream, at a third of the cost of its argument handling
            lo, hi = -c.latency_jitter_s, c.latency_jitter_s
            jitter = lo + (hi - lo) * self._rng.random()
            arrival = max(t, t + c.latency_s + jitter, self._last_arrival)  # a serial line keeps order
            self._last_arrival = arrival
            self._pending.append((t, arrival))

    def poll(self, now_s: float) -> list[Measurement]:
        if not self._running:
            return []
        self._schedule(now_s)
        out: list[Measurement] = []
        while self._pending and self._pending[0][1] <= now_s:
            t_meas, t_arr = self._pending.popleft()
            out.append(self._measure(t_meas, t_arr))
        return out

    def _lost_for_good(self, t_s: float) -> bool:
        return 0 <= self.cfg.lock_lost_at_s <= t_s

    def _is_frozen(self, t_s: float) -> bool:
        c = self.cfg
        return 0 <= c.frozen_at_s <= t_s and (c.frozen_duration_s <= 0
                                              or t_s < c.frozen_at_s + c.frozen_duration_s)

    def _measure(self, t_meas: float, t_arr: float) -> Measurement:
        m = self._measure_true(t_meas, t_arr)
        if not self._is_frozen(t_meas):
            self._frozen = m
            return m
        if self._frozen is None:
            self._frozen = m
        f = self._frozen
        return Measurement.of(t_meas_s=t_meas, t_arrival_s=t_arr, e_m=f.e_m, n_m=f.n_m, h_m=f.h_m,
                              instrument_time_ms=m.instrument_time_ms, rc=m.rc, source=m.source)

    def _measure_true(self, t_meas: float, t_arr: float) -> Measurement:
        c = self.cfg
        e, n = self.plant.prism_at(t_meas)
        de, dn = e - c.station_e_m, n - c.station_n_m
        dist = math.hypot(de, dn) or 1.0
        ux, uy = de / dist, dn / dist  # line of sight; (-uy, ux) across it
        (z_r, z_t), (u_out, u_ang) = self._draws()
        r_err, t_err = z_r * c.sigma_radial_m, z_t * c.sigma_tangential_m
        e_m = e + r_err * ux + t_err * -uy
        n_m = n + r_err * uy + t_err * ux
        if u_out < c.outlier_prob:
            ang = 2 * math.pi * u_ang
            e_m += c.outlier_size_m * math.cos(ang)
            n_m += c.outlier_size_m * math.sin(ang)
        return Measurement.of(t_meas_s=t_meas, t_arrival_s=t_arr, e_m=e_m, n_m=n_m,
                              h_m=c.station_h_m, instrument_time_ms=round(t_meas * 1000.0, 3),
                              rc=1284, source="sim")

    def _draws(self) -> tuple[list[float], list[float]]:
        """Two normals and two uniforms per measurement, drawn in blocks (numpy calls are slow)."""
        if self._draw_pos >= len(self._normals):
            self._normals = self._rng.standard_normal((1024, 2)).tolist()
            self._uniforms = self._rng.random((1024, 2)).tolist()
            self._draw_pos = 0
        i = self._draw_pos
        self._draw_pos += 1
        return self._normals[i], self._uniforms[i]

    def lock_state(self) -> str:
        if not self._running:
            return LockState.UNKNOWN
        t = self.plant.t_s
        return LockState.LOST if t < self._lock_until or self._lost_for_good(t) else LockState.LOCKED

    def next_arrival_hint(self, now_s: float) -> float | None:
        if not self._running:
            return None
        self._schedule(now_s + 2.0)
        if self._pending:
            return self._pending[0][1]
        return self._next_epoch

    def stop(self) -> None:
        self._running = False
        self._pending.clear()


class SimulatedRemoteControl:
    """TrackCommandSink over the plant, with the interface box's voltage map."""

    def __init__(self, plant: Plant, voltage: VoltageConfig, max_track_speed_mps: float) -> None:
        self.plant = plant
        self.voltage = voltage
        self.vmax = max_track_speed_mps
        self.stopped = False

    def identity(self) -> dict:
        return Identity(kind="simulated-interface-box", name="software simulator").as_dict()

    def send(self, now_s: float, v_left_mps: float, v_right_mps: float) -> TrackCommand:
        u_l = self.voltage.left.volts(v_left_mps)
        u_r = self.voltage.right.volts(v_right_mps)
        self.plant.command(now_s, self.voltage.left.speed(u_l), self.voltage.right.speed(u_r))
        self.stopped = False
        return TrackCommand.of(t_s=now_s, v_left_mps=v_left_mps, v_right_mps=v_right_mps,
                               u_left_v=u_l, u_right_v=u_r)

    def stop_tracks(self, now_s: float) -> None:
        self.plant.command(now_s, 0.0, 0.0)
        self.stopped = True

    def close(self) -> None:
        pass


def simulated_rig(cfg: Config, start_pose: tuple[float, float, float], seed: int,
                  t0_s: float = 0.0) -> tuple[Plant, SimulatedTotalStation, SimulatedRemoteControl]:
    """A fresh plant at `start_pose` (CG E [m], N [m], heading [rad]) from time `t0_s` [s], with
    its simulated total station and interface box; plant and station share `seed`."""
    plant = Plant(cfg.plant, start_pose, seed=seed, t0_s=t0_s)
    source = SimulatedTotalStation(plant, cfg.total_station, seed=seed)
    sink = SimulatedRemoteControl(plant, cfg.voltage, cfg.vehicle.max_track_speed_mps)
    return plant, source, sink
