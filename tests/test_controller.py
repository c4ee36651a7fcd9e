"""PID + pre-control: signs, pre-control value, anti-windup, clipping."""

import dataclasses

import pytest

from core.config import Config, ControllerConfig, PidGains
from core.controllers import LawSetup
from core.controllers.pid import LateralController
from core.vehicle import ideal_kappa_of_p, ideal_p_of_kappa, p_from_curvature


def _ctl(precontrol=True, gains=PidGains(6400.0, 0.0, 200.0), **kw):  # gains fixed here, not the defaults
    ctl = dataclasses.replace(ControllerConfig(), precontrol=precontrol, gains_precontrol=gains,
                              gains_feedback_only=gains, **kw)
    cfg = dataclasses.replace(Config(), controller=ctl)
    return LateralController(LawSetup(cfg, None, 0.1, 0.1, 0.2, 0.07, ideal_p_of_kappa(0.184),
                                      ideal_kappa_of_p(0.184)))


def test_left_deviation_steers_right():
    out = _ctl().step_on(0.0, 0.002, 0.0, 0.1)
    assert out.p < 100.0
    assert out.p_fb == pytest.approx(-6400.0 * 0.002)
    assert out.v_right_mps < out.v_left_mps


def test_precontrol_is_the_curvature_map():
    out = _ctl().step_on(0.0, 0.0, 1 / 0.75, 0.1)
    assert out.p_ff == pytest.approx(p_from_curvature(1 / 0.75, 0.184))
    assert _ctl(precontrol=False).step_on(0.0, 0.0, 1 / 0.75, 0.1).p == pytest.approx(100.0)


def test_integral_is_clamped_anti_windup():
    ctl = _ctl(gains=PidGains(0.0, 1000.0, 0.0), integral_limit_m_s=0.01)
    out = None
    for k in range(200):
        out = ctl.step_on(k * 0.1, 0.01, 0.0, 0.1)  # 10 mm for 20 s: 0.2 m*s unclamped
    assert out.p == pytest.approx(100.0 - 1000.0 * 0.01)


def test_p_limits_and_clipping_flag():
    out = _ctl(gains=PidGains(1e6, 0.0, 0.0)).step_on(0.0, -0.01, 0.0, 0.1)
    assert out.p == 500.0 and out.clipped
    assert max(out.v_left_mps, out.v_right_mps) <= 0.25 + 1e-12


def test_derivative_acts_on_a_changing_deviation():
    ctl = _ctl(gains=PidGains(0.0, 0.0, 200.0), derivative_filter_s=0.0)
    ctl.step_on(0.0, 0.0, 0.0, 0.1)
    out = ctl.step_on(0.1, 0.001, 0.0, 0.1)  # 0.01 m/s towards the left
    assert out.p_fb == pytest.approx(-200.0 * 0.01)
