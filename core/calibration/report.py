"""The plain-text calibration report of `dozer-tui calibration show`: the table of each speed
and the fit quality of every drive."""

from __future__ import annotations

import math

from .model import Calibration


def _f(x: float | None, fmt: str, scale: float = 1.0) -> str:
    return "-" if x is None or not math.isfinite(x) else format(x * scale, fmt)


def format_calibration(cal: Calibration) -> str:
    """Plain-text report for `dozer-tui calibration show`: tables per speed and fit quality."""
    lines = [f"calibration '{cal.name}'  created {cal.created_utc}"]
    if cal.instrument:
        # one item a line: a narrow terminal shows each whole
        lines.append("instrument:")
        lines += [f"  {k}: {v}" for k, v in cal.instrument.items() if v not in ("", None)]
    if cal.vehicle:
        lines.append("vehicle:")
        lines += [f"  {k}: {v}" for k, v in cal.vehicle.items()]
    gauge_m, gauge_sigma_m = cal.effective_gauge()
    lines.append(f"effective gauge: {_f(gauge_m, '.4f')} +- {_f(gauge_sigma_m, '.4f')} m "
                 f"(eq. (9) fitted to every table)")
    lines.append("actuator lag: " + ("not identified (a calibration from before the lag fit)"
                                     if cal.actuator_lag_s is None else
                                     f"{cal.actuator_lag_s:.3f} +- "
                                     f"{_f(cal.actuator_lag_sigma_s, '.3f')} s "
                                     f"(start transients of {sum(d.lag_s is not None for d in cal.drives)} drives)"))
    choice = cal.map_choice
    lines.append("steering map: " + ("PCHIP table (a calibration from before the map choice)"
                                     if choice is None else f"{choice.map}: {choice.reason}"))
    for c in cal.curves:
        k0, k1 = c.kappa_range
        lines += ["", f"speed {c.speed_mps:.3f} m/s: curvature {k0:+.3f}..{k1:+.3f} 1/m, "
                      f"{len(c.points)} points, extrapolation {c.extrapolation}, "
                      f"fitted gauge {_f(c.effective_gauge_m(), '.4f')} m",
                  f"  {'kappa[1/m]':>10} {'p[%]':>8} {'SE[1/m]':>10} {'SE[%]':>6} "
                  f"{'repeats':>7} {'scatter':>8}  note"]
        for q in c.points:
            note = ""
            if len(q.p_values) > 1:
                band = f"p {min(q.p_values):g}..{max(q.p_values):g}"
                note = f"dead zone {band}" if q.dead_zone else f"merged {band}"
            rel = q.sigma_kappa / abs(q.kappa) if q.kappa else None
            lines.append(f"  {q.kappa:+10.4f} {q.p:8.2f} {q.sigma_kappa:10.4f} "
                         f"{_f(rel, '6.2f', 100.0):>6} {q.n_repeats:7d} {q.scatter:8.4f}  {note}")
        drives = sorted(cal.drives_at(c.speed_mps), key=lambda d: (d.p, d.repeat))
        if drives:
            lines.append(f"  {'p':>6} {'rep':>3} {'kind':>9} {'kappa':>8} {'SE':>7} {'R_prism':>8} "
                         f"{'R_cg':>8} {'s_r[mm]':>7} {'rms[mm]':>7} {'outl':>4} {'turn[deg]':>9} "
                         f"{'path[m]':>7} {'lag[s]':>6}  notes")
            for d in drives:
                lines.append(
                    f"  {d.p:6.1f} {d.repeat:3d} {d.kind:>9} {d.kappa_1pm:+8.4f} "
                    f"{_f(d.sigma_kappa, '7.4f'):>7} "
                    f"{_f(d.radius_prism_m, '8.4f'):>8} {_f(d.radius_cg_m, '8.4f'):>8} "
                    f"{_f(d.sigma_r_m, '7.3f', 1e3):>7} {d.residual_rms_m * 1e3:7.2f} "
                    f"{d.outliers:4d} {math.degrees(d.heading_change_rad):9.1f} "
                    f"{d.path_length_m:7.2f} {_f(d.lag_s, '6.3f'):>6}  {d.notes}")
    return "\n".join(lines)


def format_calibration_session(manifest: dict, summary: dict | None) -> str:
    """The drives of a calibration session, for `sessions show`."""
    s = summary or {}
    lines = [f"calibration {manifest.get('calibration', '-')}: "
             f"{s.get('drives_completed', manifest.get('drives_completed', 0))} of "
             f"{manifest.get('drives_planned', '-')} drives fitted",
             f"{'drive':>5} {'speed':>6} {'p':>7} {'rep':>3} {'end':<15} {'kind':<9} "
             f"{'kappa[1/m]':>10} {'SE[1/m]':>8} {'points':>6}"]
    for d in s.get("drives", []):
        lines.append(f"{d['drive']:>5} {d['speed_mps']:>6.3f} {d['p']:>7.2f} {d['repeat']:>3} "
                     f"{d['end']:<15} {d['kind']:<9} {d['kappa_1pm']:>+10.4f} "
                     f"{d['sigma_kappa_1pm']:>8.4f} {d['points']:>6}")
    return "\n".join(lines)
