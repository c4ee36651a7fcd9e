"""Timing read back from a session folder: measurement epoch -> the cycle's command frame.

Used by the bench's closed-loop figures and the hardware-in-the-loop test. Imports no textual.
"""

from __future__ import annotations

import bisect
from pathlib import Path

from core.session import load_session
from drivers.serial_lines import read_raw_log


def epoch_to_command_s(session_path: Path) -> list[float]:
    """Per control cycle [s]: measurement epoch (t_s - meas_age_s in samples.csv) to the moment
    the cycle's SET frame was written to the interface box (its TX line in rc_box_raw.log; the
    log and the samples share the run's clock)."""
    samples = load_session(session_path).samples
    tx = [row.t_s for row in read_raw_log(session_path / "rc_box_raw.log")
          if row.direction == "TX" and row.line.startswith("$SET,")]
    out = []
    for t_s, age in zip(samples["t_s"].tolist(), samples["meas_age_s"].tolist()):
        i = bisect.bisect_left(tx, t_s)
        if age == age and i < len(tx):
            out.append(tx[i] - (t_s - age))
    return out
