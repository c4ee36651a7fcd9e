"""The one evaluator of lines, clothoids and arcs (core/trajectory/pieces.py): closed forms where
it has them, a long clothoid and a flat arc as accurate as a short clothoid and a lab arc, and a
chain evaluated all at once gives each piece's numbers as the piece alone gives them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import fresnel

from core.trajectory import TrajectoryError, load_trajectory
from core.trajectory.alignment import Alignment
from core.trajectory.pieces import PieceGeometry, chained


def _fresnel_xy(a: float, u):
    """A clothoid from the origin heading +x with kappa(u) = u / a^2: x, y at arc length u."""
    s, c = fresnel(np.asarray(u) / (a * math.sqrt(math.pi)))
    return a * math.sqrt(math.pi) * c, a * math.sqrt(math.pi) * s


def test_a_clothoid_turning_many_radians_matches_fresnel():
    """Curvature 0 -> 4 1/m over 15 m turns 30 rad: past what one quadrature from the start
    holds (off by 2e-10 m); anchors keep it at a short clothoid's accuracy."""
    length, k1 = 15.0, 4.0
    geo = chained((0.0, 0.0, 0.0), [("clothoid", length, 0.0, k1)])
    u = np.linspace(0.0, length, 3001)
    x, y, th, k = geo.eval(u)
    xf, yf = _fresnel_xy(math.sqrt(length / k1), u)
    assert np.max(np.hypot(x - xf, y - yf)) < 1e-12
    assert np.allclose(th, 0.5 * k1 / length * u * u, rtol=0.0, atol=1e-13)
    assert geo.end_pose[:2] == pytest.approx((xf[-1], yf[-1]), abs=1e-12)
    # continuous across the anchors: no step between neighbouring stations 1 um apart
    v = np.sort(np.concatenate([u, u + 1e-6]))
    xv, yv, _, _ = geo.eval(v)
    steps = np.hypot(np.diff(xv), np.diff(yv))
    assert np.max(np.abs(steps[::2] - 1e-6)) < 1e-12


def test_a_flat_arc_keeps_its_sagitta():
    """An arc of R 1e9 m: the difference of sines over the curvature would lose 1e-7 m to
    cancellation; through the chord the sagitta u^2 / 2R (5 um at 100 m) comes out exact."""
    r = 1e9
    geo = chained((0.0, 0.0, 0.0), [("circle", 100.0, 1.0 / r, 1.0 / r)])
    u = np.linspace(0.0, 100.0, 11)
    x, y, th, _ = geo.eval(u)
    assert np.max(np.abs(y - u * u / (2.0 * r))) < 1e-15
    assert np.max(np.abs(x - u)) < 1e-12
    assert np.max(np.abs(th - u / r)) < 1e-22


def test_a_chain_evaluates_each_piece_as_the_piece_alone():
    """All stations at once give, bit for bit, what each piece gives for its own stations (a
    run's samples do not depend on how many stations were asked for together)."""
    geo = load_trajectory("kidney")._geo
    s = np.random.default_rng(3).uniform(-0.2, geo.length + 0.2, 4000)
    together = geo.eval(s)
    which = geo._indices(s)
    for i, piece in enumerate(geo.pieces):
        alone = PieceGeometry([piece]).eval(s[which == i])
        for a, b in zip(together, alone):
            assert np.array_equal(a[which == i], b)


def test_the_chain_end_is_where_its_last_piece_ends():
    geo = load_trajectory("eight")._geo
    last = geo.pieces[-1]
    assert geo.end_pose == PieceGeometry([last]).end_pose
    assert geo.end_pose == pytest.approx(tuple(v[0] for v in geo.eval(np.array([geo.length]))), abs=1e-12)
    moved = geo.translated(5e5, 5e6)
    assert moved.end_pose[:2] == pytest.approx((geo.end_pose[0] + 5e5, geo.end_pose[1] + 5e6), abs=1e-9)


def test_an_alignment_is_evaluated_by_the_pieces():
    """Alignments (fits, LandXML) have no evaluator of their own: theirs is the chain's."""
    pieces = load_trajectory("kidney")._geo.pieces
    specs = tuple((p.kind, p.length, p.k0, p.k1) for p in pieces)
    a = Alignment((0.0, 0.0, 0.0), specs, closed=True)
    s = np.linspace(-3.0, 2.0 * a.length_m, 2001)
    got = a.evaluate(s)
    want = chained((0.0, 0.0, 0.0), specs).eval(np.mod(s, a.length_m))
    for g, w in zip(got, want):
        assert np.array_equal(g, w)


def test_a_chain_needs_pieces_of_positive_length():
    with pytest.raises(TrajectoryError, match="non-positive length"):
        chained((0.0, 0.0, 0.0), [("straight", 1.0, 0.0, 0.0), ("circle", 0.0, 1.0, 1.0)])
    with pytest.raises(TrajectoryError, match="at least one piece"):
        chained((0.0, 0.0, 0.0), [])
