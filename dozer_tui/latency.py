"""Timing read back from a session folder: measurement epoch -> the cycle's command frame.

Used by the bench's closed-loop figures and the hardware-in-the-loop test. Imports no textual.
"""

from __future__ import annotations

import bisect
from pathlib import Path

from core.session import load_session


def epoch_to_command_s(session_path: Path) -> list[float]:
    """Per control cycle [s]: measurement epoch (t_s - meas_age_s in samples.csv) to the moment
    the cycle's SET frame was written to the interface box (its TX line in rc_box_raw.log; the
    log and the samples share the run's clock)."""
    samples = load_session(session_path).samples
    tx = []
    for line in (session_path / "rc_box_raw.log").read_text(encoding="ascii").splitlines():
        cells = line.split("\t")
        if len(cells) == 4 and cells[2] == "TX" and cells[3].startswith("$SET,"):
            tx.append(float(cells[0]))
    out = []
    for t_s, age in zip(samples["t_s"].tolist(), samples["meas_age_s"].tolist()):
        i = bisect.bisect_left(tx, t_s)
        if age == age and i < len(tx):
            out.append(tx[i] - (t_s - age))
    return out
