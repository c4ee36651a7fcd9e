"""`results.csv`: its columns, the file appended and fsynced run by run (so an interrupted sweep
keeps its rows), and reading it back.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

from core.analysis import CELL_KEYS
from core.interfaces import ConfigError

from .plan import SweepPlan, cell_text


MEASURES = ("rms", "true_rms")  # results.csv: rms_<cell>_mm, true_rms_<cell>_mm


RESULT_FIGURES = [f"{m}_{c}_mm" for m in MEASURES for c in CELL_KEYS]


def result_columns(plan: SweepPlan) -> list[str]:
    return [*(p.name for p in plan.params), "seed", "profile", "status", "reason",
            *RESULT_FIGURES, "clipped_fraction", "wall_s", "session"]


class ResultsFile:
    """`results.csv`: one row per finished run, appended and fsynced as each run ends, so an
    interrupted sweep keeps every finished row and the next one skips them."""

    def __init__(self, path: Path, columns: list[str], n_params: int) -> None:
        self.path, self.columns, self.n_key = path, columns, n_params + 2
        self.done: set[tuple[str, ...]] = set()
        if path.exists() and path.stat().st_size:
            with path.open(newline="", encoding="utf-8") as fh:
                reader = csv.reader(fh)
                header = next(reader, [])
                if header != columns:
                    raise ConfigError(f"{path} holds a sweep with other columns "
                                      f"({', '.join(header[:n_params + 2])}): use another --out")
                for cells in reader:
                    if len(cells) == len(columns):  # a torn last line (power cut) is redone
                        self.done.add(tuple(cells[:self.n_key]))
            self._truncate_partial()
            self.fh = path.open("a", newline="", encoding="utf-8")
        else:
            self.fh = path.open("w", newline="", encoding="utf-8")
            csv.writer(self.fh, lineterminator="\n").writerow(columns)
            self._sync()
        self._csv = csv.writer(self.fh, lineterminator="\n")

    def _truncate_partial(self) -> None:
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            with self.path.open("r+b") as fh:
                fh.truncate(data.rfind(b"\n") + 1)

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
