"""The report of a session: the paper's figures and tables as PNG files and a report.md beside
them (`write_report`). Headless: matplotlib's Agg canvas, imported only when a figure is drawn.

    <out>/report.md                   Table 2 (and Table 3 when comparing), settings, calibration,
                                      controller, links to the figures
    <out>/figure-8-deviation.png      lateral deviation against station per lap, by segment type
    <out>/figure-9-kalman.png         raw against Kalman-filtered prism, a zoomed stretch
    <out>/track-map.png               the track coloured by lateral deviation
    <out>/deviation-histogram.png     the deviations per segment type

Rooms: `data` (a session as the report reads it), `figures`, `markdown`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..files import atomic_write_text
from ..interfaces import ConfigError
from ..session import SessionError
from .data import ReportSession, read_report_session
from .figures import figure_8, figure_9, histograms, track_map
from .markdown import report_text, table_2, table_3

REPORT_DIR = "report"
REPORT_MD = "report.md"
FIGURE_FILES = {"Figure 8: lateral deviation along the track": "figure-8-deviation.png",
                "Figure 9: raw against Kalman-filtered track": "figure-9-kalman.png",
                "Track coloured by lateral deviation": "track-map.png",
                "Deviation histogram per segment type": "deviation-histogram.png"}


class ReportWriteError(SessionError):
    """The report could not be written (a full or read-only disk): not bad input."""


@dataclass(frozen=True)
class Report:
    out_dir: Path
    markdown: Path
    figures: tuple[Path, ...]


def write_report(session: str | Path, compare: Sequence[str | Path] = (),
                 out_dir: str | Path | None = None, excluded_laps=None) -> Report:
    """Write the report of session folder `session` (compared with the `compare` folders) into
    `out_dir` (default: <session>/report/). SessionError naming a folder that is not a session,
    ConfigError for a report folder that is a symbolic link (its files would land in the link's
    target), ReportWriteError for a file that cannot be written (a full disk: the files already
    there are kept whole). `excluded_laps`: the lap choice of `session` (None: its manifest's); each
    compared session has its own manifest's."""
    sessions = [read_report_session(session, excluded_laps),
                *(read_report_session(p) for p in compare)]
    out = Path(out_dir) if out_dir is not None else sessions[0].path / REPORT_DIR
    if out.is_symlink():
        raise ConfigError(f"report folder {out} is a symbolic link (to {os.readlink(out)}): "
                           f"refused, its files would be written elsewhere; remove the link or "
                           f"give --out a real folder")
    paths = {title: out / name for title, name in FIGURE_FILES.items()}
    drawers = (lambda p: figure_8(sessions, p), lambda p: figure_9(sessions[0], p),
               lambda p: track_map(sessions, p), lambda p: histograms(sessions, p))
    writing = out
    try:
        out.mkdir(parents=True, exist_ok=True)
        _remove_temporaries(out)
        for writing, draw in zip(paths.values(), drawers):
            draw(writing)
        writing = out / REPORT_MD
        md = atomic_write_text(writing, report_text(sessions, paths, out) + "\n")
    except OSError as exc:
        raise ReportWriteError(f"cannot write the report: {writing}: {exc.strerror or exc}; "
                               f"the files already there are kept whole") from None
    return Report(out, md, tuple(paths.values()))


def _remove_temporaries(out: Path) -> None:
    """The temporary copies (`.NAME.tmp-*`) a killed report left of its own files: only those."""
    for name in (*FIGURE_FILES.values(), REPORT_MD):
        for tmp in out.glob(f".{name}.tmp-*"):
            tmp.unlink(missing_ok=True)


__all__ = ["FIGURE_FILES", "REPORT_DIR", "REPORT_MD", "Report", "ReportWriteError", "ReportSession",
           "read_report_session", "report_text", "table_2", "table_3", "write_report"]
