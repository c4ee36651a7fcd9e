"""report.md: the paper's Table 2 per session, Table 3 when comparing, the settings, the
calibration, the controller and the figures (relative links), as GitHub-flavoured Markdown."""

from __future__ import annotations

import os
from pathlib import Path

from ..analysis import CELL_KEYS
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
        return ["(no lap that counts: the run ended before one)"]
    lines = _head("[mm]")
    for key in sorted(table["laps"], key=int):
        lines.append(_row(f"Lap {key}", table["laps"][key]))
    lines.append(_row("All Laps", table.get("all")))
    return lines


def table_3(sessions: list[ReportSession], which: str = "rms_mm") -> list[str]:
    """One row per session: its "All Laps" cells, in mm."""
    lines = _head("session")
    for rs in sessions:
        lines.append(_row(f"{rs.name}<br>{rs.label}", (rs.summary.get(which) or {}).get("all")))
    return lines


def _value(v) -> str:
    if isinstance(v, bool):
        return "on" if v else "off"
    if v is None:
        return "-"
    if isinstance(v, dict):
        return ", ".join(f"{k} {_value(x)}" for k, x in v.items())
    if isinstance(v, (list, tuple)):
        return ", ".join(_value(x) for x in v) or "none"
    return str(v).replace("|", "\\|")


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
        ("trajectory", f"{traj.get('name', '-')} ({traj.get('length_m', '-')} m, guided point "
                       f"{traj.get('guided_point', '-')})"),
        ("laps completed / asked", f"{m.get('laps_completed')} / {m.get('laps')}"),
        ("speed [m/s]", m.get("speed_mps")),
        ("pre-control", m.get("precontrol")),
        ("Kalman filter", m.get("filter")),
        ("laps left out of All Laps", rs.summary.get("excluded_laps")),
        ("samples", rs.summary.get("samples")),
        ("total station", m.get("total_station")),
        ("simulator profile, seed", f"{m.get('sim_profile') or '-'}, {m.get('seed')}"),
        ("software", f"{m.get('software_version')} ({m.get('git_revision') or 'no revision'})"),
    ]


def _link(target: Path, out_dir: Path) -> str:
    return Path(os.path.relpath(target, out_dir)).as_posix()


def report_text(sessions: list[ReportSession], figures: dict[str, Path], out_dir: Path) -> str:
    """The whole report.md: sessions[0] is the session reported on, the others compared."""
    main = sessions[0]
    cfg = main.manifest.get("config") or {}
    out = [f"# Session {main.name}", "", main.label, ""]
    for n, rs in enumerate(sessions):
        what = "" if n == 0 else f" (compared: {rs.name})"
        out += [f"## Table 2: RMS of the lateral deviation{what}", "",
                f"{rs.label}; laps left out: {_value(rs.summary.get('excluded_laps'))}.", ""]
        out += table_2(rs.summary)
        if rs.summary.get("true_rms_mm"):
            out += ["", "True RMS (simulator truth of the guided point):", ""]
            out += table_2(rs.summary, "true_rms_mm")
        out.append("")
    if len(sessions) > 1:
        out += ["## Table 3: comparison of the sessions (All Laps, RMS [mm])", ""]
        out += table_3(sessions)
        if all(rs.summary.get("true_rms_mm") for rs in sessions):
            out += ["", "True RMS (simulator truth):", ""] + table_3(sessions, "true_rms_mm")
        out.append("")
    out += ["## Figures", ""]
    for title, path in figures.items():
        out += [f"### {title}", "", f"![{title}]({_link(path, out_dir)})", ""]
    out += ["## Settings", ""] + _key_table(_settings(main)) + [""]
    out += ["## Calibration", "", f"Steering (p to curvature): {_value(main.manifest.get('calibration'))}.", ""]
    cal_png = main.path / "calibration.png"
    if cal_png.is_file():
        out += [f"![calibration]({_link(cal_png, out_dir)})", ""]
    out += ["## Controller", ""] + _key_table(list((cfg.get("controller") or {}).items())) + [""]
    if cfg.get("filter"):
        out += ["## Kalman filter", ""] + _key_table(list(cfg["filter"].items())) + [""]
    if len(sessions) > 1:
        out += ["## Compared sessions", ""]
        for rs in sessions[1:]:
            out += [f"- `{rs.path}`: {rs.label}"]
        out.append("")
    return "\n".join(out)
