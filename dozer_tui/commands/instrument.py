"""`dozer-tui instrument track`: connect to a GeoCOM total station, lock on and stream positions.

Positions go to --csv (or stdout) as `t_s,e_m,n_m,h_m,rc,instrument_time_ms`, one row per new
measurement epoch; identity, lock losses/recoveries, a failed port and the reconnection's state,
and the achieved rate go to stderr.
"""

from __future__ import annotations

import csv
import sys
import threading
import time
from collections.abc import Callable

from core.interfaces import DozerError, InstrumentError
from drivers.geocom import GeoComSetup, GeoComTotalStation
from drivers.reconnect import Backoff, retry_with_backoff
from drivers.serial_lines import PortLost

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
    t.add_argument("--reconnect-attempts", type=bounded("--reconnect-attempts", int), default=8,
                   metavar="N", help="when the port fails (adapter pulled), try it again N times, "
                   "0.5 s after the failure and then doubling up to 8 s apart (default 8; 0: exit)")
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


def _combined(stats: list[dict]) -> dict:
    """The driver statistics of every connection of one `track`, added up."""
    keys = ("measurements", "coord_replies", "duplicates", "timeouts", "lock_losses",
            "recoveries", "tracking_s")
    total = {k: sum(st[k] for st in stats) for k in keys}
    span = total["tracking_s"]
    total["position_rate_hz"] = total["measurements"] / span if span > 0 else 0.0
    total["poll_rate_hz"] = total["coord_replies"] / span if span > 0 else 0.0
    return total


def track(args, wait: Callable[[float], bool] | None = None) -> int:
    """Stream positions for --seconds of tracking. When the port fails (a pulled adapter), the
    driver is released and the port tried again with backoff (--reconnect-attempts); the time
    spent reconnecting does not count. wait(seconds) -> True to cancel: the backoff's waits
    (a test passes one that takes no time)."""
    t0 = time.monotonic()

    def clock() -> float:
        return time.monotonic() - t0

    def say(text: str) -> None:
        print(f"{clock():9.3f} s  {text}", file=sys.stderr, flush=True)

    def connect() -> GeoComTotalStation:
        drv = GeoComTotalStation(args.port, args.baud, _setup_from_args(args),
                                 raw_log_path=args.raw_log, clock=clock)
        try:
            ident = drv.identity()
            print(f"{ident['name']} serial {ident['serial']} firmware {ident['firmware']} "
                  f"GeoCOM {ident['geocom_version']} on {args.port} at {args.baud} baud",
                  file=sys.stderr, flush=True)
            print("acquiring the prism ...", file=sys.stderr, flush=True)
            drv.start(clock())
        except BaseException:
            drv.stop()
            raise
        return drv

    def show_events(drv: GeoComTotalStation) -> None:
        for ev_t, kind, msg in drv.pop_events():
            if kind in ("lock_lost", "lock_recovered"):
                print(f"{ev_t:9.3f} s  {msg}", file=sys.stderr, flush=True)

    backoff = Backoff(attempts=args.reconnect_attempts)
    wait = wait or threading.Event().wait  # nothing cancels it here: ctrl+c ends the command
    out = open(args.csv, "w", newline="") if args.csv else sys.stdout
    n = 0
    stats: list[dict] = []
    drv = None
    try:
        drv = connect()
        writer = csv.writer(out)
        writer.writerow(["t_s", "e_m", "n_m", "h_m", "rc", "instrument_time_ms"])
        left_s = args.seconds
        while left_s > 0:
            t_start = clock()
            try:
                while clock() - t_start < left_s:
                    show_events(drv)
                    for m in drv.poll(clock()):
                        writer.writerow([f"{m.t_meas_s:.4f}", f"{m.e_m:.4f}", f"{m.n_m:.4f}",
                                         f"{m.h_m:.4f}", m.rc, f"{m.instrument_time_ms:.0f}"])
                        n += 1
                    out.flush()
                    time.sleep(0.02)  # the poll cadence, not a synchronisation
                show_events(drv)
                break
            except PortLost as exc:
                left_s -= clock() - t_start
                say(str(exc))
                stats.append(drv.stats_dict())
                drv.stop()
                drv = None
                drv = retry_with_backoff(connect, ports=[args.port], backoff=backoff,
                                         wait=wait, report=say, problem=str(exc))
                say(f"reconnected on {args.port}; {left_s:.1f} s of tracking left")
    finally:
        if drv is not None:
            stats.append(drv.stats_dict())
            drv.stop()
        if out is not sys.stdout:
            out.close()
    st = _combined(stats)
    reconnects = f", {len(stats) - 1} reconnects" if len(stats) > 1 else ""
    print(f"{n} positions in {st['tracking_s']:.1f} s: {st['position_rate_hz']:.2f} Hz new "
          f"epochs, {st['poll_rate_hz']:.2f} Hz polls, {st['duplicates']} duplicate epochs, "
          f"{st['timeouts']} timeouts, {st['lock_losses']} lock losses, "
          f"{st['recoveries']} recoveries{reconnects}", file=sys.stderr)
    if n == 0:
        raise InstrumentError(f"total station on {args.port}: no position received; check the prism "
                              "is locked and the EDM measures (raw log: --raw-log)")
    return 0
