"""`dozer-tui sessions replay SESSION`: the session's Kalman filter run again offline over its
measurements and commands (core.estimation), its innovations' statistics printed and written
with the filtered track to SESSION/replay/ (or --out). Never imports textual.
"""

from __future__ import annotations

import argparse
import math

from core.interfaces import ConfigError

from ..recordings import add_recording_arguments, load_recordings


def register(subparsers) -> None:
    """Add `replay` to the actions of the `sessions` command (registered before this one)."""
    sessions = subparsers.choices["sessions"]
    # argparse has no public way to reach a parser's subcommands once it is built
    actions = next(a for a in sessions._actions if isinstance(a, argparse._SubParsersAction))
    text = ("run the session's Kalman filter again over its measurements and commands: "
            "filtered track, innovations, NIS")
    parser = actions.add_parser("replay", help=text, description=text + ". With the run's own "
                                "settings the replay reproduces the run's filtered states "
                                "exactly; --config and --calibration replay it with others.")
    add_recording_arguments(
        parser,
        config_help="settings applied over the session's own (e.g. the [filter] table "
                    "`dozer-tui filter fit` wrote)",
        calibration_help="steering calibration for the filter's motion model instead of the "
                         "session's (its map and lag)")
    parser.add_argument("path", metavar="SESSION", help="session folder or its name")
    parser.add_argument("--out", metavar="DIR",
                        help="folder for innovations.csv, track.csv, summary.json "
                             "(default SESSION/replay/)")
    parser.set_defaults(func=handler)


def handler(args) -> int:
    from pathlib import Path

    from core.estimation import innovation_stats, replay, truth_errors, write_replay
    from core.estimation.replay import NIS_BAND, WARMUP_UPDATES, reproduction

    (rec,) = load_recordings(args, [args.path], require_filter=True)
    result = replay(rec)
    stats = innovation_stats([result])
    truth = truth_errors(result) if rec.simulated else None
    same = reproduction(result)
    settings = "the run's own" if rec.own_settings else ", ".join(
        f"{name} {value}" for name, value in (("--config", args.config),
                                              ("--calibration", args.calibration)) if value)
    print(f"replay    {rec.path}")
    print(f"settings  {settings}")
    print(f"filter    {len(rec.measurements)} positions, {int((result.accepted == 0).sum())} "
          f"rejected by the gate, {result.forced} forced back in; {len(rec.samples['t_s'])} "
          f"control cycles")
    for note in rec.notes:
        print(f"note      {note}")
    if same["rows"]:
        if same["equal"] == same["rows"]:
            verdict = f"exactly: all {same['rows']} cycles equal to the last bit"
        else:
            verdict = (f"{same['equal']} of {same['rows']} cycles equal; largest difference "
                       f"{same['max_pos_m']:.3g} m, {same['max_heading_rad']:.3g} rad")
        print(f"run's filtered states (pred_cg_*): reproduced {verdict}")
    print()
    _print_stats(stats, WARMUP_UPDATES, NIS_BAND)
    if truth is not None:
        print()
        _print_truth(truth)
    out = Path(args.out) if args.out else rec.path / "replay"
    summary = {"session": rec.name, "settings": settings, "filter": _filter_dict(rec),
               "innovations": stats, "reproduction": same, "truth": truth, "notes": rec.notes}
    try:
        paths = write_replay(result, out, summary)
    except OSError as exc:
        raise ConfigError(f"cannot write the replay to {out}: {exc.strerror or exc}") from None
    print()
    for path in paths:
        print(f"wrote     {path}")
    return 0


def _filter_dict(rec) -> dict:
    from core.config import to_dict

    return to_dict(rec.cfg.filter)


def _print_stats(stats: dict, warmup: int, band: tuple[float, float]) -> None:
    if not stats.get("updates"):
        print("innovations: none scored (the session is too short)")
        return
    print(f"innovations ({stats['updates']} updates after the first {warmup}):")
    print(f"  mean NIS {stats['mean_nis']:.3f} (expected 2 if the filter's noise is right; "
          f"below: it assumes too much noise, above: too little)")
    print(f"  outside the 95 % band [{band[0]:.3f}, {band[1]:.2f}]: "
          f"{100 * stats['outside_95']:.1f} % (expected 5 %)")
    print(f"  RMS along the line of sight {stats['rms_los_mm']:.3f} mm "
          f"(the filter expects {stats['predicted_los_mm']:.3f}), across "
          f"{stats['rms_cross_mm']:.3f} mm (expects {stats['predicted_cross_mm']:.3f})")


def _print_truth(truth: dict) -> None:
    print(f"estimate against the simulator's truth (the prism; {truth['rows']} cycles of the "
          f"laps the summary counts):")
    for key, what in (("epoch", "at the measurement epoch (filtered, after fusing the newest "
                                "position)"),
                      ("command", "at the command time (predicted, what the law acted on; "
                                  "truth interpolated between epochs)")):
        t = truth[key]
        if t["rows"] == 0 or not math.isfinite(t["rms_across_mm"]):
            print(f"  {what}: no cycles")
            continue
        print(f"  {what}: RMS across the path {t['rms_across_mm']:.3f} mm, along "
              f"{t['rms_along_mm']:.3f} mm")
