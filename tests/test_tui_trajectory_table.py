"""The fitted element table of a point-file oval (issue 20): our export read back lists a
"straight" that ended at curvature 0.15, because a file's label held from its point to the next
and the straight's last interval held the clothoid's start. A straight or an arc now never ends
at another curvature than it starts with, on the table (`trajectory show`, the Trajectory screen)
and in the points' segment labels; the file's own points keep their labels."""

from __future__ import annotations

import numpy as np
import pytest

from core.trajectory import load_trajectory


def test_an_exported_oval_read_back_lists_no_straight_that_curves(tmp_path):
    oval = load_trajectory("oval")
    path = tmp_path / "oval-points.csv"
    text = oval.csv_text(0.1)
    path.write_text(text)
    back = load_trajectory(str(path))
    rows = back.segment_table()
    assert [r["kind"] for r in rows] == [r["kind"] for r in oval.segment_table()]
    for r in rows:
        if r["kind"] in ("straight", "circle"):  # constant curvature, start to end
            assert r["kappa_end"] == pytest.approx(r["kappa_start"], abs=1e-6), r
    straight = rows[0]
    assert straight["start_m"] == 0.0 and straight["length_m"] == pytest.approx(2.6)
    # between the points the labels follow: no straight where the curvature rises
    s = np.linspace(0.0, back.length_m, 2201)[:-1]
    labels = np.array([back.segment_at(x) for x in s])
    assert np.all(np.abs(back.curvature_at(s)[labels == "straight"]) < 1e-6)
    # the file's own points keep their labels: the export reads back to the same text
    assert back.csv_text(0.1) == text
