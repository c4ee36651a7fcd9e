"""Golden sessions: short simulated runs whose outcome, rows and calibration must not change unless
a commit changes behaviour on purpose; compared at physical tolerances, so they hold on any machine.

`python -m tests.golden [NAME ...]` records the scenarios (all, or those named) again into
`tests/fixtures/golden/NAME/`: `samples.csv.xz`, `measurements.csv.xz`, `outcome.json` (status,
exit reason, laps completed) and, for a calibrated scenario, `calibration.json`. The commit that
does so says why the behaviour changed. `versions.json` names the libraries they were recorded with
(shown when a comparison fails; it no longer decides how to compare).

Why tolerances, not bytes: the last bit of a sum depends on the BLAS kernel OpenBLAS picks for the
CPU (`OPENBLAS_CORETYPE`), on numpy's own SIMD dispatch and on library releases. Measured on one
machine with four kernels (Prescott, Sandybridge, Haswell, SkylakeX; 1 or 2 threads), against
fixtures recorded on another CPU: the nominal scenarios differ by at most 2e-11 in p and 1e-15 m
in a position, the calibrated run's fit (actuator lag) by 1e-9 s, 2e-7 of its standard error.
The tolerances below are three or more orders of magnitude above that and below any change of
behaviour (a gain changed by 0.1 % or a prism offset by 0.1 mm is caught, see the tests).

What is compared (`compare_session`, `compare_calibration`):
- the outcome, the CSV headers, the row counts and every text field (segment, source, flags, lap
  numbers, return codes): exactly;
- every number within the tolerance of its column's unit (`TOLERANCE_BY_UNIT`): positions within
  1 um, heading within 1 urad, track speeds within 1 um/s, voltages within 0.01 mV (a hundredth
  of the box's DAC step), times within 1 us, p within 0.001 (what the PID makes of about 0.1 um),
  a law's curvature terms within 1e-6 1/m and its integral within 1e-6 m s;
- the RMS of the measured and the true lateral deviation per lap and segment within 0.01 mm;
- a calibration: the same speeds, nodes, drives and dead zones; each node's curvature, each
  drive's curvature and lag, the actuator lag and the effective gauges within one standard error
  (the golden's own) of the golden value.

The calibrated scenario is two runs. `--calibrate` drives and fits the calibration, and only that
calibration (and the run's outcome) is compared. The laps are compared from a second run through
the committed calibration file (`--calibration`): the closed loop amplifies a last-bit difference
of the fit (1e-9 s in the lag became 6e-6 in p after one lap), and the simulated tracks quantise
their commands (2 mm/s steps in the stress profile), so a difference that reaches a quantisation
boundary becomes a whole step, and millimetres. Given the file, the loop is as deterministic as
the nominal runs (p within 3e-10 across kernels). The same machine still gives the same bytes
either way (`--calibrate` and `--calibration` of its file write identical rows); the byte-for-byte
checks belong to two runs on one machine (tests/test_lockstep.py and the TUI-against-batch tests).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import lzma
import math
import shutil
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "golden"
FILES = ("samples.csv", "measurements.csv")
OUTCOME = "outcome.json"
CALIBRATION = "calibration.json"
OUTCOME_FIELDS = ("status", "exit_reason", "laps_completed")
VERSIONS = FIXTURES / "versions.json"

# allowed absolute difference per column unit (core.session.schema.column_unit); a unit not
# named here ("1" for lap and rc, "-" for text and flags) must match exactly
TOLERANCE_BY_UNIT = {"m": 1e-6, "mm": 1e-3, "rad": 1e-6, "m/s": 1e-6, "V": 1e-5, "s": 1e-6,
                     "ms": 1e-3, "1/m": 1e-6, "m s": 1e-6}
# the steering ratio in percent and its parts: kp ~ 9000 per metre, 1e-3 ~ 0.1 um of deviation
TOLERANCE_BY_COLUMN = {"p": 1e-3, "p_ff": 1e-3, "p_fb": 1e-3}
RMS_TOLERANCE_MM = 0.01
RMS_COLUMNS = ("lat_dev_mm", "true_lat_dev_mm")
CALIBRATION_SIGMAS = 1.0  # how many of its standard errors a calibrated value may move
MAX_REPORTED = 12  # differences listed per comparison


@dataclass(frozen=True)
class Scenario:
    """A `dozer-tui --batch` run. `calibrate`: the laps run through the committed calibration
    file, and a separate `--calibrate` run pins that calibration."""

    args: tuple[str, ...]
    calibrate: bool = False

    def lap_args(self, name: str) -> list[str]:
        extra = ["--calibration", str(FIXTURES / name / CALIBRATION)] if self.calibrate else []
        return [*self.args, *extra]

    def calibration_args(self) -> list[str]:
        return [*self.args, "--calibrate"]


# one lap each: short, yet every segment kind is driven
SCENARIOS = {
    "oval-nominal-s3": Scenario(("--laps", "1", "--seed", "3")),
    "oval-stress-calibrated-s2": Scenario(("--laps", "1", "--seed", "2", "--sim-profile", "stress",
                                           "--speed", "0.15",
                                           "--config", str(FIXTURES / "wide-envelope.toml")),
                                          calibrate=True),
    "eight-nominal-raw-s7": Scenario(("--laps", "1", "--seed", "7", "--trajectory", "eight",
                                      "--no-precontrol", "--no-filter", "--speed", "0.15")),
}


# ---- running and recording -----------------------------------------------------------------

def run_batch(args: list[str], sessions_dir: Path) -> Path:
    """`dozer-tui --batch ARGS --sessions-dir DIR` in this process; returns its session folder."""
    import contextlib

    from dozer_tui.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(["--batch", *args, "--sessions-dir", str(sessions_dir)])
    if status != 0:
        raise RuntimeError(f"dozer-tui --batch {' '.join(args)} exited {status}: "
                           f"{err.getvalue().strip()[-2000:]}")
    line = [ln for ln in out.getvalue().splitlines() if ln.startswith("session: ")][-1]
    return Path(line.removeprefix("session: "))


def record(name: str, sessions_dir: Path, extra_args: Sequence[str] = ()) -> Path:
    """The scenario's lap run (through the committed calibration if it has one), with
    `extra_args` after its own."""
    return run_batch([*SCENARIOS[name].lap_args(name), *extra_args], sessions_dir)


def record_calibration(name: str, sessions_dir: Path) -> Path:
    """The calibrated scenario's `--calibrate` run; returns its session folder (which holds the
    fitted calibration.json)."""
    return run_batch(SCENARIOS[name].calibration_args(), sessions_dir)


def outcome_of(session: Path) -> dict:
    manifest = json.loads((session / "manifest.json").read_text())
    return {key: manifest.get(key) for key in OUTCOME_FIELDS}


def fixture_path(name: str, file: str) -> Path:
    return FIXTURES / name / (file + ".xz")


def read_fixture(name: str, file: str) -> bytes:
    return lzma.decompress(fixture_path(name, file).read_bytes())


def golden_outcome(name: str) -> dict:
    return json.loads((FIXTURES / name / OUTCOME).read_text())


def golden_calibration(name: str) -> dict:
    return json.loads((FIXTURES / name / CALIBRATION).read_text())


def library_versions() -> dict[str, str]:
    """The versions of the libraries whose rounding the fixtures' last digits depend on."""
    import platform

    import filterpy
    import numpy
    import scipy

    return {"python": platform.python_version(), "numpy": numpy.__version__,
            "scipy": scipy.__version__, "filterpy": filterpy.__version__}


def recorded_versions() -> dict[str, str]:
    return json.loads(VERSIONS.read_text()) if VERSIONS.exists() else {}


def _write_json(path: Path, data: dict) -> None:
    path.write_text(json.dumps(data, indent=2) + "\n")


def regenerate(names: list[str]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            folder = FIXTURES / name
            folder.mkdir(parents=True, exist_ok=True)
            if SCENARIOS[name].calibrate:
                fitted = record_calibration(name, Path(tmp) / (name + "-calibration"))
                shutil.copyfile(fitted / CALIBRATION, folder / CALIBRATION)
            session = record(name, Path(tmp) / name)
            for file in FILES:
                target = fixture_path(name, file)
                target.write_bytes(lzma.compress((session / file).read_bytes(), preset=9))
                print(f"{target}: {target.stat().st_size} bytes", file=sys.stderr)
            _write_json(folder / OUTCOME, outcome_of(session))
    _write_json(VERSIONS, library_versions())


# ---- comparing -------------------------------------------------------------------------------

def column_tolerance(column: str) -> float | None:
    """Allowed absolute difference of a numeric column; None: must be equal as text."""
    from core.session.schema import column_unit

    if column in TOLERANCE_BY_COLUMN:
        return TOLERANCE_BY_COLUMN[column]
    return TOLERANCE_BY_UNIT.get(column_unit(column))


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def _rows(data: bytes) -> list[list[str]]:
    return list(csv.reader(io.StringIO(data.decode())))


def compare_csv(golden: bytes, now: bytes, file: str = "") -> list[str]:
    """Where a session CSV differs from its golden beyond the tolerances: the header, the row
    count, then the first difference of each column. Empty when they agree."""
    rows_g, rows_n = _rows(golden), _rows(now)
    if not rows_g or not rows_n or rows_g[0] != rows_n[0]:
        return [f"{file}: header differs: golden {rows_g[:1]}, now {rows_n[:1]}"]
    header = rows_g[0]
    if len(rows_g) != len(rows_n):
        return [f"{file}: golden {len(rows_g) - 1} rows, now {len(rows_n) - 1}"]
    tolerances = [column_tolerance(c) for c in header]
    first: dict[str, str] = {}
    for line, (rg, rn) in enumerate(zip(rows_g[1:], rows_n[1:]), start=2):
        if rg == rn:
            continue
        if len(rg) != len(rn):
            return [f"{file} line {line}: golden {len(rg)} fields, now {len(rn)}"]
        for column, tol, g, n in zip(header, tolerances, rg, rn):
            if g == n or column in first:
                continue
            x, y = _number(g), _number(n)
            if tol is not None and x is not None and y is not None and abs(x - y) <= tol:
                continue
            within = f" (tolerance {tol:g})" if tol is not None else " (must be equal)"
            first[column] = f"{file} line {line}, {column}: golden {g!r}, now {n!r}{within}"
    return list(first.values())


def rms_cells(data: bytes) -> dict[str, dict]:
    """{column: core.analysis.rms_table with no lap excluded} of a samples.csv."""
    import numpy as np

    from core.analysis import rms_table

    rows = _rows(data)
    header, body = rows[0], rows[1:]
    col = {name: [r[i] for r in body] for i, name in enumerate(header)}
    lap = np.array([int(x or 0) for x in col["lap"]])
    out = {}
    for name in RMS_COLUMNS:
        if name in col:
            dev = np.array([float(x) if x else math.nan for x in col[name]])
            out[name] = rms_table(lap, col["segment"], dev, excluded_laps=())
    return out


def compare_rms(golden: bytes, now: bytes) -> list[str]:
    """Per lap and segment RMS of the lateral deviations, within RMS_TOLERANCE_MM."""
    out = []
    cells_g, cells_n = rms_cells(golden), rms_cells(now)
    for column, table_g in cells_g.items():
        table_n = cells_n.get(column, {"all": {}, "laps": {}})
        rows = {"all": (table_g["all"], table_n["all"])}
        for lap, cells in table_g["laps"].items():
            rows[f"lap {lap}"] = (cells, table_n["laps"].get(lap, {}))
        for label, (cg, cn) in rows.items():
            for segment, g in cg.items():
                n = cn.get(segment)
                if (g is None) != (n is None) or (g is not None
                                                  and abs(g - n) > RMS_TOLERANCE_MM):
                    out.append(f"RMS {column} {label} {segment}: golden {g}, now {n} "
                               f"(tolerance {RMS_TOLERANCE_MM} mm)")
    return out


def compare_outcome(golden: dict, now: dict) -> list[str]:
    return [f"{key}: golden {golden.get(key)!r}, now {now.get(key)!r}"
            for key in OUTCOME_FIELDS if golden.get(key) != now.get(key)]


def compare_session(name: str, session: Path) -> list[str]:
    """Everything in which a lap run's folder differs from the scenario's golden."""
    out = compare_outcome(golden_outcome(name), outcome_of(session))
    for file in FILES:
        golden, now = read_fixture(name, file), (session / file).read_bytes()
        out += compare_csv(golden, now, file)
        if file == "samples.csv":
            out += compare_rms(golden, now)
    return out


def _within(label: str, golden, now, sigma) -> list[str]:
    if golden is None or now is None or sigma is None:
        return [] if golden == now else [f"{label}: golden {golden!r}, now {now!r}"]
    if abs(now - golden) <= CALIBRATION_SIGMAS * sigma:
        return []
    return [f"{label}: golden {golden!r}, now {now!r} ({abs(now - golden) / sigma:.2g} standard "
            f"errors; tolerance {CALIBRATION_SIGMAS:g} = {CALIBRATION_SIGMAS * sigma:.3g})"]


def _same(label: str, golden: dict, now: dict, keys: tuple[str, ...]) -> list[str]:
    return [f"{label} {key}: golden {golden.get(key)!r}, now {now.get(key)!r}"
            for key in keys if golden.get(key) != now.get(key)]


def compare_calibration(golden: dict, now: dict) -> list[str]:
    """Where a calibration (as saved, a dict) differs from its golden: the structure exactly,
    the fitted values within CALIBRATION_SIGMAS of the golden's standard errors."""
    out = _same("calibration", golden, now, ("schema", "version", "vehicle", "speeds_mps"))
    gauge_sigma = golden.get("effective_gauge_sigma_m")
    out += _within("actuator_lag_s", golden.get("actuator_lag_s"), now.get("actuator_lag_s"),
                   golden.get("actuator_lag_sigma_s"))
    out += _within("effective_gauge_m", golden.get("effective_gauge_m"),
                   now.get("effective_gauge_m"), gauge_sigma)
    curves_g, curves_n = golden.get("curves", []), now.get("curves", [])
    if len(curves_g) != len(curves_n):
        return out + [f"curves: golden {len(curves_g)}, now {len(curves_n)}"]
    for cg, cn in zip(curves_g, curves_n):
        label = f"curve {cg.get('speed_mps')} m/s"
        out += _same(label, cg, cn, ("speed_mps", "extrapolation"))
        out += _within(f"{label} effective_gauge_m", cg.get("effective_gauge_m"),
                       cn.get("effective_gauge_m"), gauge_sigma)
        points_g, points_n = cg.get("points", []), cn.get("points", [])
        if len(points_g) != len(points_n):
            out.append(f"{label}: golden {len(points_g)} nodes, now {len(points_n)}")
            continue
        for pg, pn in zip(points_g, points_n):
            node = f"{label} node p={pg.get('p')}"
            out += _same(node, pg, pn, ("p", "p_values", "n_repeats", "dead_zone"))
            out += _within(f"{node} kappa", pg.get("kappa"), pn.get("kappa"),
                           pg.get("sigma_kappa"))
    drives_g, drives_n = golden.get("drives", []), now.get("drives", [])
    if len(drives_g) != len(drives_n):
        return out + [f"drives: golden {len(drives_g)}, now {len(drives_n)}"]
    for dg, dn in zip(drives_g, drives_n):
        label = f"drive {dg.get('speed_mps')} m/s p={dg.get('p')} #{dg.get('repeat')}"
        out += _same(label, dg, dn, ("speed_mps", "p", "repeat", "kind"))
        out += _within(f"{label} kappa_1pm", dg.get("kappa_1pm"), dn.get("kappa_1pm"),
                       dg.get("sigma_kappa"))
        out += _within(f"{label} lag_s", dg.get("lag_s"), dn.get("lag_s"), dg.get("lag_sigma_s"))
    return out


def report(name: str, differences: list[str]) -> str:
    shown = differences[:MAX_REPORTED]
    more = len(differences) - len(shown)
    return (f"{name} differs from its golden (recorded with {recorded_versions()}, running "
            f"{library_versions()}):\n  " + "\n  ".join(shown)
            + (f"\n  ... and {more} more" if more > 0 else ""))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.golden",
                                     description="Record the golden sessions again (after a change "
                                                 "of behaviour made on purpose).")
    parser.add_argument("names", nargs="*", metavar="NAME",
                        help=f"scenarios to record (default: all): {', '.join(SCENARIOS)}")
    args = parser.parse_args(argv)
    unknown = [n for n in args.names if n not in SCENARIOS]
    if unknown:
        parser.error(f"unknown scenario {', '.join(unknown)} (known: {', '.join(SCENARIOS)})")
    regenerate(args.names or list(SCENARIOS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
