"""Eq. (1)-(11) against hand-worked values, and the exact arc update against Euler."""

import math

import numpy as np
import pytest

from core import vehicle as vm


def test_mean_speed_eq1_and_distance_eq2():
    assert vm.mean_speed(0.08, 0.12) == pytest.approx(0.10)
    assert vm.distance_travelled(0.10, 0.1) == pytest.approx(0.01)


def test_radius_eq3_hand_worked():
    # B v / (v_r - v_l) = 0.16 * 0.10 / 0.04 = 0.4 m, left turn positive
    assert vm.radius_from_speeds(0.08, 0.12, 0.16) == pytest.approx(0.4)
    assert vm.radius_from_speeds(0.12, 0.08, 0.16) == pytest.approx(-0.4)
    assert vm.radius_from_speeds(0.1, 0.1, 0.16) == math.inf


def test_heading_change_eq4_ccw_sign():
    d = vm.heading_change(0.08, 0.12, 0.1, 0.16)
    assert d == pytest.approx(0.025)  # left turn: CCW positive
    # the paper's clockwise form has the opposite sign and the arctan
    assert math.atan((0.08 - 0.12) * 0.1 / 0.16) == pytest.approx(-d, abs=1e-5)


def test_roller_eq5_and_slip_eq6_eq7():
    assert vm.track_speed_from_roller(10.0, 0.01) == pytest.approx(0.1)
    assert vm.track_speed_from_roller(10.0, 0.01, slip=0.02) == pytest.approx(0.098)
    assert vm.slip_ratio(0.1, 0.098) == pytest.approx(0.02)
    assert vm.slip_ratio(0.0, 0.0) == 0.0


def test_p_eq8_and_radius_eq9():
    assert vm.p_from_speeds(0.08, 0.12) == pytest.approx(150.0)
    assert vm.radius_from_p(150.0, 0.16) == pytest.approx(0.4)
    assert vm.radius_from_p(100.0, 0.16) == math.inf
    assert vm.radius_from_p(50.0, 0.16) < 0  # right turn


def test_curvature_p_inverse_round_trip():
    for kappa in (-2.0, -1 / 0.75, 0.0, 0.5, 1 / 0.75, 3.0):
        p = vm.p_from_curvature(kappa, 0.184)
        assert vm.curvature_from_p(p, 0.184) == pytest.approx(kappa)
    # the oval's R 0.75 m arcs with the effective gauge 0.184 m need p ~ 128
    assert vm.p_from_curvature(1 / 0.75, 0.184) == pytest.approx(127.96, abs=0.01)
    with pytest.raises(ValueError):
        vm.p_from_curvature(20.0, 0.16)


def test_track_speeds_eq10_eq11_keep_mean_speed():
    vl, vr, clipped = vm.track_speeds_from_p(0.10, 150.0)
    assert (vl, vr, clipped) == (pytest.approx(0.08), pytest.approx(0.12), False)
    assert vm.mean_speed(vl, vr) == pytest.approx(0.10)


def test_track_speed_clipping_keeps_p():
    vl, vr, clipped = vm.track_speeds_from_p(0.20, 300.0, max_track_speed_mps=0.25)
    assert clipped
    assert vr == pytest.approx(0.25)
    assert vl == pytest.approx(0.25 / 3)
    assert vm.p_from_speeds(vl, vr) == pytest.approx(300.0)


def test_speeds_to_curvature_consistent_with_p_map():
    vl, vr, _ = vm.track_speeds_from_p(0.1, 128.0)
    assert vm.curvature_from_speeds(vl, vr, 0.184) == pytest.approx(vm.curvature_from_p(128.0, 0.184))


def test_prism_offset_ahead_of_cg():
    pe, pn = vm.prism_position(1.0, 2.0, math.pi / 2, 0.07)
    assert (pe, pn) == (pytest.approx(1.0), pytest.approx(2.07))
    assert vm.cg_from_prism(pe, pn, math.pi / 2, 0.07) == (pytest.approx(1.0), pytest.approx(2.0))


def _drive_circle(step, dt, radius=0.75, v=0.1):
    omega = v / radius
    n = round(2 * math.pi * radius / v / dt)
    x = y = th = 0.0
    worst = 0.0
    for _ in range(n):
        x, y, th = step(x, y, th, v, omega, dt)
        worst = max(worst, abs(math.hypot(x, y - radius) - radius))
    return worst


def test_exact_arc_update_has_no_cross_track_error_euler_does():
    exact = _drive_circle(vm.arc_step, 0.1)

    def euler(x, y, th, v, omega, dt):
        return x + v * dt * math.cos(th), y + v * dt * math.sin(th), th + omega * dt

    assert exact < 1e-9
    assert _drive_circle(euler, 0.1) > 0.004  # about 5 mm: Euler steps off the circle outwards


def test_arc_step_straight_and_vectorised():
    x, y, th = vm.arc_step(np.zeros(3), np.zeros(3), np.zeros(3), 0.1, np.array([0.0, 0.1, -0.1]), 1.0)
    assert x[0] == pytest.approx(0.1) and y[0] == 0.0
    assert y[1] > 0 > y[2]


def test_scalar_arc_increments_match_the_exact_arc_step():
    # the loops' float forms against the numpy sinc form, in a tight turn and straight ahead
    for omega in (0.0, 0.4, -1.3):
        x, y, th = vm.arc_step(0.2, -0.1, 0.7, 0.1, omega, 0.05)
        dx, dy, dth = vm.arc_increment(0.7, 0.1, omega, 0.05)
        # the series 1 - h^2/24 leaves v dt h^4 / 1920 = 5e-11 m at h = 0.065 rad
        assert 0.2 + dx == pytest.approx(x, abs=5e-11) and -0.1 + dy == pytest.approx(y, abs=5e-11)
        assert 0.7 + dth == pytest.approx(th, abs=1e-15)
    # from track speeds with an effective gauge and a sideways skid: body_velocities, then the chord
    vl, vr, inv_gauge, icr = 0.08, 0.12, 1.0 / (1.15 * 0.16), 0.01
    v_x, v_y, omega = vm.body_velocities(vl, vr, inv_gauge, icr)
    assert (v_x, omega) == (pytest.approx(0.10), pytest.approx(0.04 / 0.184))
    assert v_y == pytest.approx(-icr * omega) and v_y < 0  # ICR ahead of the CG: skids right in a left turn
    x, y, th = vm.arc_step(0.0, 0.0, 0.3, v_x, omega, 0.005, v_y)
    dx, dy, dth = vm.track_arc_increment(0.3, vl, vr, inv_gauge, icr, 0.005)
    assert (dx, dy, dth) == (pytest.approx(x, abs=1e-16), pytest.approx(y, abs=1e-16), pytest.approx(th - 0.3))
    assert type(dx) is float and type(dy) is float


def test_scalar_paths_give_the_array_paths_values_as_floats():
    p = np.array([60.0, 100.0, 128.0, 300.0])
    kappa = vm.curvature_from_p(p, 0.184)
    for pi, ki in zip(p.tolist(), kappa.tolist()):
        k = vm.curvature_from_p(pi, 0.184)
        assert type(k) is float and k == ki  # bit for bit: the same operations in the same order
        back = vm.p_from_curvature(k, 0.184)
        assert type(back) is float and back == vm.p_from_curvature(np.array([k]), 0.184)[0]
    assert type(vm.curvature_from_p(np.float64(128.0), 0.184)) is float
    assert type(vm.mean_speed(0.08, 0.12)) is float
    assert vm.mean_speed(np.array([0.08]), np.array([0.12]))[0] == pytest.approx(0.10)
    with pytest.raises(ValueError, match="pivot turn"):
        vm.p_from_curvature(-11.0, 0.184)


def test_ideal_maps_are_eq9_and_its_inverse_with_the_effective_gauge():
    p_of_kappa, kappa_of_p = vm.ideal_p_of_kappa(0.184), vm.ideal_kappa_of_p(0.184)
    assert p_of_kappa(1 / 0.75, 0.1) == vm.p_from_curvature(1 / 0.75, 0.184)
    assert kappa_of_p(128.0, 0.06) == kappa_of_p(128.0, 0.1) == vm.curvature_from_p(128.0, 0.184)
    assert kappa_of_p(p_of_kappa(-0.9, 0.1), 0.1) == pytest.approx(-0.9)
