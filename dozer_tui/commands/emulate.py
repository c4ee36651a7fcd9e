"""`dozer-tui emulate box | sps930 | geocom | lab`: the instruments' wire protocols on a pseudo-terminal.

Each prints its port(s) on stdout first (flushed; `port: <path>` for a single device); point the
real driver (or a terminal program) at that path. Runs until SIGINT/SIGTERM or --seconds.
`emulate rc` is the old name of `emulate box`. No textual here.
"""

from __future__ import annotations

import gc
import os
import select
import signal
import sys
import threading
import time
from collections.abc import Callable

from core.config import Config, TotalStationConfig, build_config
from core.interfaces import ConfigError
from core.plant import Plant
from core.trajectory import load_trajectory
from core.trajectory.transform import for_run
from drivers.geocom_emulator import serve_on_pty as serve_geocom_on_pty
from drivers.interface_box_emulator import InterfaceBoxEmulator
from drivers.lab_emulator import EmulatedLab
from drivers.prism_paths import circle_path, hold_until_locked, scripted_path
from drivers.sps930 import Sps930Settings
from drivers.sps930_emulator import Sps930Emulator

from ..options import bounded

SPS930_CIRCLE_M = dict(center_e_m=0.0, center_n_m=0.7638,  # on the oval's axis, 3 m from the
                       radius_m=1.0, speed_mps=0.10, h_m=0.05)  # default station
SPS930_PATH = circle_path(**SPS930_CIRCLE_M)  # the prism the `emulate sps930` stream describes


def register(subparsers) -> None:
    parser = subparsers.add_parser("emulate", help="run an instrument emulator on a pty",
                                   description="Wire-protocol emulators on a pseudo-terminal, "
                                               "for trying the drivers without hardware.")
    sub = parser.add_subparsers(dest="emulate_command", metavar="DEVICE", required=True)

    p = sub.add_parser("box", aliases=["rc"],
                       help="the remote-control interface box, driving the plant simulator",
                       description="The interface box of docs/rc-box-protocol.md on a pty. Applied "
                                   "voltages drive the plant simulator; one status line a second.")
    p.add_argument("--baud", type=bounded("--baud", int), default=115200, help="simulated wire speed (default 115200)")
    p.add_argument("--watchdog-ms", type=bounded("--watchdog-ms", int), default=300, metavar="MS",
                   help="box watchdog at power-up (default 300)")
    p.add_argument("--config", metavar="FILE", help="TOML config for the voltage map and the plant")
    p.add_argument("--seconds", type=bounded("--seconds"), metavar="S", help="stop after S seconds")
    p.set_defaults(func=_box)

    p = sub.add_parser("sps930", help="a Trimble controller streaming SPS930 records",
                       description="GDM-label records (drivers/sps930.py) of a prism going round "
                                   f"a {SPS930_CIRCLE_M['radius_m']} m circle at "
                                   f"{SPS930_CIRCLE_M['speed_mps']} m/s.")
    p.add_argument("--baud", type=bounded("--baud", int), default=38400, help="controller output baud (default 38400)")
    p.add_argument("--rate", type=bounded("--rate"), default=10.0, metavar="HZ", help="records per second (10)")
    p.add_argument("--format", choices=("xyz", "havasd"), default="xyz", help="record format")
    p.add_argument("--angle-unit", choices=("deg", "gon"), default="deg", help="HAVASD angle unit")
    p.add_argument("--time-label", type=bounded("--time-label", int), metavar="N",
                   help="also send the time under label N")
    p.add_argument("--seconds", type=bounded("--seconds"), metavar="S", help="stop after S seconds")
    p.set_defaults(func=_sps930)

    p = sub.add_parser("geocom", help="a Leica total station speaking GeoCOM",
                       description="GeoCOM ASCII (docs/geocom.md) on a pty; the prism stands at "
                                   "the path's start until the first lock, then moves along it.")
    p.add_argument("--profile", choices=("tcrp1201", "ts30"), default="tcrp1201")
    p.add_argument("--baud", type=bounded("--baud", int), default=19200, help="simulated wire speed (default 19200)")
    p.add_argument("--path", choices=("circle", "line"), default="circle",
                   help="scripted prism path (default circle)")
    p.add_argument("--seconds", type=bounded("--seconds"), metavar="S", help="stop after S seconds")
    p.set_defaults(func=_geocom)

    p = sub.add_parser("lab", help="GeoCOM total station + interface box around one simulated "
                                   "dozer (hardware-in-the-loop rehearsal)")
    p.add_argument("--profile", choices=("tcrp1201", "ts30"), default="tcrp1201")
    p.add_argument("--baud", type=bounded("--baud", int), default=115200)
    p.add_argument("--trajectory", help="where the dozer starts (default: the config's, oval)")
    p.add_argument("--sim-profile", choices=("nominal", "stress"))
    p.add_argument("--seed", type=int)
    p.add_argument("--config", metavar="FILE.toml")
    p.add_argument("--instrument-model", choices=("profile", "leica"), default="profile",
                   help="measure as the simulator profile says (default) or as the Leica profile")
    p.add_argument("--seconds", type=bounded("--seconds"), default=0.0, help="stop after this long (0: until ^C)")
    p.set_defaults(func=_lab)


def serve_until_stopped(seconds: float | None, status: Callable[[], None] | None = None,
                        every_s: float = 1.0) -> None:
    """Block until SIGINT/SIGTERM (handlers installed from the main thread only, and restored)
    or until `seconds` have passed (None: no limit); call `status()` every `every_s` meanwhile.

    Idle, it sleeps in select() on a pipe: the signal handler only writes a byte to it. (A
    handler that set a threading.Event could wait forever for the Event's lock, held by the
    very wait it interrupted.)"""
    stopped: list[int] = []
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)

    def on_signal(signum, frame) -> None:
        stopped.append(signum)
        try:
            os.write(wake_w, b"x")
        except OSError:
            pass  # the pipe is full: a byte is already waiting

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    try:
        t0 = time.monotonic()
        deadline = None if seconds is None else t0 + seconds
        next_status = t0 + every_s if status is not None else None
        while not stopped:
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            if next_status is not None and now >= next_status:
                status()
                next_status = max(next_status + every_s, now)
            wakes = [t for t in (next_status, deadline) if t is not None]
            select.select([wake_r], [], [], max(0.0, min(wakes) - now) if wakes else None)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        os.close(wake_r)
        os.close(wake_w)


def serve_then_close(device, seconds: float | None,
                     status: Callable[[], None] | None = None) -> None:
    """`serve_until_stopped`, then close `device` (an emulator or the lab)."""
    try:
        serve_until_stopped(seconds, status)
    finally:
        device.close()
        # the process ends now: frozen, numpy's, scipy's and matplotlib's objects are not walked
        # by the collections at exit (0.5 s of the second an emulator has to leave in)
        gc.freeze()


def _box(args) -> int:
    cfg = build_config(config_file=args.config) if args.config else Config()
    t0 = time.monotonic()

    def clock() -> float:
        return time.monotonic() - t0

    plant = Plant(cfg.plant, start_pose=(0.0, 0.0, 0.0), seed=0)
    last = [0.0, 0.0]

    def apply(t_s: float, v_left_mps: float, v_right_mps: float) -> None:
        last[:] = [v_left_mps, v_right_mps]
        plant.command(t_s, v_left_mps, v_right_mps)

    emu = InterfaceBoxEmulator(cfg.voltage, apply, args.watchdog_ms, clock=clock,
                               simulate_wire_s_per_byte=10.0 / args.baud)
    path = emu.serve_pty()
    print(f"port: {path}", flush=True)
    print(f"interface box emulator at {args.baud} baud, watchdog {args.watchdog_ms} ms, "
          "plant simulator; Ctrl-C to stop", file=sys.stderr, flush=True)

    def status() -> None:
        t = clock()
        u_l, u_r = emu.outputs()
        plant.advance_to(t)
        e, n = plant.prism_at(t)
        print(f"t={t:7.1f} s  u={u_l:.3f}/{u_r:.3f} V  v={last[0]:.4f}/{last[1]:.4f} m/s  "
              f"{'STANDSTILL' if emu.at_standstill else 'driving   '}  "
              f"watchdog trips {emu.watchdog_trips}  frames {emu.frames_ok} ok/{emu.frames_bad} bad"
              f"  prism E {e:.3f} N {n:.3f} m", flush=True)

    serve_then_close(emu, args.seconds, status)
    return 0


def _sps930(args) -> int:
    if not args.rate > 0:
        raise ConfigError(f"--rate must be positive, got {args.rate}")
    ts = TotalStationConfig()
    settings = Sps930Settings(record_format=args.format, angle_unit=args.angle_unit,
                              station_e_m=ts.station_e_m, station_n_m=ts.station_n_m,
                              station_h_m=ts.station_h_m, time_label=args.time_label)
    t0 = time.monotonic()
    emu = Sps930Emulator(lambda t: SPS930_PATH(t - t0), settings, rate_hz=args.rate)
    path = emu.serve_pty()
    print(f"port: {path}", flush=True)
    where = (f"; station E {ts.station_e_m} N {ts.station_n_m} H {ts.station_h_m} m, "
             f"HA 0 = grid north, {args.angle_unit}" if args.format == "havasd" else "")
    print(f"SPS930 stream emulator: {args.format} at {args.rate:g} Hz{where}; Ctrl-C to stop",
          file=sys.stderr, flush=True)

    def status() -> None:
        e, n, h = SPS930_PATH(time.monotonic() - t0)
        print(f"t={time.monotonic() - t0:7.1f} s  records {emu.records_sent}  "
              f"prism E {e:.3f} N {n:.3f} H {h:.3f} m", flush=True)

    serve_then_close(emu, args.seconds, status)
    return 0


def _geocom(args) -> int:
    emu, path = serve_geocom_on_pty(args.profile, args.baud, None)
    emu.prism_at = hold_until_locked(emu, scripted_path(args.path))
    print(f"port: {path}", flush=True)
    print(f"GeoCOM emulator {emu.profile.instrument_name} at {args.baud} baud (wire time "
          "simulated); Ctrl-C to stop", file=sys.stderr, flush=True)
    serve_then_close(emu, args.seconds)
    return 0


def _lab(args) -> int:
    cfg = build_config(profile=args.sim_profile, config_file=args.config,
                       overrides={"run": {"seed": args.seed}} if args.seed is not None else None)
    traj = for_run(load_trajectory(args.trajectory or cfg.run.trajectory), cfg)  # as a run places it
    e, n, heading = traj.start_pose()
    start = Plant.start_pose_for_prism(e, n, heading, cfg.plant.prism_offset_m)
    lab = EmulatedLab(cfg, start, profile=args.profile, baud=args.baud,
                      instrument_model=args.instrument_model)
    print(f"total station (GeoCOM {args.profile}, {args.baud} baud): {lab.geocom_port}", flush=True)
    print(f"interface box: {lab.box_port}", flush=True)
    print(f"run: dozer-tui --batch --total-station geocom:{lab.geocom_port} --box {lab.box_port} "
          f"--baud {args.baud} --trajectory {traj.name}", flush=True)
    serve_then_close(lab, args.seconds or None)
    return 0
