"""The shared numeric helpers: angle wrap and percentiles."""

import math

import numpy as np
import pytest

from core.numeric import percentile_ms, wrap_pi


def test_wrap_pi_floats_and_arrays():
    assert wrap_pi(0.5) == 0.5 and type(wrap_pi(0.5)) is float
    assert wrap_pi(3.0 * math.pi / 2.0) == pytest.approx(-math.pi / 2.0)
    assert wrap_pi(-3.0 * math.pi / 2.0) == pytest.approx(math.pi / 2.0)
    assert wrap_pi(math.pi) == pytest.approx(-math.pi)  # [-pi, pi): pi itself maps to -pi
    a = np.array([0.1, 7.0, -7.0, 20.0 * math.pi + 0.3])
    w = wrap_pi(a)
    assert np.all((w >= -math.pi) & (w < math.pi))
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)


def test_percentile_ms_of_seconds():
    values_s = [0.001, 0.002, 0.003, 0.004, 0.010]
    assert percentile_ms(values_s, 50) == pytest.approx(3.0)
    assert percentile_ms(values_s, 100) == pytest.approx(10.0)
    assert percentile_ms(values_s, 75) == pytest.approx(4.0)
    assert percentile_ms(np.asarray(values_s), 0) == pytest.approx(1.0)
    assert math.isnan(percentile_ms([], 99))
