"""Which bench sections exist and the one place that runs them (in a temporary folder, on the
seeds); the command line is `commands/bench.py`.
"""

from __future__ import annotations

import time
from pathlib import Path

from .accuracy import bench_calibration, bench_controllers, bench_rms
from .common import _progress
from .designs import bench_landxml
from .instruments import bench_geocom, bench_hil
from .realtime import bench_realtime
from .resources import bench_memory, bench_point_file, bench_report
from .sweep import bench_sweep

SECTIONS = ("realtime", "rms", "calibration", "geocom", "tui", "controllers", "memory", "report",
            "pointfile", "landxml")
SLOW_SECTIONS = ("hil", "sweep")  # hil: real time, 4 laps take 7.5 minutes; sweep: minutes


def bench_tui(tmp: Path) -> dict:
    """The `tui` section measures the app itself: textual loads for this section only."""
    from ..tui.bench import bench_tui as measure  # the one way from the headless bench into the app

    return measure(tmp)


def run_sections(wanted: list[str], seeds: tuple[int, ...], tmp: Path) -> dict:
    """Each section of `wanted` in turn, in the folder `tmp`: {section: its figures}."""
    runners = {
        "realtime": lambda: bench_realtime(tmp), "rms": lambda: bench_rms(tmp, seeds),
        "calibration": lambda: bench_calibration(tmp, seeds), "geocom": lambda: bench_geocom(tmp),
        "tui": lambda: bench_tui(tmp), "controllers": lambda: bench_controllers(tmp),
        "memory": lambda: bench_memory(tmp), "report": lambda: bench_report(tmp),
        "pointfile": lambda: bench_point_file(tmp), "landxml": lambda: bench_landxml(tmp),
        "hil": lambda: bench_hil(tmp),
        "sweep": bench_sweep,
    }
    report: dict = {}
    for section in wanted:
        _progress(f"{section} ...")
        t0 = time.perf_counter()
        report[section] = runners[section]()
        _progress(f"{section} done in {time.perf_counter() - t0:.1f} s")
    return report
