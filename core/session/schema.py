"""What a session folder holds: file names, statuses, the CSV columns with their units and
descriptions, and how a value becomes a CSV cell (what a reader without this program relies on).

CSV: "," delimiter, "." decimals, UTF-8 without BOM, "\\n" line ends, one header row, no comments;
floats at full precision (repr), empty cells for None/NaN, booleans as 1/0.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..interfaces import DozerError

SCHEMA_VERSION = 2
# Columns renamed since an older schema: version -> {samples.csv: {old name: new name}}. The
# reader maps a session written in that version (or any older one) to today's names.
RENAMED_COLUMNS: dict[int, dict[str, dict[str, str]]] = {
    1: {"samples.csv": {"filt_e_m": "pred_cg_e_m", "filt_n_m": "pred_cg_n_m",
                        "filt_heading_rad": "pred_heading_rad", "filt_used": "gate_accepted"}},
}
# completed: the laps were driven; stopped: the operator's normal stop before that; aborted: an
# emergency or safety stop, a fault or an error; crashed: the process died (closed on recovery).
STATUSES = ("running", "completed", "stopped", "aborted", "crashed")
FINAL_STATUSES = ("completed", "stopped", "aborted", "crashed")

MANIFEST = "manifest.json"
SAMPLES = "samples.csv"
MEASUREMENTS = "measurements.csv"
EVENTS = "events.jsonl"
SUMMARY = "summary.json"
RESERVED_FILES = (MANIFEST, SAMPLES, MEASUREMENTS, EVENTS, SUMMARY)

_GATE_ACCEPTED = ("1 if the Kalman filter's gate accepted the position (in samples.csv: the "
                  "tick's newest one) or it started the filter, 0 if rejected; empty without a "
                  "filter")

# name, unit, description. Units "1" = dimensionless, "-" = text / flag.
SAMPLE_COLUMN_INFO: list[tuple[str, str, str]] = [
    ("t_s", "s", "control-clock time of the tick (monotonic or simulated)"),
    ("lap", "1", "lap number, 1 = first lap; 0 = before the first lap"),
    ("segment", "-", "segment type at the station: straight, clothoid or circle"),
    ("station_m", "m", "arc length of the projection onto the reference trajectory"),
    ("meas_e_m", "m", "last measured prism Easting"),
    ("meas_n_m", "m", "last measured prism Northing"),
    ("lat_dev_mm", "mm", "lateral deviation of the measured prism, + = left of travel"),
    ("p", "1", "steering parameter p = 100 v_right / v_left"),
    ("v_left_mps", "m/s", "commanded left track speed"),
    ("v_right_mps", "m/s", "commanded right track speed"),
    ("u_left_v", "V", "left remote-control voltage"),
    ("u_right_v", "V", "right remote-control voltage"),
    ("pred_cg_e_m", "m", "Kalman filter's CG Easting predicted to the tick time t_s "
                          "(what the controller acts on; empty without a filter)"),
    ("pred_cg_n_m", "m", "Kalman filter's CG Northing predicted to the tick time t_s"),
    ("pred_heading_rad", "rad", "Kalman filter's heading predicted to t_s, counter-clockwise "
                                "from +Easting"),
    ("gate_accepted", "-", _GATE_ACCEPTED),
    ("p_ff", "1", "pre-control (feed-forward) part of p"),
    ("p_fb", "1", "PID (feedback) part of p"),
    ("ctrl_lat_dev_mm", "mm", "lateral deviation of the guided point the controller acts on"),
    ("meas_age_s", "s", "age of the newest measurement at the tick"),
    ("clipped", "-", "1 if a track speed was clipped to the maximum"),
    ("late_s", "s", "how late the loop woke for this cycle against its planned wake-up "
     "(0 in virtual and paced simulation time)"),
    ("true_e_m", "m", "simulator truth: prism Easting"),
    ("true_n_m", "m", "simulator truth: prism Northing"),
    ("true_lat_dev_mm", "mm", "simulator truth: lateral deviation of the prism"),
]
SAMPLE_COLUMNS = [name for name, _, _ in SAMPLE_COLUMN_INFO]

MEASUREMENT_COLUMN_INFO: list[tuple[str, str, str]] = [
    ("t_meas_s", "s", "control-clock epoch the position refers to"),
    ("t_arrival_s", "s", "control-clock time the position reached the PC"),
    ("e_m", "m", "prism Easting"),
    ("n_m", "m", "prism Northing"),
    ("h_m", "m", "prism height"),
    ("instrument_time_ms", "ms", "instrument's own time stamp, if it sends one"),
    ("rc", "1", "instrument return code (GeoCOM RC), 0 = ok"),
    ("source", "-", "which instrument produced the position"),
    ("filt_prism_e_m", "m", "Kalman-filtered prism Easting at t_meas_s, after fusing this "
                            "position (empty without a filter)"),
    ("filt_prism_n_m", "m", "Kalman-filtered prism Northing at t_meas_s, after fusing this "
                            "position"),
    ("gate_accepted", "-", _GATE_ACCEPTED),
]
MEASUREMENT_COLUMNS = [name for name, _, _ in MEASUREMENT_COLUMN_INFO]

# What a session recorded: `manifest["kind"]`; a manifest without one is a lap session.
KIND_LAPS = "laps"
KIND_CALIBRATION = "calibration"
SESSION_KINDS = (KIND_LAPS, KIND_CALIBRATION)

_SAMPLE_INFO = {name: (unit, d) for name, unit, d in SAMPLE_COLUMN_INFO}
# samples.csv of a calibration session: one row per control cycle of its constant-p drives
CALIBRATION_SAMPLE_COLUMN_INFO: list[tuple[str, str, str]] = [
    ("t_s", *_SAMPLE_INFO["t_s"]),
    ("drive", "1", "calibration drive number, 1 = first of the plan"),
    ("phase", "-", "settle (stopped at the start pose), drive (constant p) or halt (stopped "
                   "after the drive)"),
    ("p", "1", "the drive's constant steering parameter p = 100 v_right / v_left"),
    ("speed_mps", "m/s", "the drive's planned speed"),
    ("meas_e_m", *_SAMPLE_INFO["meas_e_m"]),
    ("meas_n_m", *_SAMPLE_INFO["meas_n_m"]),
    ("v_left_mps", "m/s", "commanded left track speed (0 while stopped)"),
    ("v_right_mps", "m/s", "commanded right track speed (0 while stopped)"),
    ("u_left_v", "V", "left remote-control voltage (empty while stopped)"),
    ("u_right_v", "V", "right remote-control voltage (empty while stopped)"),
    ("meas_age_s", *_SAMPLE_INFO["meas_age_s"]),
    ("late_s", *_SAMPLE_INFO["late_s"]),
]
CALIBRATION_SAMPLE_COLUMNS = [name for name, _, _ in CALIBRATION_SAMPLE_COLUMN_INFO]


def session_kind(manifest: dict) -> str:
    """"laps" or "calibration" (a manifest written before kinds existed: laps)."""
    return manifest.get("kind") or KIND_LAPS

# Columns kept as text when loading; every other column is read as float ("lap" as int).
TEXT_COLUMNS = frozenset({"segment", "source", "t_utc", "type", "label", "phase"})

_KNOWN_UNITS = {name: unit for name, unit, _ in CALIBRATION_SAMPLE_COLUMN_INFO
                + SAMPLE_COLUMN_INFO + MEASUREMENT_COLUMN_INFO}
_KNOWN_DESCRIPTIONS = {name: d for name, _, d in CALIBRATION_SAMPLE_COLUMN_INFO
                       + SAMPLE_COLUMN_INFO + MEASUREMENT_COLUMN_INFO}
_SUFFIX_UNITS = (("_mps", "m/s"), ("_radps", "rad/s"), ("_mm", "mm"), ("_ms", "ms"), ("_m", "m"),
                 ("_1pm", "1/m"), ("_m_s", "m s"), ("_s", "s"), ("_rad", "rad"), ("_deg", "deg"),
                 ("_v", "V"), ("_hz", "Hz"))


class SessionError(DozerError):
    """A session folder or file is missing, unreadable or not writable; the message names it."""


def column_unit(name: str) -> str:
    """Unit of a column: from the tables above, else from the name's unit suffix, else ""."""
    if name in _KNOWN_UNITS:
        return _KNOWN_UNITS[name]
    for suffix, unit in _SUFFIX_UNITS:
        if name.endswith(suffix):
            return unit
    return ""


def describe_columns(names: list[str], info: list[tuple[str, str, str]] | None = None) -> list[dict]:
    """The manifest's column entries; `info` (name, unit, description) first, then the tables."""
    own = {name: (unit, d) for name, unit, d in info or ()}
    return [{"name": n, "unit": own[n][0] if n in own else column_unit(n),
             "dtype": "text" if n in TEXT_COLUMNS else ("int" if n == "lap" else "float"),
             "description": own[n][1] if n in own else _KNOWN_DESCRIPTIONS.get(n, "")}
            for n in names]


def format_value(value: Any) -> str:
    """One CSV cell: full-precision float, "" for None/NaN, 1/0 for booleans."""
    kind = type(value)
    if kind is float:  # the common case, first
        return repr(value) if value == value else ""
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return "1" if value else "0"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        x = float(value)
        return "" if math.isnan(x) else repr(x)
    return str(value)

