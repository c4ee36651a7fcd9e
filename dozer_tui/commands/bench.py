"""`dozer-tui bench`: speed, timing and accuracy figures as JSON (never asserted in tests).

Sections: `realtime` (a 4-lap batch run with its session files, the median of 3, each beside a
machine-speed probe: simulated s per wall s, per-cycle compute time of filter + projection +
controller, peak memory), `rms` (the reference scenario, nominal and stress, with and without
pre-control, on fixed seeds), `calibration` (laps through a fitted calibration vs the ideal
eq. (9) with the geometric gauge), `geocom` (position rate against the emulator at 19200 and
115200 baud, and measurement epoch -> command frame in a 20 s closed loop through the GeoCOM and
interface-box drivers), `tui` (control-loop p99 lateness in real time with the Live screen
drawing and without a UI, and their ratio), `memory` (the peak RSS of a 4-lap batch run and of a
1-lap run on a 10^6-line point file, each in a child process of its own, against the 300 MiB bound),
`report` (how long `dozer-tui sessions report` takes for a 4-lap session: the command as a user
runs it, and in process, cold and warm, with the time per figure), `pointfile` (seconds to load
a 200 000-point survey of a 5.5 km open road in projected coordinates, goal < 10 s).
`hil` (4 laps in real time through both drivers, beside the pure simulator) runs only when asked,
and so does `sweep` (summary-only sweep runs per minute on one core and on all cores, the parallel
efficiency, the peak memory per worker).
Progress goes to stderr, JSON to stdout.
"""

from __future__ import annotations

import json
import math
import random
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from core.calibration.drives import trajectory_kappa_range, true_curvature_response
from core.config import build_config
from core.interfaces import ConfigError, RealClock
from core.numeric import percentile_ms
from core.plant import Plant
from core.trajectory import load_trajectory
from drivers.lab_emulator import EmulatedLab

from ..latency import epoch_to_command_s
from ..services import Setup, calibrate_simulated, prepare_run, run_simulated

SECTIONS = ("realtime", "rms", "calibration", "geocom", "tui", "controllers", "memory", "report",
            "pointfile")
SLOW_SECTIONS = ("hil", "sweep")  # hil: real time, 4 laps take 7.5 minutes; sweep: minutes
SEEDS = (11, 12)


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="print speed, timing and accuracy figures as JSON")
    parser.add_argument("--only", default=",".join(SECTIONS),
                        help=f"comma-separated sections (default: {','.join(SECTIONS)}; also: "
                             f"{','.join(SLOW_SECTIONS)}, which runs in real time)")
    parser.add_argument("--seeds", default=",".join(map(str, SEEDS)), help="seeds of the RMS scenarios")
    parser.add_argument("--out", metavar="FILE.json", help="also write the JSON here")
    parser.set_defaults(func=handler)


def _progress(msg: str) -> None:
    print(f"bench: {msg}", file=sys.stderr, flush=True)


def _ms(values_s, q) -> float:
    return round(percentile_ms(values_s, q), 4)


def _cells(table: dict | None) -> dict | None:
    if not table:
        return None
    return {k: (round(v, 3) if isinstance(v, (int, float)) and v is not None else v)
            for k, v in table["all"].items()}


def _machine_probe_us(steps: int = 20000) -> float:
    """How fast this machine is right now: us per step of a fixed pure-Python workload, to read
    the realtime factors against (shared hosts vary 2x). The workload is written out here, apart
    from the project's code, so that speeding up the simulator does not move it: the plant's
    step as it was when the probe was introduced (a first-order lag per track, multiplicative
    noise from a fixed sequence, the slip, the arc chord, the pose history), driving straight.
    It reads about three quarters of the earlier probe's figure, which stepped the plant itself
    (with its noise draws and calls): compare factors only beside the same probe."""
    rnd = random.Random(1)
    noise = [rnd.gauss(0.0, 0.02) for _ in range(2 * steps)]
    dt, decay, a, inv_gauge, neg_icr = 0.005, math.exp(-0.005 / 0.15), math.exp(-0.005 / 0.5), 5.0, -0.01
    cl = cr = 0.1
    al = ar = nl = nr = x = y = th = t = 0.0
    history = []
    t0 = time.perf_counter()
    for j in range(0, 2 * steps, 2):
        al = cl + (al - cl) * decay
        ar = cr + (ar - cr) * decay
        nl = a * nl + noise[j]
        nr = a * nr + noise[j + 1]
        vl, vr = al * (1.0 + nl), ar * (1.0 + nr)
        vs = vl + vr
        sigma = (vr - vl) / vs if vs > 1e-9 or vs < -1e-9 else 0.0
        sigma = -1.0 if sigma < -1.0 else (1.0 if sigma > 1.0 else sigma)
        vl *= 0.97 + 0.1 * sigma
        vr *= 0.97 - 0.1 * sigma
        omega = (vr - vl) * inv_gauge
        v_x, v_y = (vl + vr) * 0.5, neg_icr * omega
        h = omega * dt
        mid = th + 0.5 * h
        c = dt * (1.0 - h * h / 24.0)
        cm, sm = math.cos(mid), math.sin(mid)
        x += c * (v_x * cm - v_y * sm)
        y += c * (v_x * sm + v_y * cm)
        th += h
        t += dt
        history.append((t, x, y, th))
    return round((time.perf_counter() - t0) / steps * 1e6, 3)


def _timed_runs(cfg, tmp: Path, name: str, runs: int, **writer_options) -> dict:
    """`runs` batch runs of `cfg`, each with the machine probe just before it: the median run
    (by realtime factor) is the figure, every run is listed."""
    rows = []
    for k in range(runs):
        probe = _machine_probe_us()
        t0 = time.perf_counter()
        cpu0 = time.process_time()
        result, summary, path = run_simulated(cfg, tmp / f"{name}-{k}", **writer_options)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - cpu0
        rows.append({"wall_s": round(wall, 3), "cpu_s": round(cpu, 3),
                     "realtime_factor": round(result.sim_time_s / wall, 1),
                     "realtime_factor_cpu": round(result.sim_time_s / cpu, 1),
                     "cycle_compute_ms_p99": _ms(result.cycle_compute_s, 99),
                     "machine_probe_us_per_plant_step": probe, "_result": result})
    median = sorted(rows, key=lambda r: r["realtime_factor"])[len(rows) // 2]
    result = median["_result"]
    for r in rows:
        r.pop("_result")
    return {"realtime_factor": median["realtime_factor"],
            "realtime_factor_cpu": median["realtime_factor_cpu"],
            "machine_probe_us_per_plant_step": median["machine_probe_us_per_plant_step"],
            "wall_s": median["wall_s"], "cycles": result.cycles,
            "sim_time_s": round(result.sim_time_s, 2),
            "cycle_compute_ms": {"p50": _ms(result.cycle_compute_s, 50),
                                 "p99": _ms(result.cycle_compute_s, 99),
                                 "max": _ms(result.cycle_compute_s, 100)},
            "all_runs": rows}


def bench_realtime(tmp: Path, runs: int = 3) -> dict:
    """The 4-lap batch run, `runs` times with its session files and `runs` times summary-only
    (manifest and summary.json, as big sweeps run): simulated s per wall s of the median run,
    the machine probe before each run (shared hosts vary 2x: read the factor beside it), the
    per-cycle compute time of filter + projection + controller, peak memory. Goals (issue 13):
    400x with session files, 600x summary-only."""
    cfg = build_config("nominal", overrides={"run": {"seed": SEEDS[0], "laps": 4}})
    files = _timed_runs(cfg, tmp, "realtime", runs)
    lean = _timed_runs(cfg, tmp, "realtime-summary", runs, per_cycle_files=False)
    _progress(f"realtime: {files['realtime_factor']}x with session files, "
              f"{lean['realtime_factor']}x summary-only (probe "
              f"{files['machine_probe_us_per_plant_step']} / "
              f"{lean['machine_probe_us_per_plant_step']} us per probe step)")
    return {
        "laps": 4, "runs": runs, **files,
        "session_files_included": True,
        "summary_only": lean,
        "goal_realtime_factor": {"session_files": 400, "summary_only": 600},
        "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def _scenario(tmp: Path, profile: str, precontrol: bool, seeds, calibration=None, gauge=None,
              filter_on: bool = True) -> dict:
    totals, tables, trues = [], [], []
    for seed in seeds:
        over = {"run": {"seed": seed, "laps": 4}, "controller": {"precontrol": precontrol},
                "filter": {"enabled": filter_on}}
        if gauge is not None:
            over["controller"]["effective_gauge_m"] = gauge
        cfg = build_config(profile, overrides=over)
        result, summary, _ = run_simulated(cfg, tmp / "rms", calibration=calibration)
        if result.status != "completed":
            return {"status": result.status, "reason": result.reason}
        tables.append(_cells(summary["rms_mm"]))
        trues.append(_cells(summary.get("true_rms_mm")))
        totals.append(summary["rms_mm"]["all"]["total"])
    mean = lambda xs: round(sum(xs) / len(xs), 3)  # noqa: E731
    return {"measured_total_mm": mean(totals), "per_seed": tables,
            "true_total_mm": mean([t["total"] for t in trues if t]), "seeds": list(seeds)}


_CALIBRATIONS: dict = {}


def fitted_calibration(profile: str):
    """A calibration driven and fitted on the simulator (seed 99), once per profile and run."""
    if profile not in _CALIBRATIONS:
        cfg = build_config(profile, overrides={"run": {"seed": 99}})
        t0 = time.perf_counter()
        cal = calibrate_simulated(cfg, "bench-" + profile,
                                  trajectory_kappa_range([load_trajectory("oval")]),
                                  progress=lambda info: None)
        _CALIBRATIONS[profile] = (cal, time.perf_counter() - t0)
    return _CALIBRATIONS[profile]


def bench_rms(tmp: Path, seeds) -> dict:
    """The reference scenario (oval, 4 laps, 0.10 m/s, first lap excluded), measured RMS.

    with_precontrol: PID + pre-control through a calibration fitted on the simulator (the
    paper's configuration); with_precontrol_ideal_map: through the ideal eq. (9) with the
    configured effective gauge (what runs when no calibration is loaded);
    without_precontrol: PID only; without_filter: as with_precontrol, raw positions.
    """
    out = {}
    for profile in ("nominal", "stress"):
        cal, _ = fitted_calibration(profile)
        with_ff = _scenario(tmp, profile, True, seeds, calibration=cal)
        ideal = _scenario(tmp, profile, True, seeds)
        without = _scenario(tmp, profile, False, seeds)
        no_filter = _scenario(tmp, profile, True, seeds, calibration=cal, filter_on=False)
        _progress(f"rms {profile}: {with_ff.get('measured_total_mm')} mm with pre-control, "
                  f"{ideal.get('measured_total_mm')} mm through the ideal map, "
                  f"{without.get('measured_total_mm')} mm without, "
                  f"{no_filter.get('measured_total_mm')} mm without the filter")
        gain = None
        if "measured_total_mm" in with_ff and "measured_total_mm" in without:
            gain = round(1 - with_ff["measured_total_mm"] / without["measured_total_mm"], 3)
        out[profile] = {"with_precontrol": with_ff, "with_precontrol_ideal_map": ideal,
                        "without_precontrol": without, "without_filter": no_filter,
                        "precontrol_reduction": gain}
    return out


def calibration_accuracy(cal, cfg) -> dict:
    """Worst error of the fitted table against the simulator plant's true steady-state
    curvature at the driven p values, per speed, as a multiple of the tolerance
    max(2 % of kappa, 0.01 1/m) (<= 1 meets it)."""
    out = {}
    for curve in cal.curves:
        worst = (0.0, None, None, None)
        for point in curve.points:
            for p in point.p_values:
                truth = true_curvature_response(cfg.plant, curve.speed_mps, p,
                                                cfg.vehicle.max_track_speed_mps, cfg.voltage)
                ratio = abs(point.kappa - truth) / max(0.02 * abs(truth), 0.01)
                if ratio > worst[0]:
                    worst = (ratio, p, truth, point.kappa)
        out[str(curve.speed_mps)] = {"worst_ratio": round(worst[0], 2), "at_p": worst[1],
                                     "true_kappa": round(worst[2], 4) if worst[2] is not None else None,
                                     "fitted_kappa": round(worst[3], 4) if worst[3] is not None else None}
    return out


def node_coverage(cal, cfg) -> dict:
    """Each table point against its own standard error: how many hold the plant's true
    steady-state curvature within 2 SE, and the SE in % of the curvature where R <= 2 m."""
    inside, total, se_pct = 0, 0, []
    for curve in cal.curves:
        for q in curve.points:
            truth = sum(true_curvature_response(cfg.plant, curve.speed_mps, p,
                                                cfg.vehicle.max_track_speed_mps, cfg.voltage)
                        for p in q.p_values) / len(q.p_values)
            total += 1
            inside += abs(q.kappa - truth) <= 2 * q.sigma_kappa
            if abs(q.kappa) >= 0.5:
                se_pct.append(100 * q.sigma_kappa / abs(q.kappa))
    return {"within_2_se": inside, "nodes": total,
            "se_pct_r_le_2m": {"median": round(sorted(se_pct)[len(se_pct) // 2], 2),
                               "max": round(max(se_pct), 2),
                               "at_most_1pct": sum(s <= 1.0 for s in se_pct),
                               "nodes": len(se_pct)} if se_pct else None}


def bench_calibration(tmp: Path, seeds) -> dict:
    """Laps through the fitted calibration vs the ideal eq. (9) with the geometric gauge."""
    out = {}
    for profile in ("nominal", "stress"):
        cal, wall = fitted_calibration(profile)
        cfg = build_config(profile)
        fitted = _scenario(tmp, profile, True, seeds, calibration=cal)
        geometric = _scenario(tmp, profile, True, seeds, gauge=cfg.vehicle.track_gauge_m)
        _progress(f"calibration {profile}: fitted {fitted.get('measured_total_mm')} mm, "
                  f"ideal eq. (9) with geometric gauge {geometric.get('measured_total_mm')} mm")
        out[profile] = {"calibration_wall_s": round(wall, 2), "drives": len(cal.drives),
                        "accuracy_vs_truth": calibration_accuracy(cal, cfg),
                        "uncertainty_vs_truth": node_coverage(cal, cfg),
                        "actuator_lag_s": {"fitted": cal.actuator_lag_s,
                                           "sigma": cal.actuator_lag_sigma_s,
                                           "plant": cfg.plant.actuator_lag_s},
                        "fitted_effective_gauge_m": {str(c.speed_mps): round(c.effective_gauge_m(), 4)
                                                     for c in cal.curves},
                        "fitted_calibration": fitted, "ideal_geometric_gauge": geometric}
    return out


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


def _sleep_baseline(n: int = 200, period_s: float = 0.05) -> dict:
    """How late a bare time.sleep() wakes on this machine: the floor under any loop lateness."""
    late = []
    for _ in range(n):
        target = time.monotonic() + period_s
        time.sleep(period_s)
        late.append(time.monotonic() - target)
    return {"p50": _ms(late, 50), "p99": _ms(late, 99), "max": _ms(late, 100)}


TUI_GOAL_RATIO = 1.2  # p99 lateness with the Live screen / without a UI


def bench_tui(tmp: Path, speed_mps: float = 0.2, seconds_s: float = 45.0, rounds: int = 2) -> dict:
    """Control-loop lateness at 10 Hz in real time with the Live screen drawing, against the
    same run without a UI, and their p99 ratio. Both halves are the same simulated run on a
    `RealClock` (the loop's own wake-up lateness, as with real instruments); they alternate,
    `rounds` times `seconds_s` each, so that a change in the host's load hits both alike."""
    # the one command that measures the TUI itself: textual loads only for this section
    from ..app import measure_live_jitter_sync, measure_loop_jitter

    halves: dict[str, dict] = {"with_live_screen": {"lateness_s": [], "cycles": 0,
                                                    "plot_updates": 0, "status": []},
                               "without_ui": {"lateness_s": [], "cycles": 0, "status": []}}
    for r in range(1, rounds + 1):
        _progress(f"tui: round {r} of {rounds}: {seconds_s:g} s in real time with the Live screen")
        ui = measure_live_jitter_sync(seconds_s, 1.0, sessions_dir=tmp / "tui", speed_mps=speed_mps,
                                      real_time=True)
        _progress(f"tui: round {r} of {rounds}: the same run without a UI")
        bare = measure_loop_jitter(seconds_s, sessions_dir=tmp / "tui-bare", speed_mps=speed_mps)
        for name, res in (("with_live_screen", ui), ("without_ui", bare)):
            half = halves[name]
            half["lateness_s"] += res["lateness_s"]
            half["cycles"] += res["cycles"]
            half["status"].append(res["status"])
            if res["plot_updates"] is not None:
                half["plot_updates"] += res["plot_updates"]
    out: dict = {"machine_sleep_lateness_ms": _sleep_baseline(), "period_s": 0.1,
                 "speed_mps": speed_mps, "rounds": rounds, "seconds_per_run": seconds_s}
    for name, half in halves.items():
        late = half.pop("lateness_s")
        out[name] = {"lateness_ms": {"p50": _ms(late, 50), "p99": _ms(late, 99),
                                     "max": _ms(late, 100)}, **half}
    p99_ui = out["with_live_screen"]["lateness_ms"]["p99"]
    p99_bare = out["without_ui"]["lateness_ms"]["p99"]
    out["p99_ratio"] = round(p99_ui / p99_bare, 3) if p99_bare > 0 else None
    out["goal_ratio"] = TUI_GOAL_RATIO
    _progress(f"tui: p99 lateness {p99_ui:.2f} ms with the Live screen, {p99_bare:.2f} ms without "
              f"a UI: ratio {out['p99_ratio']} (goal <= {TUI_GOAL_RATIO})")
    return out


CONTROLLER_SEEDS = (11, 12, 13)  # held out: the gains were tuned on seeds 1-3
SEGMENTS = ("straight", "clothoid", "circle", "total")


def _mean_cells(tables: list[dict]) -> dict:
    return {k: round(sum(t[k] for t in tables) / len(tables), 3) for k in SEGMENTS}


def bench_controllers(tmp: Path, seeds=CONTROLLER_SEEDS, laps: int = 4) -> dict:
    """Every controller, and the PID without pre-control or either half of it (the paper's
    Table 2), on held-out seeds under both profiles:
    the oval at 0.10 m/s, 4 laps, lap 1 excluded, through a calibration fitted on the simulator
    (`fitted_calibration`: its map, lag and gauge, as a lab run would have them; the defaults
    know none of the plant's hidden values). Measured and true RMS
    per segment, the mean over the seeds, each seed's true total, per-cycle compute p99; a
    table on stderr. `goal`: the default controller's true total against the best baseline."""
    from core.config import ControllerConfig
    from core.controllers import CONTROLLERS

    variants = [(name, {"name": name}) for name in CONTROLLERS]
    variants += [("pid-no-precontrol", {"name": "pid", "precontrol": False}),  # the paper's Table 2
                 ("pid-no-feedforward", {"name": "pid", "feedforward": False}),  # each half alone
                 ("pid-cg-guided", {"name": "pid", "guided_point": "cg"})]
    out: dict = {"seeds": list(seeds), "laps": laps, "default": ControllerConfig().name}
    lines = [f"{'controller':<18} {'profile':<8} {'measured str/clo/arc/total mm':>31}  "
             f"{'true str/clo/arc/total mm':>27}  p99 ms"]
    for profile in ("nominal", "stress"):
        rows = {}
        cal, _ = fitted_calibration(profile)
        for label, ctl in variants:
            measured, true, compute, per_seed = [], [], [], []
            for seed in seeds:
                cfg = build_config(profile, overrides={"run": {"seed": seed, "laps": laps},
                                                       "controller": ctl})
                result, summary, _ = run_simulated(cfg, tmp / "controllers", calibration=cal)
                if result.status != "completed":
                    rows[label] = {"status": result.status, "reason": result.reason}
                    break
                measured.append(_cells(summary["rms_mm"]))
                true.append(_cells(summary["true_rms_mm"]))
                per_seed.append(true[-1]["total"])
                compute.extend(result.cycle_compute_s)
            else:
                rows[label] = {"measured_mm": _mean_cells(measured), "true_mm": _mean_cells(true),
                               "true_total_per_seed_mm": per_seed,
                               "cycle_compute_ms_p99": _ms(compute, 99)}
            r = rows[label]
            if "true_mm" in r:
                m, t = r["measured_mm"], r["true_mm"]
                lines.append(f"{label:<18} {profile:<8} "
                             + " ".join(f"{m[k]:7.2f}" for k in SEGMENTS) + "  "
                             + " ".join(f"{t[k]:6.2f}" for k in SEGMENTS)
                             + f"  {r['cycle_compute_ms_p99']:.3f}")
            else:
                lines.append(f"{label:<18} {profile:<8} {r['status']}: {r['reason']}")
            _progress(lines[-1])
        default = rows.get(out["default"], {}).get("true_mm", {}).get("total")
        baselines = {k: v["true_mm"]["total"] for k, v in rows.items()
                     if k in ("pure-pursuit", "stanley", "lqr") and "true_mm" in v}
        best = min(baselines, key=baselines.get) if baselines else None
        rows["goal"] = {"default_true_total_mm": default, "best_baseline": best,
                        "best_baseline_true_total_mm": baselines.get(best),
                        "reduction": (round(1 - default / baselines[best], 3)
                                      if default and best else None)}
        out[profile] = rows
    print("\n".join(lines), file=sys.stderr, flush=True)
    return out


def handler(args) -> int:
    wanted = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = [s for s in wanted if s not in SECTIONS + SLOW_SECTIONS]
    if unknown:
        raise ConfigError(f"unknown bench section(s) {', '.join(unknown)} (known: {', '.join(SECTIONS)})")
    seeds = tuple(int(s) for s in args.seeds.split(","))
    report: dict = {"seeds": list(seeds)}
    with tempfile.TemporaryDirectory(prefix="dozer-bench-") as tmpdir:
        tmp = Path(tmpdir)
        runners = {  # section -> its measurement (in the temporary folder, on the seeds)
            "realtime": lambda: bench_realtime(tmp), "rms": lambda: bench_rms(tmp, seeds),
            "calibration": lambda: bench_calibration(tmp, seeds), "geocom": lambda: bench_geocom(tmp),
            "tui": lambda: bench_tui(tmp), "controllers": lambda: bench_controllers(tmp),
            "memory": lambda: bench_memory(tmp), "report": lambda: bench_report(tmp),
            "pointfile": lambda: bench_point_file(tmp), "hil": lambda: bench_hil(tmp),
            "sweep": bench_sweep,
        }
        for section in wanted:
            _progress(f"{section} ...")
            t0 = time.perf_counter()
            report[section] = runners[section]()
            _progress(f"{section} done in {time.perf_counter() - t0:.1f} s")
    text = json.dumps(report, indent=2, default=lambda o: None if isinstance(o, float) and math.isnan(o) else str(o))
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


# ---- pointfile: loading a long surveyed path ----------------------------------------------------

def bench_point_file(tmp: Path, points: int = 200_000) -> dict:
    """Seconds to load (read and fit) a 5.5 km open road of lines, clothoids and arcs in projected
    coordinates, surveyed as `points` E N points rounded to 1 mm (goal: < 10 s)."""
    import numpy as np

    from core.trajectory.pieces import PieceGeometry, chain

    specs = [("straight", 1500.0, 0.0, 0.0), ("clothoid", 100.0, 0.0, 0.005), ("circle", 800.0, 0.005, 0.005),
             ("clothoid", 100.0, 0.005, 0.0), ("straight", 1500.0, 0.0, 0.0), ("clothoid", 100.0, 0.0, -0.004),
             ("circle", 900.0, -0.004, -0.004), ("clothoid", 100.0, -0.004, 0.0), ("straight", 400.0, 0.0, 0.0)]
    road = PieceGeometry(chain((512345.0, 5212345.0, 0.3), specs))
    x, y, _, _ = road.eval(np.linspace(0.0, road.length, points))
    path = tmp / "road-200k.txt"
    np.savetxt(path, np.column_stack([x, y]), fmt="%.3f")
    t0 = time.perf_counter()
    traj = load_trajectory(str(path))
    load_s = time.perf_counter() - t0
    fit = traj.design.alignment
    _progress(f"pointfile: {points} points loaded in {load_s:.1f} s, {len(fit.specs)} elements")
    return {"points": points, "load_s": round(load_s, 2), "goal_s": 10.0,
            "elements": [kind for kind, *_ in fit.specs], "fit_rms_mm": round(fit.rms_m * 1e3, 3)}


# ---- memory: peak RSS of a run, measured in a child process ------------------------------------

MEMORY_LIMIT_MIB = 300.0
BIG_POINT_FILE_LINES = 10 ** 6


# Runs the command and prints its exit code and its peak RSS. On Linux a child inherits its
# parent's peak RSS across fork and exec, so the command is started from this small launcher, not
# from the bench process (hundreds of MiB after the other sections).
_RSS_LAUNCHER = """
import json, resource, subprocess, sys
with open(sys.argv[1], "w", encoding="utf-8") as err:
    code = subprocess.call(sys.argv[2:], stdout=subprocess.DEVNULL, stderr=err)
print(json.dumps({"exit_code": code,
                  "maxrss": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}))
"""


def child_peak_rss(args: list[str]) -> dict:
    """Run `dozer-tui ARGS` in a child process and report its own peak resident memory (not this
    process's), its exit code, wall time and the last line it wrote to stderr."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="dozer-rss-") as tmpdir:
        err_path = Path(tmpdir) / "stderr.txt"
        out = subprocess.run([sys.executable, "-c", _RSS_LAUNCHER, str(err_path), sys.executable,
                              "-m", "dozer_tui", *args], capture_output=True, text=True,
                             check=True)
        lines = err_path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    got = json.loads(out.stdout)
    # ru_maxrss: KiB on Linux, bytes on macOS
    rss_mib = got["maxrss"] / (2 ** 20 if sys.platform == "darwin" else 1024)
    return {"peak_rss_mib": round(rss_mib, 1), "within_limit": rss_mib <= MEMORY_LIMIT_MIB,
            "exit_code": got["exit_code"], "wall_s": round(time.perf_counter() - t0, 2),
            "last_stderr_line": lines[-1] if lines else ""}


def _big_point_file(path: Path, lines: int = BIG_POINT_FILE_LINES) -> Path:
    """A closed 2 m-radius circle as `lines` points "E N" at full precision (rounded points that
    close would give the spline a noisy curvature)."""
    import numpy as np

    a = np.linspace(0.0, 2.0 * math.pi, lines, endpoint=False)
    np.savetxt(path, np.column_stack([2.0 * np.cos(a), 2.0 * np.sin(a)]), fmt="%.15f")
    return path


def bench_memory(tmp: Path) -> dict:
    """Peak RSS of a 4-lap batch run on the oval and of a 1-lap run on a 10^6-line point file,
    each <= MEMORY_LIMIT_MIB. Exit code 2 on the point file: the loader refused it (bad input),
    and the figure is the memory it took to get there."""
    points = _big_point_file(tmp / "points-1e6.txt")
    runs = {
        "four_laps": ["--batch", "--laps", "4", "--seed", str(SEEDS[0])],
        "point_file_1e6_lines": ["--batch", "--laps", "1", "--trajectory", str(points)],
    }
    out: dict = {"limit_mib": MEMORY_LIMIT_MIB, "point_file_lines": BIG_POINT_FILE_LINES}
    for name, args in runs.items():
        row = child_peak_rss([*args, "--sessions-dir", str(tmp / f"memory-{name}")])
        row["outcome"] = {0: "completed", 2: "refused"}.get(row["exit_code"], "not completed")
        out[name] = row
        _progress(f"memory: {name}: {row['peak_rss_mib']} MiB ({row['outcome']})")
    return out


# ---- sweep: runs per minute on the process pool --------------------------------------------------

def _worker_counts(cores: int) -> list[int]:
    """1, 2, 4, ... up to the core count, and the core count itself."""
    counts, n = [], 1
    while n < cores:
        counts.append(n)
        n *= 2
    return counts + [cores]


def bench_sweep(runs_per_worker: int = 4, laps: int = 2, rounds: int = 3) -> dict:
    """Summary-only 2-lap oval runs through `experiments.run_job` on pools of 1, 2, 4 ... and
    all cores: runs per minute, the parallel efficiency per worker count (runs per minute over
    that count times the one-worker rate), the peak memory of each worker.

    Only the runs are timed: every pool is started, and each of its workers has imported the
    engine and driven one run (`experiments.warm_workers`), before any clock starts; each worker
    then has `runs_per_worker` runs, so the wait for the last one is a small part of the time.
    The pools take turns for `rounds` rounds and the figures are the medians over the rounds,
    so a change in the machine's other load falls on every worker count alike (the efficiency
    of each round is listed too). `busy_fraction` (the runs' own wall time over workers x
    elapsed) shows idle workers; `parallel_efficiency_cpu` (the one-worker CPU time per run over
    this count's, times its busy fraction) is the efficiency with the cores to ourselves: the
    wall figure falls below it when other processes share the cores (see the load averages).
    """
    import os
    import statistics

    from ..experiments import LocalPool, RunJob, run_job, warm_workers

    cores = os.cpu_count() or 1
    counts = _worker_counts(cores)
    out: dict = {"cores": cores, "laps_per_run": laps, "runs_per_worker": runs_per_worker,
                 "rounds": rounds, "summary_only": True,
                 "load_average_1min_before": round(os.getloadavg()[0], 2),
                 "machine_probe_us_per_plant_step_before": _machine_probe_us()}
    pools = {}
    timed: dict[int, list[tuple[float, list]]] = {w: [] for w in counts}
    try:
        for w in counts:
            pools[w] = LocalPool(w)
            warm_workers(pools[w], build_config(overrides={"run": {"laps": 1, "seed": 100}}))
        for _ in range(rounds):
            for w in counts:
                jobs = [RunJob(build_config(overrides={"run": {"laps": laps, "seed": 1 + k}}),
                               None, True) for k in range(w * runs_per_worker)]
                t0 = time.perf_counter()
                rows = [row for _, row in pools[w].map_completed(run_job, jobs)]
                timed[w].append((time.perf_counter() - t0, rows))
                bad = [r for r in rows if isinstance(r, Exception)]
                if bad:
                    raise bad[0]
    finally:
        for pool in pools.values():
            pool.close()
    rates = {w: [60.0 * len(rows) / wall for wall, rows in timed[w]] for w in counts}
    for w in counts:
        rows = [r for _, batch in timed[w] for r in batch]
        peak: dict[int, float] = {}
        for r in rows:
            peak[r["worker_pid"]] = max(peak.get(r["worker_pid"], 0.0), r["peak_rss_mb"])
        busy = statistics.median(sum(r["wall_s"] for r in batch) / (w * wall)
                                 for wall, batch in timed[w])
        out[f"workers_{w}"] = {
            "runs": len(rows), "runs_per_min": round(statistics.median(rates[w]), 2),
            "runs_per_min_per_round": [round(x, 2) for x in rates[w]],
            "mean_run_wall_s": round(statistics.mean(r["wall_s"] for r in rows), 3),
            "mean_run_cpu_s": round(statistics.mean(r["cpu_s"] for r in rows), 3),
            "busy_fraction": round(busy, 3),
            "peak_rss_mb_per_worker": sorted(round(v, 1) for v in peak.values())}
        _progress(f"sweep: {w} worker(s): {out[f'workers_{w}']['runs_per_min']} runs/min, "
                  f"peak {max(peak.values()):.0f} MB per worker")
    one_cpu = out["workers_1"]["mean_run_cpu_s"]
    out["parallel_efficiency"] = {
        str(w): round(statistics.median(rates[w][r] / (w * rates[1][r]) for r in range(rounds)), 3)
        for w in counts}
    out["parallel_efficiency_per_round"] = {
        str(w): [round(rates[w][r] / (w * rates[1][r]), 3) for r in range(rounds)] for w in counts}
    out["parallel_efficiency_cpu"] = {
        str(w): round(one_cpu / out[f"workers_{w}"]["mean_run_cpu_s"]
                      * out[f"workers_{w}"]["busy_fraction"], 3) for w in counts}
    out["peak_rss_mb_per_worker_max"] = max(max(out[f"workers_{w}"]["peak_rss_mb_per_worker"])
                                            for w in counts)
    out["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    out["machine_probe_us_per_plant_step_after"] = _machine_probe_us()
    return out


# ---- report: the figures and report.md of a 4-lap session ---------------------------------------

def bench_report(tmp: Path, warm_runs: int = 3) -> dict:
    """Seconds to write the report of one simulated 4-lap oval session: `dozer-tui sessions
    report` in a fresh process (interpreter, imports, figures, report.md), then `write_report`
    in this process, the first call (matplotlib imported) and the median of `warm_runs` more,
    with the median time of each figure."""
    import statistics
    import subprocess

    cfg = build_config("nominal", overrides={"run": {"seed": SEEDS[0], "laps": 4}})
    result, summary, path = run_simulated(cfg, tmp / "report-sessions")
    if result.status != "completed":
        return {"status": result.status, "reason": result.reason}
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "dozer_tui", "sessions", "report", str(path),
                           "--out", str(tmp / "report-cli")], capture_output=True, text=True)
    cli_s = time.perf_counter() - t0
    if proc.returncode != 0:
        return {"status": "failed", "reason": (proc.stderr or proc.stdout).strip()[-300:]}

    import core.report as report_module
    from core.report import write_report

    timed: dict[str, list[float]] = {}
    originals = {name: getattr(report_module, name)
                 for name in ("figure_8", "figure_9", "track_map", "histograms")}

    def timing(name, draw):
        def wrapper(*args, **kwargs):
            t = time.perf_counter()
            try:
                return draw(*args, **kwargs)
            finally:
                timed.setdefault(name, []).append(time.perf_counter() - t)
        return wrapper

    t0 = time.perf_counter()
    write_report(path, out_dir=tmp / "report-cold")
    cold_s = time.perf_counter() - t0
    warm = []
    try:
        for name, draw in originals.items():  # write_report calls the names it imported
            setattr(report_module, name, timing(name, draw))
        for i in range(warm_runs):
            t0 = time.perf_counter()
            write_report(path, out_dir=tmp / f"report-warm-{i}")
            warm.append(time.perf_counter() - t0)
    finally:
        for name, draw in originals.items():
            setattr(report_module, name, draw)
    return {"laps": 4, "samples": summary.get("samples"),
            "cli_s": round(cli_s, 2), "in_process_cold_s": round(cold_s, 2),
            "in_process_warm_median_s": round(statistics.median(warm), 2),
            "in_process_warm_min_s": round(min(warm), 2),  # the least disturbed by other load
            "figure_median_s": {k: round(statistics.median(v), 3) for k, v in timed.items()}}
