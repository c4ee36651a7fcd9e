"""`dozer-tui sessions list | show | report | recover | export`: the session store from the
command line."""

from __future__ import annotations

import argparse
from pathlib import Path

from core.analysis import format_cell as _fmt
from core.analysis import format_rms_table
from core.interfaces import ConfigError
from core.session import (
    SessionError,
    describe_left_out,
    export_session,
    find_session,
    guided_point_name,
    list_sessions,
    load_session,
    read_manifest,
    recompute_summary,
    recover_crashed,
    resolve_sessions_dir,
)
from core.session.reader import samples_cut_short
from core.session.schema import KIND_CALIBRATION, session_kind

from ..recordings import add_sessions_dir_argument


def register(subparsers) -> None:
    parser = subparsers.add_parser("sessions",
                                   help="list, show, report, recover or export saved sessions",
                                   description="The saved sessions (one folder per run).")
    sub = parser.add_subparsers(dest="sessions_command", metavar="ACTION", required=True)

    def add(name: str, help_text: str, handler) -> argparse.ArgumentParser:
        action = sub.add_parser(name, help=help_text, description=help_text)
        add_sessions_dir_argument(action)
        action.set_defaults(func=handler)
        return action

    add("list", "table of the sessions, newest first", _list)
    show = add("show", "RMS tables (measured and true) of one session", _show)
    show.add_argument("path", metavar="PATH", help="session folder or its name")
    show.add_argument("--recompute", action="store_true",
                      help="recompute the summary from samples.csv instead of reading summary.json")
    show.add_argument("--exclude-laps", default=None, metavar="N,N",
                      help="laps left out of 'All Laps' (with --recompute; default: as recorded)")
    report = add("report", "figures (PNG) and report.md of one session, compared with others",
                 _report)
    report.add_argument("path", metavar="SESSION", help="session folder or its name")
    report.add_argument("--compare", nargs="+", default=[], metavar="SESSION",
                        help="sessions to compare with (Table 3, figures side by side)")
    report.add_argument("--out", default=None, metavar="DIR",
                        help="folder for report.md and the figures (default: SESSION/report/)")
    report.add_argument("--excluded-laps", default=None, metavar="LIST|none",
                        help="laps of SESSION left out of 'All Laps', e.g. 1 or 1,2, or none "
                             "(default: its manifest's; an open path leaves out its run-in "
                             "instead of lap 1); compared sessions keep their own")
    add("recover", "close sessions left 'running' by a process that died, as crashed", _recover)
    export = add("export", "zip a session folder", _export)
    export.add_argument("path", metavar="PATH", help="session folder or its name")
    export.add_argument("out", metavar="OUT.zip|DIR/",
                        help="zip file to write, or a folder to write <session>.zip into")


def _sessions_dir(args, writable: bool = False) -> Path:
    """The sessions folder, to read (list, show, export from, report from: a read-only archive
    will do) unless `writable` (recover writes into it)."""
    return resolve_sessions_dir(getattr(args, "sessions_dir", None), writable=writable)


def _session_path(args, name: str | None = None) -> Path:
    return find_session(args.path if name is None else name, getattr(args, "sessions_dir", None))




def _list(args) -> int:
    rows = list_sessions(_sessions_dir(args))
    if not rows:
        print(f"no sessions in {_sessions_dir(args)}")
        return 0
    head = ("session", "status", "trajectory", "laps", "pre-ctl", "filter", "profile",
            "RMS mm", "true mm")
    table = [head] + [(r["name"], _fmt(r["status"]), _fmt(r["trajectory"]), _fmt(r["laps"]),
                       _fmt(r["precontrol"]), _fmt(r["filter"]), _fmt(r["sim_profile"]),
                       _fmt(r["total_rms_mm"]), _fmt(r["true_total_rms_mm"])) for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(len(head))]
    for row in table:
        print("  ".join(cell.ljust(w) if i < 7 else cell.rjust(w)
                        for i, (cell, w) in enumerate(zip(row, widths))).rstrip())
    for r in rows:
        if r["status"] == "damaged":
            print(f"damaged: {r['name']}: {r['exit_reason']}")
    if any(r["status"] == "crashed?" for r in rows):
        print("crashed?: its process is gone; `dozer-tui sessions recover` closes it as crashed")
    return 0


def _show(args) -> int:
    path = _session_path(args)
    session = load_session(path)
    m = session.manifest
    if session_kind(m) == KIND_CALIBRATION:
        return _show_calibration(path, session)
    cut_short = samples_cut_short(path, m)
    if args.recompute or session.summary is None or cut_short:
        excluded = None
        if args.exclude_laps is not None:
            excluded = parse_lap_list(args.exclude_laps, "--exclude-laps")
        summary = recompute_summary(path, excluded)
        origin = "recomputed from samples.csv"
        if cut_short:
            origin += (f"; it holds fewer rows than the {m['samples_written']} written: "
                       f"summary.json is stale")
    else:
        summary = session.summary
        origin = "summary.json"
    print(f"session   {path}")
    reason = f" ({m['exit_reason']})" if m.get("exit_reason") else ""
    print(f"status    {m.get('status')}{reason}")
    print(f"created   {m.get('created_utc', '-')}   laps completed {_fmt(m.get('laps_completed'))}")
    print(f"samples   {summary.get('samples', 0)}   laps {summary.get('laps', [])}   "
          f"left out {describe_left_out(summary)}   ({origin})   point {guided_point_name(m)}")
    for name, n in session.rows_skipped.items():
        print(f"skipped   {n} malformed rows of {name}")
    print()
    point = guided_point_name(m)
    print(format_rms_table(summary, f"Measured RMS of the lateral deviation of the {point}",
                           "rms_mm"))
    print()
    print(format_rms_table(summary, f"True RMS of the lateral deviation of the {point} "
                                    f"(simulator)", "true_rms_mm"))
    return 0


def _show_calibration(path: Path, session) -> int:
    from core.calibration.report import format_calibration_session

    m = session.manifest
    reason = f" ({m['exit_reason']})" if m.get("exit_reason") else ""
    print(f"session   {path}   (a calibration session: drives, not laps)")
    print(f"status    {m.get('status')}{reason}")
    print(f"created   {m.get('created_utc', '-')}   samples {m.get('samples_written', '-')}")
    print()
    print(format_calibration_session(m, session.summary))
    return 0


def parse_lap_list(text: str, option: str) -> list[int]:
    """"1", "1,2" or "none" (no lap left out) -> the laps; ConfigError naming `option` otherwise."""
    text = text.replace(" ", "")
    if text.lower() in ("none", ""):
        return []
    try:
        laps = [int(x) for x in text.split(",") if x]
    except ValueError:
        laps = None
    if not laps or any(x < 1 for x in laps):
        raise ConfigError(f"{option}: expected lap numbers such as 1 or 1,2, or none, "
                          f"got {text!r}")
    return laps


def _report(args) -> int:
    from core.report import ReportWriteError, write_report  # matplotlib only for this command

    try:
        main = _session_path(args)
        others = [_session_path(args, name) for name in args.compare]
        excluded = (None if args.excluded_laps is None
                    else parse_lap_list(args.excluded_laps, "--excluded-laps"))
        report = write_report(main, others, args.out, excluded_laps=excluded)
    except ReportWriteError:  # a full disk: the run of the command failed (exit 1)
        raise
    except SessionError as exc:  # a path that is not a session is bad input
        raise ConfigError(str(exc)) from None
    print(f"report: {report.markdown}")
    for path in report.figures:
        print(f"figure: {path}")
    return 0


def _recover(args) -> int:
    directory = _sessions_dir(args, writable=True)
    damaged: list[tuple[Path, str]] = []
    recovered = recover_crashed(directory, damaged=damaged)
    if not recovered and not damaged:
        print(f"no crashed sessions in {directory}")
    for path in recovered:
        print(f"closed as {read_manifest(path).get('status')}: {path}")
    for path, why in damaged:
        print(f"damaged, left as it is: {path}: {why}")
    return 1 if damaged else 0


def _export(args) -> int:
    skipped: list[str] = []
    out = export_session(_session_path(args), args.out, skipped=skipped)
    print(out)
    for link in skipped:
        print(f"not exported (a link, never followed): {link}")
    return 0
