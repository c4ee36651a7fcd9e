"""The bench's instrument sections: `geocom` (position rate against the emulator, and epoch ->
command frame in a closed loop through the real drivers) and `hil` (4 laps in real time against
the emulated lab, beside the pure simulator).
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

from core.config import build_config
from core.interfaces import RealClock
from core.numeric import percentile_ms
from core.plant import Plant
from core.trajectory import load_trajectory
from drivers.lab_emulator import EmulatedLab

from ..assembly import prepare_run, run_simulated
from ..latency import epoch_to_command_s
from ..options import Setup
from .common import SEEDS, _cells, _ms, _progress


def _run_hil(tmp: Path, cfg, baud: int, seconds: float | None = None):
    """One lap session through the real drivers against the emulated lab (GeoCOM at `baud`),
    in real time; stopped after `seconds` if given. Returns (result, session path)."""
    traj = load_trajectory(cfg.run.trajectory)
    e, n, heading = traj.start_pose()
    lab = EmulatedLab(cfg, Plant.start_pose_for_prism(e, n, heading, cfg.plant.prism_offset_m),
                      baud=baud)
    try:
        setup = Setup(cfg=cfg, trajectory=traj, sessions_dir=tmp, baud=baud,
                      total_station=f"geocom:{lab.geocom_port}", box_port=lab.box_port)
        runner, writer, inst = prepare_run(setup, RealClock(), _progress)
        timer = None
        if seconds is not None:
            timer = threading.Timer(seconds, runner.request_stop,
                                    kwargs={"reason": f"bench: stopped after {seconds:.0f} s"})
            timer.start()
        try:
            result = runner.run()
        finally:
            if timer is not None:
                timer.cancel()
            inst.close()
    finally:
        lab.close()
    return result, writer.path


def bench_closed_loop_latency(tmp: Path, baud: int, seconds: float = 20.0) -> dict:
    """Epoch -> command frame through the GeoCOM and interface-box drivers in a live loop."""
    cfg = build_config("nominal", overrides={"run": {"seed": SEEDS[0], "laps": 1}})
    result, path = _run_hil(tmp / f"latency-{baud}", cfg, baud, seconds)
    lat = epoch_to_command_s(path)
    return {"baud": baud, "seconds": seconds, "status": result.status, "cycles": len(lat),
            "epoch_to_command_ms": {"p50": _ms(lat, 50), "p99": _ms(lat, 99)}}


def bench_hil(tmp: Path, seed: int = SEEDS[0], laps: int = 4) -> dict:
    """The same lap session through the real drivers against the emulated lab, in real time,
    beside the pure-simulator run on the same seed and profile."""
    cfg = build_config("nominal", overrides={"run": {"seed": seed, "laps": laps}})
    _, sim_summary, _ = run_simulated(cfg, tmp / "hil-sim")
    result, path = _run_hil(tmp / "hil", cfg, 115200)
    summary = json.loads((path / "summary.json").read_text())
    lat = epoch_to_command_s(path)
    hil_total = summary["rms_mm"]["all"]["total"]
    sim_total = sim_summary["rms_mm"]["all"]["total"]
    return {"status": result.status, "reason": result.reason, "laps": result.laps_completed,
            "hil_measured_total_mm": hil_total, "sim_measured_total_mm": sim_total,
            "ratio": round(hil_total / sim_total, 3) if hil_total and sim_total else None,
            "hil_table": _cells(summary["rms_mm"]), "sim_table": _cells(sim_summary["rms_mm"]),
            "epoch_to_command_ms": {"p50": _ms(lat, 50), "p99": _ms(lat, 99)},
            "cycle_compute_ms_p99": _ms(result.cycle_compute_s, 99),
            "loop_lateness_ms_p99": _ms(result.lateness_s, 99)}


def bench_geocom(tmp: Path) -> dict:
    """Per baud: the poll and position rate against the emulator as a fraction of the wire
    limit, and epoch -> command frame in a 20 s closed loop through both drivers."""
    out = {}
    for baud in (19200, 115200):
        out[str(baud)] = bench_geocom_rate(baud, 5.0)
        out[str(baud)]["closed_loop"] = bench_closed_loop_latency(tmp, baud)
    return out


def wire_limited_rate_hz(request_bytes: float, reply_bytes: float, baud: int, t_proc_s: float) -> float:
    """Polls per second allowed by the link: 1 / (10*(request+reply)/baud + t_proc)."""
    return 1.0 / (10.0 * (request_bytes + reply_bytes) / baud + t_proc_s)


def bench_geocom_rate(baud: int = 19200, seconds: float = 5.0, profile: str = "tcrp1201",
                      verbose: bool = True) -> dict:
    """Track the emulator on a pty for `seconds`; achieved rates vs the wire limit, and latency.

    wire_limited_hz = 1 / (10*(mean GetCoordinate request + reply bytes)/baud + t_proc_meas):
    the back-to-back poll rate the link allows. poll_fraction = achieved polls / wire_limited_hz.
    position_fraction = new epochs per second / min(wire_limited_hz, 1/T_edm).
    latency: true distance epoch (emulator) -> reply fully received, p50/p99; time_map_error:
    mapped t_meas minus the true epoch.
    """
    from drivers.geocom import GeoComSetup, GeoComTotalStation
    from drivers.geocom_emulator import EmulatorConfig, serve_on_pty
    from drivers.prism_paths import circle_path

    cfg = EmulatorConfig().scaled(0.05)
    emu, path = serve_on_pty(profile, baud, circle_path(), cfg)
    drv = GeoComTotalStation(path, baud, GeoComSetup(station=(0.0, 0.0, 0.0, 0.0)))
    try:
        drv.start(time.monotonic())
        t_end = time.monotonic() + seconds
        n = 0
        while time.monotonic() < t_end:
            n += len(drv.poll(time.monotonic()))
            time.sleep(0.02)
        n += len(drv.poll(time.monotonic()))
        st = drv.stats_dict()
        log_rows = list(drv.delivery_log)
    finally:
        drv.stop()
        emu.close()
    wire = wire_limited_rate_hz(st["mean_coord_request_bytes"], st["mean_coord_reply_bytes"], baud,
                                cfg.t_proc_meas_s)
    epoch_limit = min(wire, 1.0 / emu.t_edm_s)
    lat, err = [], []
    for ms, t_meas, t_rx in log_rows[1:]:
        t_true = emu.clock_time(emu.time_of_systime(ms))
        lat.append(t_rx - t_true)
        err.append(t_meas - t_true)

    def pct(xs, q):  # seconds
        return percentile_ms(xs, q * 100.0) / 1000.0

    out = {
        "baud": baud, "seconds": st["tracking_s"], "polls": st["coord_replies"], "positions": n,
        "poll_rate_hz": st["poll_rate_hz"], "position_rate_hz": st["position_rate_hz"],
        "wire_limited_hz": wire, "poll_fraction": st["poll_rate_hz"] / wire,
        "epoch_limited_hz": epoch_limit, "position_fraction": st["position_rate_hz"] / epoch_limit,
        "request_bytes": st["mean_coord_request_bytes"], "reply_bytes": st["mean_coord_reply_bytes"],
        "latency_p50_s": pct(lat, 0.5), "latency_p99_s": pct(lat, 0.99),
        "time_map_error_p50_s": pct(err, 0.5), "time_map_error_p99_s": pct(err, 0.99),
        "timeouts": st["timeouts"], "duplicates": st["duplicates"],
    }
    if verbose:  # on stderr with the other progress lines: stdout carries the JSON
        _progress(f"GeoCOM {profile} @ {baud} baud, {out['seconds']:.1f} s: "
              f"polls {out['poll_rate_hz']:.2f}/s of wire-limited {wire:.2f}/s "
              f"(fraction {out['poll_fraction']:.3f}; request {out['request_bytes']:.1f} B + reply "
              f"{out['reply_bytes']:.1f} B + t_proc {cfg.t_proc_meas_s * 1000:.0f} ms); positions "
              f"{out['position_rate_hz']:.2f}/s of {epoch_limit:.2f}/s "
              f"(fraction {out['position_fraction']:.3f}); latency epoch->available p50 "
              f"{out['latency_p50_s'] * 1000:.1f} ms p99 {out['latency_p99_s'] * 1000:.1f} ms; "
              f"time-map error p50 {out['time_map_error_p50_s'] * 1000:.1f} ms "
              f"p99 {out['time_map_error_p99_s'] * 1000:.1f} ms")
    return out
