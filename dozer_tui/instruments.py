"""The instruments of a lap session, one factory for each: the simulated rig, or the real
total-station driver (GeoCOM or SPS930) and the interface box, and the connection check of the
Connect screen. Imports no textual.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from core.config import Config
from core.interfaces import Clock, ConfigError, PositionSource, TrackCommandSink
from core.plant import Plant
from drivers.geocom import GeoComSetup, GeoComTotalStation
from drivers.interface_box import InterfaceBox
from drivers.simulated import simulated_rig
from drivers.sps930 import Sps930Settings, Sps930Stream

from .options import RunOptions, Setup


@dataclass
class Instruments:
    source: PositionSource
    sink: TrackCommandSink
    truth: Plant | None = None  # the simulator's plant: the true path beside the measured one
    local: bool = False  # reports in the trajectory's local frame (the simulator), not the file's
    raw_logs: list[str] = field(default_factory=list)
    closers: list[Callable[[], None]] = field(default_factory=list)

    def close(self) -> None:
        for close in self.closers:
            try:
                close()
            except Exception:
                pass


def open_total_station(kind: str, port: str, cfg: Config, baud: int | None,
                       clock: Callable[[], float], raw_log_path: str | None = None) -> PositionSource:
    """The real total-station driver `kind` ("geocom" or "sps930") on `port`, set up from `cfg`."""
    ts = cfg.total_station
    if kind == "geocom":
        kwargs = {"baud": baud} if baud else {}
        gsetup = GeoComSetup(station=(ts.station_e_m, ts.station_n_m, ts.station_h_m, 0.0))
        return GeoComTotalStation(port, setup=gsetup, clock=clock, raw_log_path=raw_log_path,
                                  **kwargs)
    sp = cfg.sps930
    settings = Sps930Settings(
        record_format=sp.record_format, angle_unit=sp.angle_unit,
        station_e_m=ts.station_e_m, station_n_m=ts.station_n_m, station_h_m=ts.station_h_m,
        instrument_height_m=sp.instrument_height_m, reflector_height_m=sp.reflector_height_m,
        orientation_rad=sp.orientation_rad, time_label=sp.time_label or None,
        time_format=sp.time_format, latency_s=sp.latency_s, lost_after_s=sp.lost_after_s)
    return Sps930Stream(port, settings, baud=baud or sp.baud, clock=clock, raw_log_path=raw_log_path)


def open_box(port: str, cfg: Config, clock: Callable[[], float],
             raw_log_path: str | None = None) -> InterfaceBox:
    """The interface-box driver on `port`, with the configured voltage map."""
    return InterfaceBox(port, voltage=cfg.voltage, clock=clock, raw_log_path=raw_log_path)


def start_pose(setup: Setup) -> tuple[float, float, float]:
    """CG pose that puts the guided point on the trajectory's start, facing along it, in the
    trajectory's local frame (where the simulator runs)."""
    e, n, heading = setup.trajectory.to_local().start_pose()
    d = setup.cfg.plant.prism_offset_m if setup.trajectory.guided_point == "prism" else 0.0
    return Plant.start_pose_for_prism(e, n, heading, d)


def open_instruments(setup: Setup, clock: Clock, session_path: Path | None = None) -> Instruments:
    """The simulated rig, or the real drivers (their raw line logs in `session_path` if given)."""
    cfg = setup.cfg
    if setup.simulated and setup.box_port is None:
        plant, source, sink = simulated_rig(cfg, start_pose(setup), cfg.run.seed, t0_s=clock.now())
        return Instruments(source, sink, truth=plant, local=True)
    kind, _, port = setup.total_station.partition(":")
    if kind == "sim":
        raise ConfigError("the simulator drives its own simulated interface box: leave out --box, "
                          "or give a real total station with --total-station geocom:PORT")
    if kind not in ("geocom", "sps930") or not port:
        raise ConfigError(f"--total-station must be 'sim', 'geocom:PORT' or 'sps930:PORT', "
                          f"got '{setup.total_station}'")
    if setup.box_port is None:
        raise ConfigError("real instruments need the interface box port too: --box PORT")
    ts_log = str(session_path / "total_station_raw.log") if session_path else None
    box_log = str(session_path / "rc_box_raw.log") if session_path else None
    box = open_box(setup.box_port, cfg, clock.now, box_log)
    try:
        source = open_total_station(kind, port, cfg, setup.baud, clock.now, ts_log)
    except Exception:
        box.close()
        raise
    return Instruments(source, box, raw_logs=[path for path in (ts_log, box_log) if path],
                       closers=[box.close])


def check_connection(options: RunOptions, listen_s: float = 2.0) -> tuple[bool, list[str]]:
    """Open the chosen real drivers, report what they say (identity, lock, position rate), close
    them. Blocks for seconds: call it from a worker thread. Returns (all ok, lines)."""
    if not options.ts_port:
        return False, ["no total-station port chosen: pick one from the list or type a path "
                       "or URL (e.g. /dev/ttyUSB0, socket://host:port)"]
    cfg = options.to_config()
    lines: list[str] = []
    ok = True
    ts = None
    try:
        ts = open_total_station(options.source, options.ts_port, cfg, options.baud, time.monotonic)
        ident = ts.identity()
        lines.append("total station: " + ", ".join(f"{k} {v}" for k, v in ident.items()
                                                   if v not in ("", None)))
        ts.start(time.monotonic())  # blocks until the prism is locked
        t0 = time.monotonic()
        n = 0
        t_end = time.monotonic() + listen_s
        while time.monotonic() < t_end:
            n += len(ts.poll(time.monotonic()))
            time.sleep(0.02)  # a poll cadence, not a synchronisation
        span = time.monotonic() - t0
        lines.append(f"lock: {ts.lock_state()}; {n} positions in {span:.1f} s after the lock = "
                     f"{n / span:.1f} Hz")
    except Exception as exc:
        ok = False
        lines.append(f"total station on {options.ts_port}: {exc}")
        lines.append("check: cable and port name, baud rate (GeoCOM default 19200), the "
                     "instrument is on and in GeoCOM/online mode, the prism is in view")
    finally:
        if ts is not None:
            try:
                ts.stop()
            except Exception:
                pass
    if not options.box_port:
        lines.append("interface box: no port chosen")
        return False, lines
    box = None
    try:
        box = open_box(options.box_port, cfg, time.monotonic).open()
        ident = box.identity()
        lines.append("interface box: " + ", ".join(f"{k} {v}" for k, v in ident.items()
                                                   if v not in ("", None)))
    except Exception as exc:
        ok = False
        lines.append(f"interface box on {options.box_port}: {exc}")
        lines.append("check: the box is powered, its USB cable, and the port name")
    finally:
        if box is not None:
            try:
                box.close()
            except Exception:
                pass
    return ok, lines
