"""`results.csv`: its columns, the file appended and fsynced run by run (so an interrupted sweep
keeps its rows), checked row by row when a sweep resumes (damaged rows and runs lost to I/O
errors are dropped and redone), and reading it back.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Collection
from pathlib import Path

from core.analysis import CELL_KEYS
from core.files import atomic_write_text
from core.interfaces import ConfigError

from .plan import SweepPlan, cell_text

MEASURES = ("rms", "true_rms")  # results.csv: rms_<cell>_mm, true_rms_<cell>_mm


RESULT_FIGURES = [f"{m}_{c}_mm" for m in MEASURES for c in CELL_KEYS]


FINAL_STATUSES = ("completed", "stopped", "aborted", "crashed")


# What a session's reason says when its files could not be written (core/runner/guards.py,
# core/session/writer.py): the run was lost to the disk, not ended by the dozer
IO_LOST_MARKS = ("session files cannot be written", "session files could not all be written")


def lost_to_io(status: str, reason: str) -> bool:
    """A run that ended because its session files could not be written: not a result, redone."""
    return status != "completed" and any(mark in (reason or "") for mark in IO_LOST_MARKS)


def result_columns(plan: SweepPlan) -> list[str]:
    return [*(p.name for p in plan.params), "seed", "profile", "status", "reason",
            *RESULT_FIGURES, "clipped_fraction", "wall_s", "session"]


def _number_or_empty(text: str) -> bool:
    if text == "":
        return True
    try:
        float(text)
        return True
    except ValueError:
        return False


class ResultsFile:
    """`results.csv`: one row per finished run, appended and fsynced as each run ends, so an
    interrupted sweep keeps every finished row and the next one skips them.

    On opening an existing file each row is checked: the right number of cells, a run of the
    plan (`expected`, the keys of its runs) not seen before, a final status, numbers where
    numbers go. Rows that fail (`damaged`) and runs lost to I/O errors (`lost`) are dropped,
    the file rewritten atomically without them, and their runs are redone."""

    def __init__(self, path: Path, columns: list[str], n_params: int,
                 expected: Collection[tuple[str, ...]] | None = None) -> None:
        self.path, self.columns, self.n_key = path, columns, n_params + 2
        self.done: set[tuple[str, ...]] = set()
        self.damaged = 0
        self.lost = 0
        if path.exists() and path.stat().st_size:
            self._check(expected)
            self.fh = path.open("a", newline="", encoding="utf-8")
        else:
            self.fh = path.open("w", newline="", encoding="utf-8")
            csv.writer(self.fh, lineterminator="\n").writerow(columns)
            self._sync()
        self._csv = csv.writer(self.fh, lineterminator="\n")

    def _check(self, expected: Collection[tuple[str, ...]] | None) -> None:
        data = self.path.read_text(encoding="utf-8", errors="replace")
        torn = bool(data) and not data.endswith("\n")  # a power cut's last line: redone
        reader = csv.reader(io.StringIO(data[:data.rfind("\n") + 1] if torn else data))
        header = next(reader, [])
        if header != self.columns:
            raise ConfigError(f"{self.path} holds a sweep with other columns "
                              f"({', '.join(header[:self.n_key])}): use another --out")
        col = {name: i for i, name in enumerate(self.columns)}
        figures = [col[f] for f in (*RESULT_FIGURES, "clipped_fraction", "wall_s")]
        kept: list[list[str]] = []
        try:
            for cells in reader:
                key = tuple(cells[:self.n_key])
                if (len(cells) != len(self.columns) or key in self.done
                        or (expected is not None and key not in expected)
                        or cells[col["status"]] not in FINAL_STATUSES
                        or not all(_number_or_empty(cells[i]) for i in figures)):
                    self.damaged += 1
                    continue
                if lost_to_io(cells[col["status"]], cells[col["reason"]]):
                    self.lost += 1
                    continue
                self.done.add(key)
                kept.append(cells)
        except csv.Error:  # a stray NUL or quote: what follows cannot be told apart
            self.damaged += 1
        if self.damaged or self.lost or torn:
            out = io.StringIO()
            csv.writer(out, lineterminator="\n").writerows([self.columns, *kept])
            atomic_write_text(self.path, out.getvalue())

    def append(self, row: dict) -> None:
        self._csv.writerow(["" if row.get(c) is None else cell_text(row[c]) for c in self.columns])
        self._sync()

    def _sync(self) -> None:
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        self.fh.close()


def read_results(path: Path) -> list[dict]:
    """results.csv rows as dicts of strings."""
    with Path(path).open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))
