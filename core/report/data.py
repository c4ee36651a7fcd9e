"""What a report draws from: a session read back, with its summary, its labels and the laps that
count (the summary's excluded laps left out, as the paper leaves out the first lap)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..session import Session, SessionError, guided_point_name, load_session, session_summary
from ..trajectory import Trajectory, load_trajectory


@dataclass
class ReportSession:
    """One session as the report sees it. `summary`: computed from its rows with its lap choice
    (core.session.session_summary: the manifest's unless the caller chose), as the screen does."""

    session: Session
    summary: dict
    trajectory: Trajectory | None

    @property
    def path(self) -> Path:
        return self.session.path

    @property
    def name(self) -> str:
        return self.session.path.name

    @property
    def manifest(self) -> dict:
        return self.session.manifest

    @property
    def label(self) -> str:
        """Short description for legends and Table 3: trajectory, pre-control, filter."""
        m = self.manifest
        traj = m.get("trajectory") or {}
        traj = traj.get("name", "") if isinstance(traj, dict) else str(traj)
        pre = "pre-control" if m.get("precontrol", True) else "no pre-control"
        filt = "Kalman" if m.get("filter", True) else "no filter"
        cal = m.get("calibration")
        cal = "ideal eq. (9)" if not cal or str(cal).startswith("none") else "calibrated"
        return f"{traj}, {pre}, {filt}, {cal}".strip(", ")

    def counted_laps(self) -> list[int]:
        """Laps in the summary (excluded laps left out); all laps if none is left."""
        laps = sorted(int(k) for k in (self.summary.get("rms_mm") or {}).get("laps", {}))
        return laps or [int(x) for x in self.summary.get("laps", [])]

    def counted_rows(self) -> np.ndarray:
        """The sample rows the summary counts: its laps, without an open path's run-in."""
        laps = self.column("lap")
        if laps is None:
            return np.zeros(0, bool)
        keep = np.isin(laps, self.counted_laps())
        run_in = self.summary.get("run_in_m")
        station = self.column("station_m")
        if run_in is not None and station is not None:
            keep &= ~((laps == 1) & ~(station >= run_in))
        return keep

    @property
    def guided_point(self) -> str:
        """The point the deviations are of: "prism" or "CG" (the trajectory's guided point)."""
        return guided_point_name(self.manifest)

    def column(self, name: str) -> np.ndarray | None:
        return self.session.samples.get(name)


def read_report_session(path: str | Path, excluded_laps=None) -> ReportSession:
    """Read session folder `path` (SessionError naming it if it is not one). `excluded_laps`: the
    lap choice (None: the manifest's)."""
    session = load_session(path)
    if session.manifest.get("kind") == "calibration":
        raise SessionError(f"{session.path} is a calibration session: it has drives, not laps, "
                           f"so no lap report; `dozer-tui sessions show` lists its drives")
    summary = session_summary(session.samples, session.manifest, excluded_laps)
    traj = None
    traj_file = session.path / "trajectory.csv"
    if traj_file.is_file():
        traj = load_trajectory(str(traj_file))
    return ReportSession(session, summary, traj)


def lap_mask(rs: ReportSession, lap: int) -> np.ndarray:
    laps = rs.column("lap")
    return np.zeros(0, bool) if laps is None else laps == lap


def measurement_laps(rs: ReportSession) -> np.ndarray:
    """The lap of each row of measurements.csv: that of the first tick at or after its arrival."""
    t = rs.session.measurements.get("t_arrival_s")
    ts, laps = rs.column("t_s"), rs.column("lap")
    if t is None or ts is None or laps is None or not len(ts):
        return np.zeros(0 if t is None else len(t), int)
    i = np.clip(np.searchsorted(ts, t, side="left"), 0, len(ts) - 1)
    return laps[i]
