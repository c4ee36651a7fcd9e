"""Per-segment RMS of the lateral deviation (the paper's Tables 2 and 3), as pure numpy functions.

A *cell* is one (lap, segment type) pair. Each lap row also has a "total" over every sample of that
lap (whatever its segment label), and "all" aggregates the non-excluded laps. Laps below 1 (the
lead-in before the first lap starts) and samples whose deviation is NaN are ignored. Cells without
samples are None, so "no data" is never mistaken for "0 mm".
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

SEGMENT_TYPES = ("straight", "clothoid", "circle")
CELL_KEYS = (*SEGMENT_TYPES, "total")

_TABLE_LABEL_WIDTH = 10
_TABLE_CELL_WIDTH = 10


def _lap_numbers(lap) -> np.ndarray:
    """Lap column as int, with missing (NaN) laps as 0 so they count as lead-in."""
    lap = np.asarray(lap)
    if lap.dtype.kind == "f":
        return np.where(np.isfinite(lap), lap, 0).astype(int)
    return lap.astype(int)


def _cell_stats(values: np.ndarray, mask: np.ndarray) -> tuple[float | None, float | None, int]:
    v = values[mask]
    if v.size == 0:
        return None, None, 0
    return float(np.sqrt(np.mean(v * v))), float(np.max(np.abs(v))), int(v.size)


def _tables(lap, segment, dev, excluded_laps) -> tuple[dict, dict, dict]:
    """RMS, max |dev| and sample-count tables in the common cell layout."""
    lap = _lap_numbers(lap)
    segment = np.asarray(segment).astype(str)
    dev = np.asarray(dev, dtype=float)
    if not lap.shape == segment.shape == dev.shape:
        raise ValueError(f"lap, segment and deviation lengths differ: "
                         f"{lap.shape}, {segment.shape}, {dev.shape}")
    excluded = {int(x) for x in excluded_laps}
    valid = np.isfinite(dev) & (lap >= 1)
    included = valid & ~np.isin(lap, sorted(excluded))

    def row(mask: np.ndarray) -> tuple[dict, dict, dict]:
        rms, mx, n = {}, {}, {}
        for key in CELL_KEYS:
            m = mask if key == "total" else mask & (segment == key)
            rms[key], mx[key], n[key] = _cell_stats(dev, m)
        return rms, mx, n

    out_rms: dict = {"all": None, "laps": {}}
    out_max: dict = {"all": None, "laps": {}}
    out_n: dict = {"all": None, "laps": {}}
    out_rms["all"], out_max["all"], out_n["all"] = row(included)
    for number in np.unique(lap[included]):
        key = str(int(number))
        out_rms["laps"][key], out_max["laps"][key], out_n["laps"][key] = row(
            included & (lap == number))
    return out_rms, out_max, out_n


def rms_table(lap, segment, lat_dev_mm, excluded_laps: Iterable[int] = (1,)) -> dict:
    """RMS of `lat_dev_mm` per lap and segment type, in the unit of the input (mm).

    Returns {"all": {"straight", "clothoid", "circle", "total"}, "laps": {"2": {...}, ...}};
    lap keys are strings (JSON object keys), excluded laps are omitted, empty cells are None.
    """
    return _tables(lap, segment, lat_dev_mm, excluded_laps)[0]


def max_abs_table(lap, segment, lat_dev_mm, excluded_laps: Iterable[int] = (1,)) -> dict:
    """Largest |lat_dev_mm| per cell, same layout as `rms_table`."""
    return _tables(lap, segment, lat_dev_mm, excluded_laps)[1]


def summary_from_columns(columns: Mapping[str, np.ndarray],
                         excluded_laps: Iterable[int] = (1,),
                         late_limit_s: float | None = None,
                         run_in_m: float | None = None) -> dict:
    """The results summary of a run from its sample columns (as in samples.csv): the one function
    every table (screen, report, listing, --batch, summary.json) is computed with.

    `run_in_m` [m]: an open path's run-in (None on a closed path). An open path has one pass, so
    leaving out its lap 1 would leave nothing: with `run_in_m` and lap 1 among `excluded_laps`, the
    rows of lap 1 before station `run_in_m` are left out instead (needs `station_m`), and the
    summary says so in "run_in_m".

    Needs `lap`, `segment`, `lat_dev_mm`; uses `true_lat_dev_mm` (simulator truth) when present and
    not all empty. Returns {"rms_mm", "max_abs_mm", "counts", "true_rms_mm", "true_max_abs_mm",
    "excluded_laps", "samples", "laps"}; the true_* entries are None without truth. With a
    `late_s` column and `late_limit_s` [s] (half a measurement period), also "late_cycles": the
    rows whose cycle woke more than that late, and "late_max_s".
    """
    excluded = sorted({int(x) for x in excluded_laps})
    required = ("lap", "segment", "lat_dev_mm")
    if not all(k in columns for k in required):
        # A session that ended before its first sample: an all-empty summary, not an error.
        columns = {"lap": np.zeros(0, int), "segment": np.zeros(0, str), "lat_dev_mm": np.zeros(0)}
    n = len(columns["lap"])
    lap, segment = columns["lap"], columns["segment"]
    run_in: dict = {}
    if run_in_m is not None and 1 in excluded:
        excluded = [x for x in excluded if x != 1]
        station = columns.get("station_m")
        lap = _lap_numbers(lap).copy()
        if station is not None and len(station) == n:
            station = np.asarray(station, dtype=float)
            lap[(lap == 1) & ~(station >= run_in_m)] = 0  # as the lead-in: not counted
        run_in = {"run_in_m": float(run_in_m)}
    rms, mx, counts = _tables(lap, segment, columns["lat_dev_mm"], excluded)
    true_rms = true_max = None
    true = columns.get("true_lat_dev_mm")
    if true is not None and len(true) == n and np.isfinite(np.asarray(true, dtype=float)).any():
        true_rms, true_max, _ = _tables(lap, segment, true, excluded)
    laps = sorted(int(x) for x in np.unique(_lap_numbers(columns["lap"])) if x >= 1)
    late: dict = {}
    late_s = columns.get("late_s")
    if late_limit_s is not None and late_s is not None and len(late_s) == n:
        late_s = np.nan_to_num(np.asarray(late_s, dtype=float))
        late = {"late_cycles": int(np.count_nonzero(late_s > late_limit_s)),
                "late_max_s": float(late_s.max()) if n else 0.0}
    return {**late, **run_in,
        "rms_mm": rms,
        "max_abs_mm": mx,
        "counts": counts,
        "true_rms_mm": true_rms,
        "true_max_abs_mm": true_max,
        "excluded_laps": excluded,
        "samples": int(n),
        "laps": laps,
    }


def _cell(value) -> str:
    if value is None or not np.isfinite(value):
        return f"{'-':>{_TABLE_CELL_WIDTH}}"
    return f"{value:>{_TABLE_CELL_WIDTH}.2f}"


def _header(label_width: int) -> str:
    return " " * label_width + "".join(f"{k:>{_TABLE_CELL_WIDTH}}" for k in CELL_KEYS)


def _row(label: str, cells: Mapping | None, label_width: int) -> str:
    cells = cells or {}
    return f"{label:<{label_width}}" + "".join(_cell(cells.get(k)) for k in CELL_KEYS)


_DEFAULT_TITLES = {
    "rms_mm": "RMS of the lateral deviation",
    "true_rms_mm": "True RMS of the lateral deviation (simulator)",
    "max_abs_mm": "Largest absolute lateral deviation",
    "true_max_abs_mm": "True largest absolute lateral deviation (simulator)",
}


def _title(text: str) -> str:
    return text if "[mm]" in text else f"{text} [mm]"


def format_rms_table(summary: Mapping, title: str = "", which: str = "rms_mm") -> str:
    """The paper's Table 2 layout in mm with 2 decimals: title, header, "Lap n" rows, "All Laps".

    `which` picks the table of the summary ("rms_mm", "true_rms_mm", "max_abs_mm", ...).
    """
    head = _title(title or _DEFAULT_TITLES.get(which, which))
    table = summary.get(which)
    if not table:
        return f"{head}\n  (not recorded)"
    width = max([_TABLE_LABEL_WIDTH, *(len(f"Lap {k}") + 2 for k in table.get("laps", {}))])
    lines = [head, _header(width)]
    for key in sorted(table.get("laps", {}), key=int):
        lines.append(_row(f"Lap {key}", table["laps"][key], width))
    lines.append(_row("All Laps", table.get("all"), width))
    return "\n".join(lines)


def format_comparison(summaries: Mapping[str, Mapping], which: str = "rms_mm",
                      title: str = "") -> str:
    """The paper's Table 3 layout: one row per labelled session, its "All Laps" values, in mm."""
    head = _title(title or "Comparison: " + _DEFAULT_TITLES.get(which, which))
    width = max([_TABLE_LABEL_WIDTH] + [len(label) + 2 for label in summaries])
    lines = [head, _header(width)]
    for label, summary in summaries.items():
        table = summary.get(which) or {}
        lines.append(_row(label, table.get("all"), width))
    return "\n".join(lines)


def histogram(values_mm, bins: int | np.ndarray = 30,
              range_mm: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(counts, edges) of the finite values; without `range_mm`, symmetric about 0 so left and
    right deviations read alike. With no finite values, zero counts over (-1, 1)."""
    v = np.asarray(values_mm, dtype=float)
    v = v[np.isfinite(v)]
    if range_mm is None:
        half = float(np.max(np.abs(v))) if v.size else 1.0
        half = half if half > 0 else 1.0
        range_mm = (-half, half)
    counts, edges = np.histogram(v, bins=bins, range=range_mm)
    return counts, edges


def format_cell(value, spec: str = ".2f") -> str:
    """A table cell for listings: "-" for missing, on/off for flags, floats by `spec`."""
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, float):
        return format(value, spec)
    return str(value)
