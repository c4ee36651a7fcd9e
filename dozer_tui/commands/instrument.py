"""`dozer-tui instrument track`: connect to a GeoCOM total station, lock on and stream positions.

Positions go to --csv (or stdout) as `t_s,e_m,n_m,h_m,rc,instrument_time_ms`, one row per new
measurement epoch; identity, lock losses/recoveries and the achieved rate go to stderr.
"""

from __future__ import annotations

import csv
import sys
import time

from core.interfaces import DozerError, InstrumentError
from drivers.geocom import GeoComSetup, GeoComTotalStation

from ..options import bounded


def register(subparsers) -> None:
    parser = subparsers.add_parser("instrument", help="talk to a total station (GeoCOM)")
    sub = parser.add_subparsers(dest="instrument_command", metavar="ACTION", required=True)
    t = sub.add_parser("track", help="lock on the prism and stream positions")
    t.add_argument("--port", required=True,
                   help="serial device, pty path or pyserial URL (socket://host:port, spy://...)")
    t.add_argument("--baud", type=bounded("--baud", int), default=19200, help="baud rate (default 19200)")
    t.add_argument("--seconds", type=bounded("--seconds"), default=10.0, help="how long to stream (default 10)")
    t.add_argument("--csv", metavar="FILE", help="write positions here instead of stdout")
    t.add_argument("--raw-log", metavar="FILE", help="append every TX/RX line with timestamps")
    t.add_argument("--station", metavar="E,N,H,HI", help="set the station (m) before tracking")
    t.add_argument("--orientation", type=float, metavar="RAD",
                   help="set Hz orientation (rad): the azimuth the telescope points at now")
    t.add_argument("--prism-type", type=int, default=3, help="BAP prism type (default 3 = 360)")
    t.add_argument("--edm-mode", type=int, choices=(7, 9), default=9,
                   help="continuous EDM mode: 9 fast (default) or 7 dynamic")
    t.add_argument("--search", action="store_true", help="run AUT_Search before FineAdjust")
    t.set_defaults(func=track)


def _setup_from_args(args):
    station = None
    if args.station:
        try:
            station = tuple(float(x) for x in args.station.split(","))
        except ValueError:
            station = ()
        if len(station) != 4:
            raise DozerError(f"--station needs E,N,H,HI in metres, got {args.station!r}")
    return GeoComSetup(station=station, orientation_rad=args.orientation,
                       prism_type=args.prism_type, edm_mode=args.edm_mode,
                       search_at_start=args.search)


def track(args) -> int:
    t0 = time.monotonic()

    def clock() -> float:
        return time.monotonic() - t0

    drv = GeoComTotalStation(args.port, args.baud, _setup_from_args(args), raw_log_path=args.raw_log,
                             clock=clock)
    out = open(args.csv, "w", newline="") if args.csv else sys.stdout
    n = 0
    try:
        ident = drv.identity()
        print(f"{ident['name']} serial {ident['serial']} firmware {ident['firmware']} "
              f"GeoCOM {ident['geocom_version']} on {args.port} at {args.baud} baud",
              file=sys.stderr, flush=True)
        print("acquiring the prism ...", file=sys.stderr, flush=True)
        drv.start(clock())
        writer = csv.writer(out)
        writer.writerow(["t_s", "e_m", "n_m", "h_m", "rc", "instrument_time_ms"])
        t_end = clock() + args.seconds
        while clock() < t_end:
            for ev_t, kind, msg in drv.pop_events():
                if kind in ("lock_lost", "lock_recovered"):
                    print(f"{ev_t:9.3f} s  {msg}", file=sys.stderr, flush=True)
            for m in drv.poll(clock()):
                writer.writerow([f"{m.t_meas_s:.4f}", f"{m.e_m:.4f}", f"{m.n_m:.4f}", f"{m.h_m:.4f}",
                                 m.rc, f"{m.instrument_time_ms:.0f}"])
                n += 1
            out.flush()
            time.sleep(0.02)
        for ev_t, kind, msg in drv.pop_events():
            if kind in ("lock_lost", "lock_recovered"):
                print(f"{ev_t:9.3f} s  {msg}", file=sys.stderr)
    finally:
        stats = drv.stats_dict()
        drv.stop()
        if out is not sys.stdout:
            out.close()
    print(f"{n} positions in {stats['tracking_s']:.1f} s: {stats['position_rate_hz']:.2f} Hz new "
          f"epochs, {stats['poll_rate_hz']:.2f} Hz polls, {stats['duplicates']} duplicate epochs, "
          f"{stats['timeouts']} timeouts, {stats['lock_losses']} lock losses, "
          f"{stats['recoveries']} recoveries", file=sys.stderr)
    if n == 0:
        raise InstrumentError(f"total station on {args.port}: no position received; check the prism "
                              "is locked and the EDM measures (raw log: --raw-log)")
    return 0
