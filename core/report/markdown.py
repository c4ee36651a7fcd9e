"""report.md: the paper's Table 2 per session, Table 3 when comparing, the settings, the
calibration, the controller and the figures (relative links), as GitHub-flavoured Markdown."""

from __future__ import annotations

import os
from pathlib import Path

from ..analysis import CELL_KEYS
from ..session import describe_left_out, mixed_points_note
from ..trajectory import TrajectoryError
from ..trajectory.transform import RoadTransform
from .data import ReportSession


def _cell(value, bold: bool = False) -> str:
    if value is None:
        return "-"
    text = f"{value:.2f}"
    return f"**{text}**" if bold else text


def _row(label: str, cells: dict | None) -> str:
    cells = cells or {}
    return "| " + " | ".join([label] + [_cell(cells.get(k), k == "total") for k in CELL_KEYS]) + " |"


def _head(first: str) -> list[str]:
    return ["| " + " | ".join([first, *CELL_KEYS]) + " |",
            "|" + "---|" + "---:|" * len(CELL_KEYS)]


def table_2(summary: dict, which: str = "rms_mm") -> list[str]:
    """Rows "Lap n" and "All Laps" of summary table `which`, in mm; the total in bold."""
    table = summary.get(which) or {}
    if not table.get("laps"):
        return [f"(no rows left to show: left out {describe_left_out(summary)}, "
                f"laps recorded {_value(summary.get('laps'))})"]
    lines = _head("[mm]")
    for key in sorted(table["laps"], key=int):
        lines.append(_row(f"Lap {key}", table["laps"][key]))
    lines.append(_row("All Laps", table.get("all")))
    return lines


def table_3(sessions: list[ReportSession], which: str = "rms_mm") -> list[str]:
    """One row per session: its "All Laps" cells, in mm, and the point it measures."""
    lines = _head("session")
    for rs in sessions:
        lines.append(_row(f"{rs.name}<br>{rs.label}; {rs.guided_point}",
                          (rs.summary.get(which) or {}).get("all")))
    return lines


def _value(v) -> str:
    if isinstance(v, bool):
        return "on" if v else "off"
    if v is None:
        return "-"
    if isinstance(v, dict):
        return ", ".join(f"{k} {_value(x)}" for k, x in v.items()) or "none"
    if isinstance(v, (list, tuple)):
        return ", ".join(_value(x) for x in v) or "none"
    return str(v).replace("|", "\\|")


def _metres(v) -> str:
    return f"{v:.3f} m" if isinstance(v, (int, float)) and not isinstance(v, bool) else "- m"


def _controller_pairs(rs: ReportSession) -> list[tuple[str, object]]:
    """The controller's settings, with the guided point the session's (never empty) and lengths
    to the millimetre."""
    cfg = rs.manifest.get("config") or {}
    pairs = []
    for k, v in (cfg.get("controller") or {}).items():
        if k == "guided_point" and not v:
            v = f"{rs.guided_point} (the trajectory's)"
        elif isinstance(v, float) and k.endswith("_m"):
            v = _metres(v)
        elif isinstance(v, float):
            v = f"{v:.6g}"
        pairs.append((k, v))
    return pairs


def _key_table(pairs: list[tuple[str, object]]) -> list[str]:
    return ["| setting | value |", "|---|---|"] + [f"| {k} | {_value(v)} |" for k, v in pairs]


def _settings(rs: ReportSession) -> list[tuple[str, object]]:
    m = rs.manifest
    traj = m.get("trajectory") or {}
    traj = traj if isinstance(traj, dict) else {"name": traj}
    return [
        ("status", f"{m.get('status')} ({m.get('exit_reason') or '-'})"),
        ("created (UTC)", m.get("created_utc")),
        ("mode", m.get("mode")),
        ("trajectory", f"{traj.get('name', '-')} ({_metres(traj.get('length_m'))}, "
                       f"{'closed' if traj.get('closed', True) else 'open'}, guided point "
                       f"{rs.guided_point})"),
        ("laps completed / asked", f"{m.get('laps_completed')} / {m.get('laps')}"),
        ("speed [m/s]", m.get("speed_mps")),
        ("pre-control", m.get("precontrol")),
        ("Kalman filter", m.get("filter")),
        ("left out of All Laps", describe_left_out(rs.summary)),
        ("samples", rs.summary.get("samples")),
        ("total station", m.get("total_station")),
        ("simulator profile, seed", f"{m.get('sim_profile') or '-'}, {m.get('seed')}"),
        ("software", f"{m.get('software_version')} ({m.get('git_revision') or 'no revision'})"),
    ]


def design_table(rs: ReportSession) -> list[str]:
    """A path brought from a road design onto the floor: the transform, and each element's floor
    stations beside its design stations and design coordinates (as the manifest recorded them),
    so a result maps back to the road; [] for a path driven as its file has it."""
    traj = rs.manifest.get("trajectory")
    rec = traj.get("transform") if isinstance(traj, dict) else None
    if not rec:
        return []
    try:
        t = RoadTransform.from_record(rec)
    except TrajectoryError as exc:
        return [f"The design transform cannot be read: {exc}."]
    lines = [f"Brought from the road design: {t.describe()}.", "",
             "| element | floor stations [m] | design stations [m] | design E at start [m] | "
             "design N at start [m] |", "|---|---:|---:|---:|---:|"]
    for el in rec.get("elements") or []:
        try:
            s0, s1 = float(el["start_m"]), float(el["start_m"]) + float(el["length_m"])
            lines.append(f"| {el['kind']} | {s0:.3f} .. {s1:.3f} | {float(el['design_start_m']):.3f} .. "
                         f"{float(el['design_end_m']):.3f} | {float(el['design_e_m']):.3f} | "
                         f"{float(el['design_n_m']):.3f} |")
        except (KeyError, TypeError, ValueError):
            lines.append(f"| {_value(el)} | - | - | - | - |")
    return lines


def _link(target: Path, out_dir: Path) -> str:
    return Path(os.path.relpath(target, out_dir)).as_posix()


def report_text(sessions: list[ReportSession], figures: dict[str, Path], out_dir: Path) -> str:
    """The whole report.md: sessions[0] is the session reported on, the others compared."""
    main = sessions[0]
    cfg = main.manifest.get("config") or {}
    out = [f"# Session {main.name}", "", main.label, ""]
    for n, rs in enumerate(sessions):
        what = "" if n == 0 else f" (compared: {rs.name})"
        out += [f"## Table 2: RMS of the lateral deviation of the {rs.guided_point}{what}", "",
                f"{rs.label}; left out: {describe_left_out(rs.summary)}.", "",
                f"Measured ({rs.guided_point}):", ""]
        out += table_2(rs.summary)
        if rs.summary.get("true_rms_mm"):
            out += ["", f"True ({rs.guided_point}, simulator truth):", ""]
            out += table_2(rs.summary, "true_rms_mm")
        out.append("")
    if len(sessions) > 1:
        out += ["## Table 3: comparison of the sessions (All Laps, RMS [mm])", ""]
        note = mixed_points_note(rs.guided_point for rs in sessions)
        if note:
            out += [note, ""]
        out += ["Measured:", ""] + table_3(sessions)
        if all(rs.summary.get("true_rms_mm") for rs in sessions):
            out += ["", "True (simulator truth):", ""] + table_3(sessions, "true_rms_mm")
        out.append("")
    design = design_table(main)
    if design:
        out += ["## Trajectory: design stations", ""] + design + [""]
    out += ["## Figures", ""]
    for title, path in figures.items():
        out += [f"### {title}", "", f"![{title}]({_link(path, out_dir)})", ""]
    out += ["## Settings", ""] + _key_table(_settings(main)) + [""]
    out += ["## Calibration", "", f"Steering (p to curvature): {_value(main.manifest.get('calibration'))}.", ""]
    cal_png = main.path / "calibration.png"
    if cal_png.is_file():
        out += [f"![calibration]({_link(cal_png, out_dir)})", ""]
    out += ["## Controller", ""] + _key_table(_controller_pairs(main)) + [""]
    if cfg.get("filter"):
        out += ["## Kalman filter", ""] + _key_table(list(cfg["filter"].items())) + [""]
    if len(sessions) > 1:
        out += ["## Compared sessions", ""]
        for rs in sessions[1:]:
            out += [f"- `{rs.path}`: {rs.label}"]
        out.append("")
    return "\n".join(out)
