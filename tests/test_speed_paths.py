"""The control loop's fast paths give exactly what the plain forms give."""

import dataclasses
import math
import random

import numpy as np
import pytest

from core.controllers import ControlInput
from core.interfaces import Measurement, TrackCommand, TruthSample
from core.trajectory import Projection, load_trajectory

FIELDS = dict(t_s=1.0, period_s=0.1, cg_pose=(1.0, 2.0, 0.3), guided_e_m=1.05, guided_n_m=2.02,
              guided_offset_m=0.07, station_m=3.0, lat_dev_m=0.001, heading_err_rad=0.01,
              kappa_1pm=0.5, kappa_ahead_1pm=0.6, to_end_m=math.inf, speed_mps=0.1,
              p_of_kappa=min, kappa_of_p=max, curvature_at=abs, path_pose_at=len)


def test_control_input_of_is_the_dataclass():
    fast, plain = ControlInput.of(**FIELDS), ControlInput(**FIELDS)
    assert fast == plain and repr(fast) == repr(plain)
    assert dataclasses.asdict(fast) == dataclasses.asdict(plain)
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.t_s = 2.0


@pytest.mark.parametrize("change", [{"speed": 0.1}, {"speed_mps": None}])
def test_control_input_of_refuses_missing_and_unknown_names(change):
    fields = {**FIELDS, **change}
    fields = {k: v for k, v in fields.items() if v is not None}
    with pytest.raises(TypeError, match="speed"):
        ControlInput.of(**fields)


def test_uniform_is_the_scaled_random_draw():
    """The simulated station draws its latency jitter as lo + (hi - lo) * random(), which is what
    numpy's Generator.uniform computes: the same bits from the same stream."""
    a, b = np.random.default_rng(3), np.random.default_rng(3)
    lo, hi = -0.01, 0.01
    for k in range(2000):
        assert a.uniform(lo, hi) == lo + (hi - lo) * b.random()
        if k % 5 == 0:  # other draws in between, as the station's dropout draw
            assert a.random() == b.random()


@pytest.mark.parametrize("cls, fields", [
    (Measurement, dict(t_meas_s=1.0, t_arrival_s=1.1, e_m=2.0, n_m=3.0, h_m=0.5,
                       instrument_time_ms=1000.0, rc=1284, source="sim")),
    (TrackCommand, dict(t_s=1.0, v_left_mps=0.1, v_right_mps=0.12, u_left_v=1.2, u_right_v=1.3)),
    (TruthSample, dict(t_s=1.0, cg_e_m=2.0, cg_n_m=3.0, heading_rad=0.1, prism_e_m=2.1,
                       prism_n_m=3.0)),
    (Projection, dict(station_m=1.0, lat_dev_m=-0.002, segment="circle", curvature_1pm=1.3,
                      heading_rad=0.4, e_m=1.0, n_m=2.0)),
])
def test_fast_of_is_the_dataclass(cls, fields):
    fast, plain = cls.of(**fields), cls(**fields)
    assert fast == plain and repr(fast) == repr(plain) and hash(fast) == hash(plain)
    assert dataclasses.asdict(fast) == dataclasses.asdict(plain)
    name = next(iter(fields))
    assert dataclasses.replace(fast, **{name: 9.0}) == dataclasses.replace(plain, **{name: 9.0})
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(fast, name, 0.0)
    with pytest.raises(TypeError, match=name):
        cls.of(**{k: v for k, v in fields.items() if k != name})
    with pytest.raises(TypeError, match="unknown_field"):
        cls.of(**fields, unknown_field=1.0)


@pytest.mark.parametrize("name", ["oval", "eight"])
def test_kappa_label_from_the_last_piece_is_the_search(name):
    """PieceGeometry.kappa_label starts from the piece it answered last; the answer is the one
    of the search over all pieces, for a moving station and for jumps, ends and beyond."""
    geo = load_trajectory(name)._geo
    length = geo.length
    stations = list(np.linspace(-0.5, length + 0.5, 4001))
    stations += [geo._starts[i] + d for i in range(len(geo._starts)) for d in (-1e-12, 0.0, 1e-12)]
    stations += random.Random(2).sample(stations, len(stations))
    for s in map(float, stations):
        piece = geo.pieces[geo._index(s)]
        assert geo.kappa_label(s) == (piece.k0 + piece.dk * (s - piece.s0), piece.kind)
