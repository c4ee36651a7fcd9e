"""Per-segment RMS tables (the paper's Tables 2 and 3) from sample columns."""

import math

import numpy as np
import pytest

from core.analysis import (
    SEGMENT_TYPES,
    format_comparison,
    format_rms_table,
    histogram,
    max_abs_table,
    rms_table,
    summary_from_columns,
)


def columns(rows):
    """rows: (lap, segment, lat_dev_mm[, true_lat_dev_mm])."""
    out = {"lap": np.array([r[0] for r in rows], dtype=int),
           "segment": np.array([r[1] for r in rows], dtype=str),
           "lat_dev_mm": np.array([r[2] for r in rows], dtype=float)}
    if rows and len(rows[0]) > 3:
        out["true_lat_dev_mm"] = np.array([r[3] for r in rows], dtype=float)
    return out


def test_rms_hand_worked_value():
    # sqrt((1 + 1 + 9 + 9) / 4) = sqrt(5)
    c = columns([(2, "straight", v) for v in (1.0, -1.0, 3.0, -3.0)])
    t = rms_table(c["lap"], c["segment"], c["lat_dev_mm"])
    assert t["laps"]["2"]["straight"] == pytest.approx(2.2360679775)
    assert t["all"]["straight"] == pytest.approx(math.sqrt(5))
    assert t["all"]["total"] == pytest.approx(math.sqrt(5))


def test_cells_per_segment_lap_and_all_laps():
    c = columns([(2, "straight", 1.0), (2, "straight", -1.0), (2, "circle", 2.0),
                 (3, "straight", 3.0), (3, "clothoid", -4.0)])
    t = rms_table(c["lap"], c["segment"], c["lat_dev_mm"], excluded_laps=())
    assert t["laps"]["2"] == pytest.approx({"straight": 1.0, "clothoid": None, "circle": 2.0,
                                            "total": math.sqrt(6 / 3)})
    assert t["laps"]["3"]["circle"] is None
    assert t["laps"]["3"]["total"] == pytest.approx(math.sqrt(25 / 2))
    assert t["all"]["straight"] == pytest.approx(math.sqrt(11 / 3))
    assert t["all"]["total"] == pytest.approx(math.sqrt(31 / 5))


def test_excluded_lap_is_omitted_everywhere():
    c = columns([(1, "straight", 100.0), (2, "straight", 1.0), (3, "straight", 3.0)])
    t = rms_table(c["lap"], c["segment"], c["lat_dev_mm"])  # default excludes lap 1
    assert set(t["laps"]) == {"2", "3"}
    assert t["all"]["straight"] == pytest.approx(math.sqrt(5))
    t = rms_table(c["lap"], c["segment"], c["lat_dev_mm"], excluded_laps=(1, 3))
    assert set(t["laps"]) == {"2"}
    assert t["all"]["total"] == pytest.approx(1.0)


def test_empty_cells_none_and_nan_and_lead_in_ignored():
    c = columns([(0, "straight", 50.0), (2, "clothoid", np.nan), (2, "clothoid", 2.0),
                 (2, "straight", np.nan)])
    t = rms_table(c["lap"], c["segment"], c["lat_dev_mm"])
    assert t["laps"]["2"]["straight"] is None  # only a NaN sample
    assert t["laps"]["2"]["circle"] is None
    assert t["laps"]["2"]["clothoid"] == pytest.approx(2.0)
    assert "0" not in t["laps"]
    assert t["all"]["total"] == pytest.approx(2.0)
    empty = rms_table(np.zeros(0, int), np.zeros(0, str), np.zeros(0))
    assert empty == {"all": {"straight": None, "clothoid": None, "circle": None, "total": None},
                     "laps": {}}


def test_max_abs_table():
    c = columns([(2, "circle", -5.0), (2, "circle", 4.0), (3, "circle", 1.0)])
    t = max_abs_table(c["lap"], c["segment"], c["lat_dev_mm"])
    assert t["laps"]["2"]["circle"] == 5.0
    assert t["all"]["total"] == 5.0


def test_summary_from_columns_with_and_without_truth():
    rows = [(lap, seg, float(i % 5 - 2), 0.5) for i, (lap, seg) in
            enumerate((lap, seg) for lap in (1, 2, 3, 4) for seg in SEGMENT_TYPES)]
    s = summary_from_columns(columns(rows))
    assert s["laps"] == [1, 2, 3, 4]
    assert s["excluded_laps"] == [1]
    assert s["samples"] == 12
    assert set(s["rms_mm"]["laps"]) == {"2", "3", "4"}
    assert s["true_rms_mm"]["all"]["total"] == pytest.approx(0.5)
    assert s["max_abs_mm"]["all"]["total"] == 2.0
    assert s["counts"]["all"]["total"] == 9
    no_truth = summary_from_columns({k: v for k, v in columns(rows).items()
                                     if k != "true_lat_dev_mm"})
    assert no_truth["true_rms_mm"] is None
    all_nan = columns(rows)
    all_nan["true_lat_dev_mm"][:] = np.nan
    assert summary_from_columns(all_nan)["true_rms_mm"] is None
    assert summary_from_columns({})["samples"] == 0


def test_format_rms_table_layout():
    c = columns([(1, "straight", 9.0), (2, "straight", 1.0), (2, "circle", 2.0),
                 (3, "straight", 3.0), (3, "clothoid", 1.234)])
    s = summary_from_columns(c)
    text = format_rms_table(s, "Dozer with pre-control")
    assert text.splitlines() == [
        "Dozer with pre-control [mm]",
        "            straight  clothoid    circle     total",
        "Lap 2           1.00         -      2.00      1.58",
        "Lap 3           3.00      1.23         -      2.29",
        "All Laps        2.24      1.23      2.00      1.97",
    ]
    assert "(not recorded)" in format_rms_table(s, which="true_rms_mm")
    assert format_rms_table(s, "Measured [mm], lap 2-3").splitlines()[0] == "Measured [mm], lap 2-3"


def test_format_comparison_layout():
    a = summary_from_columns(columns([(2, "straight", 1.0), (2, "circle", 2.0)]))
    b = summary_from_columns(columns([(2, "clothoid", 3.0)]))
    lines = format_comparison({"PID with pre-control": a, "PID only": b}).splitlines()
    assert lines[1] == " " * 22 + "  straight  clothoid    circle     total"
    assert lines[2] == "PID with pre-control  " + "      1.00         -      2.00      1.58"
    assert lines[3] == "PID only              " + "         -      3.00         -      3.00"


def test_histogram_ignores_nan_and_is_symmetric():
    counts, edges = histogram([1.0, -3.0, np.nan, 2.0], bins=6)
    assert counts.sum() == 3
    assert edges[0] == -3.0 and edges[-1] == 3.0
    counts, edges = histogram([], bins=4)
    assert counts.sum() == 0 and len(edges) == 5


def test_format_with_every_lap_excluded_still_prints_the_header():
    summary = summary_from_columns({"lap": np.array([1, 1]), "segment": np.array(["straight", "circle"]),
                                    "lat_dev_mm": np.array([1.0, 2.0])}, excluded_laps=(1,))
    text = format_rms_table(summary, title="one lap")
    assert "straight" in text and "All Laps" in text
