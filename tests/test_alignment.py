"""Alignments from surveyed points: built-ins exported, rotated, shifted to projected coordinates and
rounded must come back as the same lines, clothoids and arcs; outliers are refused by index."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

from core.interfaces import ConfigError
from core.trajectory import load_trajectory
from core.trajectory.alignment import Alignment, AlignmentError
from core.trajectory.fitting import fit_alignment
from core.trajectory.pieces import chained
from core.trajectory.shapes import _eight, _kidney, _oval

TRUTH = {"oval": _oval, "eight": _eight, "kidney": _kidney}
ANGLE_RAD = 0.7  # arbitrary rotation of the survey frame
E0, N0 = 5e5, 5e6


def _survey(name: str, rounding_m: float, spacing_m: float = 0.1):
    p = load_trajectory(name).points(spacing_m)
    c, s = math.cos(ANGLE_RAD), math.sin(ANGLE_RAD)
    e = E0 + c * p["e_m"] - s * p["n_m"]
    n = N0 + s * p["e_m"] + c * p["n_m"]
    return np.round(e / rounding_m) * rounding_m, np.round(n / rounding_m) * rounding_m


def _truth_elements(name: str):
    """(kind, k0, k1, start E, start N) of the built-in in the survey frame, the element split by the
    start point joined again (compared cyclically)."""
    pieces = TRUTH[name]()
    els = [[p.kind, p.k0, p.k1, p.length, p.x0, p.y0] for p in pieces]
    if len(els) > 1 and els[0][0] == els[-1][0] == "circle" and els[0][1] == els[-1][1]:
        last = els.pop()
        els[0][3] += last[3]
        els[0][4], els[0][5] = last[4], last[5]
    c, s = math.cos(ANGLE_RAD), math.sin(ANGLE_RAD)
    return [(k, k0, k1, L, E0 + c * x - s * y, N0 + s * x + c * y) for k, k0, k1, L, x, y in els]


def _fit_elements(a: Alignment):
    starts = a.element_starts_m()[:-1]
    x, y, _, _ = a.evaluate(starts)
    return [(kind, k0, k1, L, a.origin_e_m + xi, a.origin_n_m + yi)
            for (kind, L, k0, k1), xi, yi in zip(a.specs, x, y)]


def _cyclic_match(fit, truth):
    """The rotation of `fit` whose kinds equal truth's, element by element."""
    assert len(fit) == len(truth), ([f[0] for f in fit], [t[0] for t in truth])
    kinds = [t[0] for t in truth]
    for r in range(len(fit)):
        rot = fit[r:] + fit[:r]
        if [f[0] for f in rot] == kinds:
            d = max(math.hypot(f[4] - t[4], f[5] - t[5]) for f, t in zip(rot, truth))
            if d < 0.1:
                return rot
    raise AssertionError(f"no rotation of {[f[0] for f in fit]} matches {kinds} with joints within 0.1 m")


# The fit of a 1 mm survey of the kidney, and of a million points, takes 5-30 s on a shared
# 2-core host: too slow for every run of the suite. DOZER_TUI_FULL_ALIGNMENT=1 adds them.
FULL = os.environ.get("DOZER_TUI_FULL_ALIGNMENT") == "1"
heavy = pytest.mark.skipif(not FULL, reason="slow fit: set DOZER_TUI_FULL_ALIGNMENT=1 to run it")


@pytest.mark.parametrize("name, rounding_m", [
    ("oval", 1e-3), ("oval", 1e-4), ("eight", 1e-3), ("eight", 1e-4), ("kidney", 1e-4),
    pytest.param("kidney", 1e-3, marks=heavy)])
def test_builtin_comes_back(name, rounding_m):
    e, n = _survey(name, rounding_m)
    t0 = time.perf_counter()
    a = fit_alignment(e, n)
    dt = time.perf_counter() - t0
    print(f"{name} rounded {rounding_m * 1e3:g} mm: {len(a.specs)} elements in {dt:.2f} s, "
          f"RMS {a.rms_m * 1e3:.3f} mm, max {a.max_m * 1e3:.3f} mm")
    assert a.closed and a.n_points == len(e)
    assert (a.origin_e_m, a.origin_n_m) == (e[0], n[0])
    truth = _truth_elements(name)
    fit = _cyclic_match(_fit_elements(a), truth)  # kinds, count and joints within 0.1 m
    kmax = max(abs(t[1]) for t in truth)
    for f, t in zip(fit, truth):
        if t[0] == "circle":
            assert abs(1.0 / f[1] - 1.0 / t[1]) <= 0.01 * abs(1.0 / t[1])
        if t[0] == "clothoid":
            assert abs(f[1] - t[1]) <= 0.01 * kmax and abs(f[2] - t[2]) <= 0.01 * kmax
        if t[0] == "straight":
            assert f[1] == f[2] == 0.0
    sigma = rounding_m / math.sqrt(12.0)  # uniform rounding, per coordinate
    assert 0.6 * sigma < a.rms_m < 1.5 * sigma
    assert a.max_m < 4.0 * sigma
    # Closed exactly: the end pose is the start pose one turn on (none for the eight).
    x, y, th = a.end_pose()
    turns = 0 if name == "eight" else 1
    assert math.hypot(x - a.start[0], y - a.start[1]) < 1e-9
    assert abs(th - a.start[2] - 2.0 * math.pi * turns) < 1e-9


def test_outlier_is_refused_by_index():
    traj = load_trajectory("oval")
    p = traj.points(0.1)
    i = int(np.argmin(np.abs(p["s_m"] - 4.0)))  # inside the first arc (R 0.75 m)
    assert p["segment"][i] == "circle"
    e, n = p["e_m"].copy(), p["n_m"].copy()
    th = p["heading_rad"][i]
    e[i] -= 0.075 * math.sin(th)  # 10 % of the radius to the left
    n[i] += 0.075 * math.cos(th)
    e, n = np.round((E0 + e) * 1e3) / 1e3, np.round((N0 + n) * 1e3) / 1e3
    with pytest.raises(AlignmentError) as info:
        fit_alignment(e, n)
    assert isinstance(info.value, ConfigError)
    assert info.value.worst_index == i
    assert f"point {i} " in str(info.value)


@heavy
def test_open_path_of_a_million_points():
    """A 98 m open road-like path every 0.1 mm, rounded to 1 mm: the same nine elements."""
    specs = [("straight", 20.0, 0, 0), ("clothoid", 5.0, 0, 1 / 7.5), ("circle", 15.0, 1 / 7.5, 1 / 7.5),
             ("clothoid", 5.0, 1 / 7.5, 0), ("straight", 15.0, 0, 0), ("clothoid", 4.0, 0, -0.1),
             ("circle", 10.0, -0.1, -0.1), ("clothoid", 4.0, -0.1, 0), ("straight", 20.0, 0, 0)]
    geo = chained((0.0, 0.0, 0.7), specs)
    s = np.linspace(0.0, geo.length, 1_000_000)
    x, y, _, _ = geo.eval(s)
    e, n = np.round((E0 + x) * 1e3) / 1e3, np.round((N0 + y) * 1e3) / 1e3
    t0 = time.perf_counter()
    a = fit_alignment(e, n)
    print(f"1e6 points: {time.perf_counter() - t0:.2f} s, RMS {a.rms_m * 1e3:.3f} mm, max {a.max_m * 1e3:.3f} mm")
    assert not a.closed
    assert [sp[0] for sp in a.specs] == [sp[0] for sp in specs]
    for (_, L, k0, k1), (_, Lt, k0t, k1t) in zip(a.specs, specs):
        assert abs(L - Lt) < 0.1 and abs(k0 - k0t) < 1e-3 and abs(k1 - k1t) < 1e-3
    assert a.rms_m < 0.5e-3 and a.worst_index is not None
    assert abs(a.length_m - geo.length) < 0.01


def test_straight_line_and_too_few_points():
    s = np.arange(50) * 0.1
    a = fit_alignment(E0 + 0.6 * s, N0 + 0.8 * s)
    assert not a.closed and [sp[0] for sp in a.specs] == ["straight"]
    assert abs(a.specs[0][1] - 4.9) < 1e-9 and abs(a.start[2] - math.atan2(0.8, 0.6)) < 1e-9
    with pytest.raises(AlignmentError):
        fit_alignment([0.0, 1.0, 2.0], [0.0, 0.0, 0.0])
