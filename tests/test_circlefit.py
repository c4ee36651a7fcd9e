"""Circle and line fits on synthetic arcs of known centre and radius."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.calibration.circlefit import (
    fit_arc_curvature,
    fit_circle_algebraic,
    fit_circle_geometric,
    fit_circle_robust,
    fit_line,
    heading_change_estimate,
    prism_to_cg_radius,
    ransac_circle,
    swept_angle,
)

XC, YC = 2.0, -1.0


def arc(r, a0, a1, n, sigma, rng, xc=XC, yc=YC):
    a = np.linspace(a0, a1, n)
    xy = np.column_stack([xc + r * np.cos(a), yc + r * np.sin(a)])
    return xy + rng.normal(0.0, sigma, xy.shape)


def push_radially(xy, mask, by_m, xc=XC, yc=YC):
    """Move the masked points `by_m` outward from the centre (one-sided: biases a plain fit)."""
    out = xy.copy()
    d = out[mask] - [xc, yc]
    out[mask] += np.reshape(by_m, (-1, 1)) * d / np.linalg.norm(d, axis=1)[:, None]
    return out


def test_algebraic_fit_is_exact_without_noise_even_on_a_short_arc():
    xy = arc(1.3, 0.2, 0.2 + math.radians(30), 50, 0.0, np.random.default_rng(0))
    xc, yc, r = fit_circle_algebraic(xy)
    assert (xc, yc, r) == pytest.approx((XC, YC, 1.3), abs=1e-9)


def test_collinear_points_have_no_circle():
    xy = np.column_stack([np.linspace(0, 1, 20), np.linspace(0, 2, 20)])
    with pytest.raises(ValueError, match="collinear"):
        fit_circle_algebraic(xy)


def test_geometric_fit_on_a_noisy_quarter_circle():
    rng = np.random.default_rng(1)
    xy = arc(1.0, 0.0, math.pi / 2, 150, 0.002, rng)
    fit = fit_circle_geometric(xy)
    assert abs(fit.r - 1.0) < 4 * fit.sigma_r
    assert abs(fit.xc - XC) < 4 * fit.sigma_xc and abs(fit.yc - YC) < 4 * fit.sigma_yc
    assert 1.2e-3 < fit.sigma_r < 2.2e-3  # short-arc bias study: sd 1.62 mm at 90 deg
    assert fit.residual_rms_m == pytest.approx(0.002, rel=0.2)  # radial part of the noise
    assert fit.n_used == fit.n_total == 150 and fit.inliers.all()


def test_geometric_fit_on_a_full_circle_is_sub_millimetre():
    rng = np.random.default_rng(2)
    fit = fit_circle_geometric(arc(0.75, 0.0, 2 * math.pi, 600, 0.0015, rng))
    assert fit.r == pytest.approx(0.75, abs=3e-4)
    assert fit.sigma_r < 1e-4


def test_geometric_fit_improves_a_poor_start():
    rng = np.random.default_rng(3)
    xy = arc(0.6, 0.0, math.pi, 200, 0.001, rng)
    fit = fit_circle_geometric(xy, start=(XC + 0.2, YC - 0.1, 0.4))
    assert (fit.xc, fit.yc, fit.r) == pytest.approx((XC, YC, 0.6), abs=1e-3)


def test_sigma_r_agrees_with_monte_carlo():
    rng = np.random.default_rng(4)
    fits = [fit_circle_geometric(arc(1.0, 0.0, math.pi / 2, 150, 0.002, rng)) for _ in range(200)]
    mc_sd = np.std([f.r for f in fits], ddof=1)
    mean_sigma = np.mean([f.sigma_r for f in fits])
    assert 0.8 < mean_sigma / mc_sd < 1.25
    assert abs(np.mean([f.r for f in fits]) - 1.0) < 3 * mc_sd / math.sqrt(200)  # unbiased


def test_robust_fit_recovers_radius_where_plain_fit_does_not():
    rng = np.random.default_rng(5)
    clean = arc(0.75, 0.0, 2 * math.pi, 600, 0.0015, rng)
    bad = rng.random(600) < 0.05
    xy = push_radially(clean, bad, 0.03)  # 5 % outliers of 3 cm
    plain = fit_circle_geometric(xy)
    robust = fit_circle_robust(xy, threshold_m=0.005, rng=np.random.default_rng(6))
    assert abs(plain.r - 0.75) > 1e-3
    assert abs(robust.r - 0.75) < 3e-4
    assert robust.residual_rms_m < 0.0025 < plain.residual_rms_m


def test_outlier_step_flags_the_injected_outliers_and_few_good_points():
    rng = np.random.default_rng(7)
    clean = arc(0.75, 0.0, 2 * math.pi, 600, 0.0015, rng)
    bad = rng.random(600) < 0.05
    xy = push_radially(clean, bad, np.where(rng.random(bad.sum()) < 0.5, -0.03, 0.03))
    fit = fit_circle_robust(xy, rng=np.random.default_rng(8))
    assert not np.any(fit.inliers & bad)  # every 3 cm outlier is out
    assert (~fit.inliers & ~bad).sum() <= 6  # <= 1 % of the good points lost (3 sigma: ~0.3 %)
    assert fit.n_total == 600 and fit.n_used == int(fit.inliers.sum())


def test_ransac_survives_a_cluster_from_a_lock_loss_jump():
    rng = np.random.default_rng(9)
    xy = arc(1.0, 0.0, math.pi, 300, 0.0015, rng)
    xy[100:140] += [0.03, 0.02]  # 40 consecutive points offset: a prism swap
    fit = fit_circle_robust(xy, rng=np.random.default_rng(10))
    assert fit.r == pytest.approx(1.0, abs=1e-3)
    assert not fit.inliers[100:140].any()
    assert abs(fit_circle_geometric(xy).r - 1.0) > abs(fit.r - 1.0)


def test_ransac_is_reproducible_and_checks_its_threshold():
    xy = arc(1.0, 0.0, math.pi, 100, 0.0015, np.random.default_rng(11))
    a = ransac_circle(xy, 0.005, np.random.default_rng(3))
    b = ransac_circle(xy, 0.005, np.random.default_rng(3))
    assert np.array_equal(a, b) and a.sum() > 95
    with pytest.raises(ValueError, match="positive"):
        ransac_circle(xy, 0.0, np.random.default_rng(3))


def test_prism_circle_to_cg_circle():
    r_cg, d = 0.75, 0.07
    theta = np.linspace(0, 2 * math.pi, 400)
    cg = np.column_stack([r_cg * np.cos(theta), r_cg * np.sin(theta)])
    heading = theta + math.pi / 2  # CCW motion: the body axis is the tangent
    prism = cg + d * np.column_stack([np.cos(heading), np.sin(heading)])
    fit = fit_circle_geometric(prism)
    assert fit.r == pytest.approx(math.hypot(r_cg, d), abs=1e-9)
    assert prism_to_cg_radius(fit.r, d) == pytest.approx(r_cg, abs=1e-9)
    assert fit.r - r_cg == pytest.approx(0.0033, abs=1e-4)  # the short-arc bias of a CG circle fit
    with pytest.raises(ValueError, match="smaller than the prism offset"):
        prism_to_cg_radius(0.05, d)


def test_swept_angle_and_heading_change_carry_the_turning_sense():
    rng = np.random.default_rng(12)
    left = arc(0.5, 0.0, 1.5 * math.pi, 300, 0.001, rng)
    right = left[::-1]
    assert swept_angle(left, XC, YC) == pytest.approx(1.5 * math.pi, abs=1e-2)
    assert swept_angle(right, XC, YC) == pytest.approx(-1.5 * math.pi, abs=1e-2)
    assert heading_change_estimate(left) == pytest.approx(1.5 * math.pi, rel=0.03)
    assert heading_change_estimate(right) == pytest.approx(-1.5 * math.pi, rel=0.03)


def test_line_fit_direction_and_residual():
    rng = np.random.default_rng(13)
    s = np.linspace(0, 2, 200)
    ang = math.radians(-30)
    xy = np.column_stack([1 + s * math.cos(ang), 3 + s * math.sin(ang)])
    xy += rng.normal(0, 0.001, xy.shape)
    line = fit_line(xy)
    assert line.heading_rad == pytest.approx(ang, abs=2e-3)
    assert line.residual_rms_m == pytest.approx(0.001, rel=0.2)
    assert fit_line(xy[::-1]).heading_rad == pytest.approx(ang + math.pi, abs=2e-3)


def path_with_curvature(kappa, length, n, sigma, rng, heading0=0.4):
    s = np.linspace(0, length, n)
    th = heading0 + kappa * s
    if kappa == 0:
        x, y = s * math.cos(heading0), s * math.sin(heading0)
    else:
        x = (np.sin(th) - math.sin(heading0)) / kappa
        y = -(np.cos(th) - math.cos(heading0)) / kappa
    return np.column_stack([x, y]) + rng.normal(0, sigma, (n, 2))


@pytest.mark.parametrize("kappa", [0.2, -0.28, 0.6])
def test_arc_fit_of_a_near_straight_drive(kappa):
    rng = np.random.default_rng(14)
    xy = path_with_curvature(kappa, 1.5, 250, 0.0015, rng)
    fit = fit_arc_curvature(xy)
    assert abs(fit.kappa_1pm - kappa) < 4 * fit.sigma_kappa
    assert fit.sigma_kappa < 0.005
    assert fit.heading_change_rad == pytest.approx(kappa * 1.5, rel=0.02)
    assert fit.path_length_m == pytest.approx(1.5, rel=0.01)


def test_arc_fit_of_a_straight_line_is_zero_within_its_sigma_and_ignores_outliers():
    rng = np.random.default_rng(15)
    xy = path_with_curvature(0.0, 2.0, 300, 0.0015, rng)
    bad = rng.random(300) < 0.05
    xy[bad] += [0.0, 0.03]  # one-sided: would bend a plain fit
    fit = fit_arc_curvature(xy)
    assert abs(fit.kappa_1pm) < 4 * fit.sigma_kappa
    assert not np.any(fit.inliers & bad)
    assert fit.residual_rms_m < 0.0025
