"""`dozer-tui emulate rc | sps930 | geocom`: the instruments' wire protocols on a pseudo-terminal.

Each prints `port: <path>` (flushed) on stdout first; point the real driver (or a terminal program)
at that path. Runs until SIGINT/SIGTERM or --seconds. No textual here.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time

CIRCLE_CENTRE_EN_M = (0.0, 0.7638)  # on the oval's axis, 3 m from the default station
CIRCLE_RADIUS_M = 1.0
CIRCLE_SPEED_MPS = 0.10
PRISM_H_M = 0.05


def register(subparsers) -> None:
    parser = subparsers.add_parser("emulate", help="run an instrument emulator on a pty",
                                   description="Wire-protocol emulators on a pseudo-terminal, "
                                               "for trying the drivers without hardware.")
    sub = parser.add_subparsers(dest="emulate_command", metavar="DEVICE", required=True)

    p = sub.add_parser("rc", help="the remote-control interface box, driving the plant simulator",
                       description="The interface box of docs/rc-box-protocol.md on a pty. Applied "
                                   "voltages drive the plant simulator; one status line a second.")
    p.add_argument("--baud", type=int, default=115200, help="simulated wire speed (default 115200)")
    p.add_argument("--watchdog-ms", type=int, default=300, metavar="MS",
                   help="box watchdog at power-up (default 300)")
    p.add_argument("--config", metavar="FILE", help="TOML config for the voltage map and the plant")
    p.add_argument("--seconds", type=float, metavar="S", help="stop after S seconds")
    p.set_defaults(func=_rc)

    p = sub.add_parser("sps930", help="a Trimble controller streaming SPS930 records",
                       description="GDM-label records (drivers/sps930.py) of a prism going round "
                                   f"a {CIRCLE_RADIUS_M} m circle at {CIRCLE_SPEED_MPS} m/s.")
    p.add_argument("--baud", type=int, default=38400, help="controller output baud (default 38400)")
    p.add_argument("--rate", type=float, default=10.0, metavar="HZ", help="records per second (10)")
    p.add_argument("--format", choices=("xyz", "havasd"), default="xyz", help="record format")
    p.add_argument("--angle-unit", choices=("deg", "gon"), default="deg", help="HAVASD angle unit")
    p.add_argument("--time-label", type=int, metavar="N", help="also send the time under label N")
    p.add_argument("--seconds", type=float, metavar="S", help="stop after S seconds")
    p.set_defaults(func=_sps930)

    p = sub.add_parser("geocom", help="a Leica total station speaking GeoCOM",
                       description="GeoCOM ASCII (protocols/geocom.md section 7) on a pty.")
    p.add_argument("--profile", choices=("tcrp1201", "ts30"), default="tcrp1201")
    p.add_argument("--baud", type=int, default=19200, help="simulated wire speed (default 19200)")
    p.add_argument("--seconds", type=float, metavar="S", help="stop after S seconds")
    p.set_defaults(func=_geocom)

    p = sub.add_parser("lab", help="GeoCOM total station + interface box around one simulated "
                                   "dozer (hardware-in-the-loop rehearsal)")
    p.add_argument("--profile", choices=("tcrp1201", "ts30"), default="tcrp1201")
    p.add_argument("--baud", type=int, default=115200)
    p.add_argument("--trajectory", help="where the dozer starts (default: the config's, oval)")
    p.add_argument("--sim-profile", choices=("nominal", "stress"))
    p.add_argument("--seed", type=int)
    p.add_argument("--config", metavar="FILE.toml")
    p.add_argument("--instrument-model", choices=("profile", "leica"), default="profile",
                   help="measure as the simulator profile says (default) or as the Leica profile")
    p.add_argument("--seconds", type=float, default=0.0, help="stop after this long (0: until ^C)")
    p.set_defaults(func=_lab)


def _run_until_stopped(seconds: float | None, every_s: float, status) -> None:
    """Call `status()` every `every_s` until SIGINT/SIGTERM or `seconds` have passed."""
    stop = threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda signum, frame: stop.set())
    try:
        t0 = time.monotonic()
        deadline = None if seconds is None else t0 + seconds
        next_status = t0 + every_s
        while not stop.is_set():
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            if now >= next_status:
                status()
                next_status += every_s
            wake = next_status if deadline is None else min(next_status, deadline)
            stop.wait(max(0.0, wake - time.monotonic()))
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _rc(args) -> int:
    from core.config import Config, build_config
    from drivers.rcbox_emulator import RcBoxEmulator

    cfg = build_config(config_file=args.config) if args.config else Config()
    t0 = time.monotonic()

    def clock() -> float:
        return time.monotonic() - t0

    try:
        from core.plant import Plant
    except ModuleNotFoundError as exc:
        if exc.name != "core.plant":
            raise
        Plant = None
    plant = None
    last = [0.0, 0.0]
    if Plant is not None:
        plant = Plant(cfg.plant, start_pose=(0.0, 0.0, 0.0), seed=0)

    def apply(t_s: float, v_left_mps: float, v_right_mps: float) -> None:
        last[:] = [v_left_mps, v_right_mps]
        if plant is not None:
            plant.command(t_s, v_left_mps, v_right_mps)

    emu = RcBoxEmulator(cfg.voltage, apply, args.watchdog_ms, clock=clock,
                        simulate_wire_s_per_byte=10.0 / args.baud)
    path = emu.serve_pty()
    print(f"port: {path}", flush=True)
    print(f"RC box emulator at {args.baud} baud, watchdog {args.watchdog_ms} ms, "
          f"{'plant simulator' if plant else 'no plant (core.plant missing): speeds only'}; "
          "Ctrl-C to stop", file=sys.stderr, flush=True)

    def status() -> None:
        t = clock()
        u_l, u_r = emu.outputs()
        line = (f"t={t:7.1f} s  u={u_l:.3f}/{u_r:.3f} V  v={last[0]:.4f}/{last[1]:.4f} m/s  "
                f"{'STANDSTILL' if emu.at_standstill else 'driving   '}  "
                f"watchdog trips {emu.watchdog_trips}  frames {emu.frames_ok} ok/{emu.frames_bad} bad")
        if plant is not None:
            plant.advance_to(t)
            e, n = plant.prism_at(t)
            line += f"  prism E {e:.3f} N {n:.3f} m"
        print(line, flush=True)

    try:
        _run_until_stopped(args.seconds, 1.0, status)
    finally:
        emu.close()
    return 0


def circle_path(t_s: float) -> tuple[float, float, float]:
    """Prism on the scripted circle, counter-clockwise, [m]."""
    w = CIRCLE_SPEED_MPS / CIRCLE_RADIUS_M
    ce, cn = CIRCLE_CENTRE_EN_M
    return (ce + CIRCLE_RADIUS_M * math.cos(w * t_s), cn + CIRCLE_RADIUS_M * math.sin(w * t_s),
            PRISM_H_M)


def _sps930(args) -> int:
    from core.config import TotalStationConfig
    from core.interfaces import ConfigError
    from drivers.sps930 import Sps930Settings
    from drivers.sps930_emulator import Sps930Emulator

    if not args.rate > 0:
        raise ConfigError(f"--rate must be positive, got {args.rate}")
    ts = TotalStationConfig()
    settings = Sps930Settings(record_format=args.format, angle_unit=args.angle_unit,
                              station_e_m=ts.station_e_m, station_n_m=ts.station_n_m,
                              station_h_m=ts.station_h_m, time_label=args.time_label)
    t0 = time.monotonic()
    emu = Sps930Emulator(lambda t: circle_path(t - t0), settings, rate_hz=args.rate)
    path = emu.serve_pty()
    print(f"port: {path}", flush=True)
    where = (f"; station E {ts.station_e_m} N {ts.station_n_m} H {ts.station_h_m} m, "
             f"HA 0 = grid north, {args.angle_unit}" if args.format == "havasd" else "")
    print(f"SPS930 stream emulator: {args.format} at {args.rate:g} Hz{where}; Ctrl-C to stop",
          file=sys.stderr, flush=True)

    def status() -> None:
        e, n, h = circle_path(time.monotonic() - t0)
        print(f"t={time.monotonic() - t0:7.1f} s  records {emu.records_sent}  "
              f"prism E {e:.3f} N {n:.3f} H {h:.3f} m", flush=True)

    try:
        _run_until_stopped(args.seconds, 1.0, status)
    finally:
        emu.close()
    return 0


def _geocom(args) -> int:
    try:
        from drivers.geocom_emulator import main_emulate_geocom
    except ImportError as exc:
        print(f"dozer-tui: error: the GeoCOM emulator is not available ({exc})", file=sys.stderr)
        return 1
    return int(main_emulate_geocom(args) or 0)


def _lab(args) -> int:
    from drivers.lab_emulator import main_emulate_lab

    return main_emulate_lab(args)
