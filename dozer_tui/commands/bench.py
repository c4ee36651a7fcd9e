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
a 200 000-point survey of a 5.5 km open road in projected coordinates, goal < 10 s), `landxml`
(design files of 1, 4 and 16 MB and one with a 300 000-point surface, goal < 5 s, each loaded in
a child process: MB, seconds, s/MB, peak RSS; and 100 MB of tiny elements, refused).
`hil` (4 laps in real time through both drivers, beside the pure simulator) runs only when asked,
and so does `sweep` (summary-only sweep runs per minute on one core and on all cores, the parallel
efficiency, the peak memory per worker).
Progress goes to stderr, JSON to stdout.
The sections themselves are in `dozer_tui.benchmarks`.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

from core.interfaces import ConfigError

from ..benchmarks.common import SEEDS
from ..benchmarks.sections import SECTIONS, SLOW_SECTIONS, run_sections


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="print speed, timing and accuracy figures as JSON")
    parser.add_argument("--only", default=",".join(SECTIONS),
                        help=f"comma-separated sections (default: {','.join(SECTIONS)}; also: "
                             f"{','.join(SLOW_SECTIONS)}, which runs in real time)")
    parser.add_argument("--seeds", default=",".join(map(str, SEEDS)), help="seeds of the RMS scenarios")
    parser.add_argument("--out", metavar="FILE.json", help="also write the JSON here")
    parser.set_defaults(func=handler)


def handler(args) -> int:
    wanted = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = [s for s in wanted if s not in SECTIONS + SLOW_SECTIONS]
    if unknown:
        raise ConfigError(f"unknown bench section(s) {', '.join(unknown)} (known: {', '.join(SECTIONS)})")
    seeds = tuple(int(s) for s in args.seeds.split(","))
    report: dict = {"seeds": list(seeds)}
    with tempfile.TemporaryDirectory(prefix="dozer-bench-") as tmpdir:
        report.update(run_sections(wanted, seeds, Path(tmpdir)))
    text = json.dumps(report, indent=2, default=lambda o: None if isinstance(o, float) and math.isnan(o) else str(o))
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0
