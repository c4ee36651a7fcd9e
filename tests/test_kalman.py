"""The dozer EKF: tracks a driven path better than the raw noise, gates outliers, cannot lock
itself out, and predicts to the command time (latency compensation)."""

import dataclasses
import math

import numpy as np
import pytest

from core.config import FilterConfig
from core.interfaces import Measurement
from core.kalman import DozerFilter
from core.vehicle import arc_step, ideal_kappa_of_p, prism_position, track_speeds_from_p

D = 0.07
GAUGE = 0.16


def _truth(t, vl, vr):
    """Exact pose on a constant-command drive from the origin, heading east."""
    v = (vl + vr) / 2
    omega = (vr - vl) / GAUGE
    return arc_step(0.0, 0.0, 0.0, v, omega, t)


def _measurements(vl, vr, n=100, rate=10.0, sigma=0.0015, latency=0.1, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(1, n + 1):
        t = k / rate
        x, y, th = _truth(t, vl, vr)
        pe, pn = prism_position(x, y, th, D)
        out.append(Measurement(t, t + latency, pe + rng.normal(0, sigma), pn + rng.normal(0, sigma)))
    return out


def _filter(**kw):
    cfg = dataclasses.replace(FilterConfig(), model_lag_s=1e-6, slip_mean=0.0, **kw)
    return DozerFilter(cfg, D, ideal_kappa_of_p(GAUGE))


@pytest.mark.parametrize("p", [100.0, 130.0, 75.0])
def test_filter_beats_raw_noise_on_straight_and_circles(p):
    vl, vr, _ = track_speeds_from_p(0.1, p)
    f = _filter()
    f.command(0.0, vl, vr)
    meas = _measurements(vl, vr)
    f.initialise(meas[0], 0.0)
    raw_err, filt_err = [], []
    for m in meas[1:]:
        f.update(m)
        x, y, th = _truth(m.t_meas_s, vl, vr)
        pe, pn = prism_position(x, y, th, D)
        est = f.prism_of(f.predict_to(m.t_meas_s))
        raw_err.append(math.hypot(m.e_m - pe, m.n_m - pn))
        filt_err.append(math.hypot(est[0] - pe, est[1] - pn))
    raw = np.sqrt(np.mean(np.square(raw_err[20:])))
    filt = np.sqrt(np.mean(np.square(filt_err[20:])))
    assert filt < 0.8 * raw


def test_predict_to_now_compensates_latency():
    vl, vr, _ = track_speeds_from_p(0.1, 100.0)
    f = _filter()
    f.command(0.0, vl, vr)
    meas = _measurements(vl, vr, sigma=0.0)
    f.initialise(meas[0], 0.0)
    for m in meas[1:50]:
        f.update(m)
    last = meas[48]
    now = last.t_arrival_s
    ahead = f.prism_of(f.predict_to(now))
    assert ahead[0] - last.e_m == pytest.approx(0.1 * (now - last.t_meas_s), abs=2e-4)


def test_gate_rejects_an_outlier():
    vl, vr, _ = track_speeds_from_p(0.1, 100.0)
    f = _filter()
    f.command(0.0, vl, vr)
    meas = _measurements(vl, vr)
    f.initialise(meas[0], 0.0)
    for m in meas[1:40]:
        f.update(m)
    m = meas[40]
    bad = dataclasses.replace(m, e_m=m.e_m + 0.03)
    assert f.update(bad) is False
    assert f.update(meas[41]) is True


def test_lock_out_guard_recovers_from_model_mismatch():
    # the model believes it drives straight while the vehicle turns: after a few rejections the
    # filter must accept the data again instead of diverging for ever
    # with an optimistic process noise: the filter grows overconfident and gates out good data
    vl, vr, _ = track_speeds_from_p(0.1, 140.0)
    f = _filter(max_consecutive_rejects=3, sigma_omega_base_radps=0.005, sigma_omega_rel=0.0,
                sigma_speed_rel=0.005)
    f.command(0.0, 0.1, 0.1)  # wrong command history
    meas = _measurements(vl, vr, n=200, sigma=0.0005)
    f.initialise(meas[0], 0.0)
    for m in meas[1:]:
        f.update(m)
    x, y, th = _truth(meas[-1].t_meas_s, vl, vr)
    est = f.prism_of(f.predict_to(meas[-1].t_meas_s))
    pe, pn = prism_position(x, y, th, D)
    assert f.forced > 0
    assert math.hypot(est[0] - pe, est[1] - pn) < 0.01


def test_inverse_2x2_is_scipy_inv_to_the_bit():
    # the filter's fast inverse must give scipy.linalg.inv's numbers exactly (so a run stays
    # byte-identical on one machine): exactly symmetric (Cholesky) and slightly asymmetric (LU, with and without
    # a row swap) innovation covariances, and the cases it hands to scipy itself
    import scipy.linalg

    from core.kalman import inverse_2x2

    rng = np.random.default_rng(7)
    for k in range(3000):
        a = rng.standard_normal((2, 3)) * 10.0 ** rng.uniform(-4, 0)
        s = a @ a.T + np.eye(2) * 10.0 ** rng.uniform(-7, -3)
        if k % 3 == 0:
            s[1, 0] = s[0, 1]
        else:
            s[1, 0] = s[0, 1] * (1.0 + rng.uniform(-1e-14, 1e-14))
            if k % 3 == 2:
                s = s[::-1].copy()  # the LU pivots
        assert np.array_equal(inverse_2x2(s), scipy.linalg.inv(s)), s
    diagonal = np.diag([2e-6, 3e-6])
    assert np.array_equal(inverse_2x2(diagonal), scipy.linalg.inv(diagonal))
    with pytest.raises(ValueError):
        inverse_2x2(np.array([[1.0, np.nan], [np.nan, 1.0]]))


def test_update_is_filterpys_update_to_the_bit():
    # the specialised update against filterpy's generic one, step by step on a driven circle
    # (process noise added between the steps, as the motion step does)
    from filterpy.kalman import ExtendedKalmanFilter

    vl, vr, _ = track_speeds_from_p(0.1, 120.0)
    ekf = _filter().ekf
    ekf.R = np.eye(2) * 0.0015 ** 2
    ekf.x = np.array([0.0, 0.0, 0.0])
    ekf.P = np.diag([1e-5, 2e-5, 3e-3])
    for m in _measurements(vl, vr, n=60):
        ekf.P = ekf.P + np.diag([1e-7, 1e-7, 1e-5])
        ref = ExtendedKalmanFilter(dim_x=3, dim_z=2)
        ref.x, ref.P, ref.R = ekf.x.copy(), ekf.P.copy(), ekf.R.copy()
        th = float(ekf.x[2])
        H = np.array([[1.0, 0.0, -D * math.sin(th)], [0.0, 1.0, D * math.cos(th)]])
        hx = np.array(prism_position(ekf.x[0], ekf.x[1], th, D))
        z = np.array([m.e_m, m.n_m])
        ref.update(z, lambda _, H=H: H, lambda _, hx=hx: hx)
        ekf.update_prism(z, H, z - hx)
        assert np.array_equal(ekf.x, ref.x) and np.array_equal(ekf.P, ref.P)
        assert np.array_equal(ekf.K, ref.K) and np.array_equal(ekf.S, ref.S)


STATION = (-3.0, 0.5)


def _los_measurements(vl, vr, sigma_r, sigma_t, n=150, seed=3):
    """Measurements with the total station's noise: sigma_r along the line of sight from
    STATION, sigma_t across it."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(1, n + 1):
        t = k / 10.0
        pe, pn = prism_position(*_truth(t, vl, vr), D)
        de, dn = pe - STATION[0], pn - STATION[1]
        dist = math.hypot(de, dn)
        ue, un = de / dist, dn / dist
        r, q = rng.normal(0, sigma_r), rng.normal(0, sigma_t)
        out.append(Measurement(t, t + 0.1, pe + r * ue - q * un, pn + r * un + q * ue))
    return out


@pytest.mark.parametrize("where, expected", [((1.0, 0.5), (4e-6, 0.25e-6)),
                                             ((-3.0, 2.5), (0.25e-6, 4e-6))])
def test_measurement_noise_is_the_distance_along_and_the_angles_across_the_line_of_sight(
        where, expected):
    f = DozerFilter(dataclasses.replace(FilterConfig(), sigma_meas_m=0.002, sigma_cross_m=0.0005),
                    D, ideal_kappa_of_p(GAUGE), STATION)
    R = f._measurement_noise(Measurement(0.0, 0.0, *where))
    assert np.allclose(R, np.diag(expected), rtol=1e-12, atol=1e-18)
    # at 45 degrees: the eigenvector of the larger variance points at the station
    R = f._measurement_noise(Measurement(0.0, 0.0, STATION[0] + 1.0, STATION[1] + 1.0))
    values, vectors = np.linalg.eigh(R)
    assert values == pytest.approx([0.25e-6, 4e-6])
    assert abs(vectors[:, 1] @ np.array([1.0, 1.0]) / math.sqrt(2)) == pytest.approx(1.0)


def _mean_nis(meas, vl, vr, cross, **noise):
    """The mean normalised innovation squared of a filter with sigma_cross_m `cross` on the
    measurements, after its first 30 updates."""
    cfg = dataclasses.replace(_filter().cfg, sigma_meas_m=0.0015, sigma_cross_m=cross, **noise)
    f = DozerFilter(cfg, D, ideal_kappa_of_p(GAUGE), STATION)
    f.command(0.0, vl, vr)
    f.initialise(meas[0], 0.0)
    nis = []
    for m in meas[1:]:
        assert f.update(m)
        nis.append(float(f.ekf.y @ f.ekf.SI @ f.ekf.y))
    return np.mean(nis[30:])


def test_the_line_of_sight_model_matches_the_stations_noise_and_the_isotropic_one_does_not():
    """On a straight east, across the station's view, with the station's anisotropic noise.
    Next to no process noise (the drive is exactly the model's, so S is nearly R): the filter
    that knows the noise sees a mean squared Mahalanobis distance near 2 (two degrees of
    freedom), the one assuming sigma_r everywhere about 1 + 1/9. (Whether the better noise model
    tracks better is a closed-loop question: `dozer-tui bench --only controllers`.)"""
    vl, vr, _ = track_speeds_from_p(0.1, 100.0)
    meas = _los_measurements(vl, vr, 0.0015, 0.0005)
    quiet = {"sigma_speed_rel": 1e-3, "sigma_omega_base_radps": 1e-3, "sigma_omega_rel": 0.0}
    assert 1.4 < _mean_nis(meas, vl, vr, 0.0005, **quiet) < 2.8
    assert _mean_nis(meas, vl, vr, 0.0, **quiet) < 1.4


# ---- the optional model terms: the skid and the coloured turn-rate disturbance ----------------

def test_the_skid_term_moves_the_model_as_the_plant_skids():
    """With icr_shift_m the model's drive is the plant's kinematics (vehicle.arc_step with
    v_y = -x_ICR omega); without it the prediction misses the sideways slide."""
    vl, vr, _ = track_speeds_from_p(0.1, 130.0)
    v, omega = (vl + vr) / 2, (vr - vl) / GAUGE
    icr = 0.03
    truth = arc_step(0.0, 0.0, 0.0, v, omega, 2.0, v_y=-icr * omega)
    errors = {}
    for shift in (icr, 0.0):
        f = _filter(icr_shift_m=shift)
        f.command(0.0, vl, vr)
        f.initialise(Measurement(0.0, 0.0, D, 0.0), 0.0)
        pose = f.predict_to(2.0)
        errors[shift] = math.hypot(pose[0] - truth[0], pose[1] - truth[1])
        assert pose[2] == pytest.approx(truth[2], abs=1e-9)
    assert errors[icr] < 1e-7
    assert errors[0.0] > 0.005  # 2 s of a 3 cm skid on a 0.6 m circle: about a centimetre


def test_the_coloured_term_learns_a_turn_rate_the_map_does_not_know():
    """A drive that turns 0.05 rad/s more than the model's map says: the fourth state finds the
    difference and the innovations shrink against the three-state filter's."""
    vl, vr, _ = track_speeds_from_p(0.1, 120.0)
    v, extra = (vl + vr) / 2, 0.05
    omega = (vr - vl) / GAUGE + extra
    rms = {}
    for corr in (0.0, 5.0):
        f = _filter(omega_bias_corr_s=corr, sigma_omega_bias_radps=0.05,
                    sigma_omega_base_radps=0.005, sigma_omega_rel=0.0)
        f.command(0.0, vl, vr)
        rng = np.random.default_rng(1)
        inno = []
        for k in range(300):
            t = k / 10.0
            x, y, th = arc_step(0.0, 0.0, 0.0, v, omega, t)
            pe, pn = prism_position(x, y, th, D)
            m = Measurement(t, t + 0.1, pe + rng.normal(0, 0.0005), pn + rng.normal(0, 0.0005))
            if k == 0:
                f.initialise(m, 0.0)
                continue
            f.update(m)
            if k > 100:
                inno.append(math.hypot(*f.innovation[:2]))
        rms[corr] = float(np.sqrt(np.mean(np.square(inno))))
        if corr:
            assert len(f.ekf.x) == 4
            assert f.ekf.x[3] == pytest.approx(extra, rel=0.2)
    assert rms[5.0] < 0.8 * rms[0.0]


def test_the_coloured_terms_jacobian_is_the_motions_derivative():
    """The motion's covariance step uses d(E, N, heading, b) / d(b): central differences of the
    mean motion agree with it."""
    vl, vr, _ = track_speeds_from_p(0.1, 125.0)
    f = _filter(omega_bias_corr_s=0.8, sigma_omega_bias_radps=0.02, icr_shift_m=0.02)
    f.command(0.0, vl, vr)
    f.command(0.04, vl * 1.02, vr * 0.97)  # a command change inside the interval
    x0 = [0.1, 0.2, 0.3, 0.01]
    f.ekf.P = np.zeros((4, 4))
    f._motion(list(x0), (vl, vr), 0.0, 0.1, with_cov=True)
    jac = f._F[:, 3].copy()
    h = 1e-6
    plus, _ = f._motion([*x0[:3], x0[3] + h], (vl, vr), 0.0, 0.1, with_cov=False)
    minus, _ = f._motion([*x0[:3], x0[3] - h], (vl, vr), 0.0, 0.1, with_cov=False)
    numeric = (np.array(plus) - np.array(minus)) / (2 * h)
    assert jac == pytest.approx(numeric, rel=1e-3, abs=1e-9)
    assert jac[2] > 0.09 and jac[3] == pytest.approx(math.exp(-0.1 / 0.8))


def test_the_terms_off_are_the_three_state_filter():
    """Zero skid and either coloured setting 0: the shipped filter, three states."""
    for kw in ({}, {"omega_bias_corr_s": 1.0}, {"sigma_omega_bias_radps": 0.01}):
        f = _filter(**kw)
        f.initialise(Measurement(0.0, 0.0, D, 0.0), 0.0)
        assert f.ekf.x.shape == (3,) and f.ekf.P.shape == (3, 3)
