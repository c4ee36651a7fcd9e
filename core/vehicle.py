"""Tracked-vehicle model of the paper, eq. (1)-(11): the one place for the p <-> track-speed relations.

Sign convention: plane frame x = Easting, y = Northing, heading theta
counter-clockwise from +x. Curvature kappa and radius R are positive for LEFT turns, i.e. when the
right track is faster (v_r > v_l, p > 100). The paper's eq. (4) counts the angle clockwise
(geodetic azimuth); here d_theta = +(v_r - v_l) * dt / B, the same magnitude with the CCW sign.

Units: metres, seconds, radians; p is in percent (p = 100 * v_r / v_l).

Array functions take and give numpy arrays (floats give floats); the scalar forms at the end
(`body_velocities`, `arc_increment`, `track_arc_increment`) are plain float arithmetic for the
plant's 200 Hz step and the filter's sub-steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from math import cos as _cos
from math import sin as _sin

import numpy as np

POfKappa = Callable[[float, float], float]  # (curvature [1/m], speed [m/s]) -> p [%]
KappaOfP = Callable[[float, float], float]  # (p [%], speed [m/s]) -> curvature [1/m]


def mean_speed(v_left_mps, v_right_mps):
    """Mean speed of the vehicle [m/s]; floats give a float, arrays an array."""
    if type(v_left_mps) is float and type(v_right_mps) is float:
        return (v_left_mps + v_right_mps) / 2.0  # eq. (1)
    return (np.asarray(v_left_mps) + np.asarray(v_right_mps)) / 2.0


def distance_travelled(v_mps, dt_s):
    return np.asarray(v_mps) * dt_s  # eq. (2)


def curvature_from_speeds(v_left_mps, v_right_mps, gauge_m):
    """Curvature [1/m], positive left: kappa = (v_r - v_l) / (B * v). Zero at standstill."""
    vl = np.asarray(v_left_mps, dtype=float)
    vr = np.asarray(v_right_mps, dtype=float)
    v = (vl + vr) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(v != 0.0, (vr - vl) / (gauge_m * np.where(v != 0.0, v, 1.0)), 0.0)
    return k if k.ndim else float(k)


def radius_from_speeds(v_left_mps, v_right_mps, gauge_m):
    """Turn radius [m] of eq. (3), positive left; inf when driving straight."""
    vl = float(v_left_mps)
    vr = float(v_right_mps)
    if vr == vl:
        return math.inf
    return gauge_m * (vl + vr) / (2.0 * (vr - vl))  # eq. (3)


def heading_change(v_left_mps, v_right_mps, dt_s, gauge_m):
    """Exact heading increment [rad], CCW positive: (v_r - v_l) * dt / B.

    Eq. (4) writes arctan((v_l - v_r) dt / B) for a clockwise angle; the arctan differs from the
    exact increment by (omega dt)^3 / 3, under 1e-6 rad at 10 Hz on the oval.
    """
    return (np.asarray(v_right_mps) - np.asarray(v_left_mps)) * dt_s / gauge_m


def track_speed_from_roller(omega_radps, roller_radius_m, slip=0.0):
    """Track speed from the driving roller's angular speed, eq. (5), with slip i, eq. (7)."""
    return roller_radius_m * np.asarray(omega_radps) * (1.0 - np.asarray(slip))  # eq. (5), (7)


def slip_ratio(v_track_mps, v_actual_mps):
    """Slip i = (v - v') / v of eq. (6): v commanded track speed, v' actual. 0 when v = 0."""
    v = np.asarray(v_track_mps, dtype=float)
    va = np.asarray(v_actual_mps, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        i = np.where(v != 0.0, (v - va) / np.where(v != 0.0, v, 1.0), 0.0)  # eq. (6)
    return i if i.ndim else float(i)


def p_from_speeds(v_left_mps, v_right_mps):
    """Steering parameter p = 100 * v_r / v_l [%], eq. (8)."""
    if v_left_mps == 0:
        raise ValueError("p is undefined when the left track stands still")
    return 100.0 * v_right_mps / v_left_mps  # eq. (8)


def radius_from_p(p, gauge_m):
    """Turn radius [m] from p, eq. (9); positive left, inf at p = 100."""
    q = p / 100.0
    if q == 1.0:
        return math.inf
    return gauge_m * (1.0 + q) / (2.0 * (q - 1.0))  # eq. (9)


def curvature_from_p(p, gauge_m):
    """Curvature [1/m] from p by the ideal eq. (9): kappa = 2 (p - 100) / (B (100 + p)).

    A float p gives a float by plain float arithmetic (the loops' path), an array an array."""
    if type(p) is not float:
        p = np.asarray(p, dtype=float)
        if p.ndim == 0:
            p = float(p)
    return 2.0 * (p - 100.0) / (gauge_m * (100.0 + p))  # eq. (9)


def p_from_curvature(kappa, gauge_m):
    """Inverse of eq. (9): p = 100 (2 + kappa B) / (2 - kappa B). Needs |kappa B| < 2.

    A float kappa gives a float by plain float arithmetic (the loops' path), an array an array."""
    if type(kappa) is not float:
        kappa = np.asarray(kappa, dtype=float)
        if kappa.ndim == 0:
            kappa = float(kappa)
    kb = kappa * gauge_m
    if type(kb) is float and -2.0 < kb < 2.0:
        return 100.0 * (2.0 + kb) / (2.0 - kb)  # eq. (9) inverse
    if np.any(np.abs(kb) >= 2.0):
        raise ValueError(f"curvature {kappa} 1/m is beyond a pivot turn for gauge {gauge_m} m")
    return 100.0 * (2.0 + kb) / (2.0 - kb)


def ideal_p_of_kappa(effective_gauge_m: float) -> POfKappa:
    """The pre-control map of the ideal eq. (9) inverse with an effective gauge (used until a
    steering calibration is loaded); the speed is ignored."""
    def p_of_kappa(kappa: float, speed_mps: float) -> float:
        return p_from_curvature(kappa, effective_gauge_m)
    return p_of_kappa


def ideal_kappa_of_p(effective_gauge_m: float) -> KappaOfP:
    """The filter's process model of the ideal eq. (9) with an effective gauge (used until a
    steering calibration is loaded); the speed is ignored."""
    def kappa_of_p(p: float, speed_mps: float) -> float:
        return curvature_from_p(p, effective_gauge_m)
    return kappa_of_p


def track_speeds_from_p(v_mps, p, max_track_speed_mps=math.inf):
    """Track speeds (v_l, v_r) [m/s] that keep the mean speed v at ratio p, eq. (10)-(11).

    If either exceeds the maximum track speed, both are scaled down so that p is kept (the mean
    speed drops instead). Returns (v_left, v_right, clipped).
    """
    if p <= -100.0:
        raise ValueError(f"p = {p} leaves no positive left-track speed")
    v_left = 2.0 * v_mps / (1.0 + p / 100.0)  # eq. (11), from eq. (10)
    v_right = v_left * p / 100.0  # eq. (11)
    peak = max(abs(v_left), abs(v_right))
    if peak > max_track_speed_mps:
        scale = max_track_speed_mps / peak
        return v_left * scale, v_right * scale, True
    return v_left, v_right, False


def prism_position(cg_e_m, cg_n_m, heading_rad, prism_offset_m):
    """Prism position (e, n) [m]: `prism_offset_m` ahead of the CG along the heading.

    A float heading gives floats (math module), an array arrays."""
    if type(heading_rad) is float:
        return cg_e_m + prism_offset_m * _cos(heading_rad), cg_n_m + prism_offset_m * _sin(heading_rad)
    return (cg_e_m + prism_offset_m * np.cos(heading_rad),
            cg_n_m + prism_offset_m * np.sin(heading_rad))


def cg_from_prism(prism_e_m, prism_n_m, heading_rad, prism_offset_m):
    """CG position (e, n) [m] of a prism `prism_offset_m` ahead of it; as `prism_position`."""
    if type(heading_rad) is float:
        return prism_e_m - prism_offset_m * _cos(heading_rad), prism_n_m - prism_offset_m * _sin(heading_rad)
    return (prism_e_m - prism_offset_m * np.cos(heading_rad),
            prism_n_m - prism_offset_m * np.sin(heading_rad))


def arc_step(x, y, theta, v_x, omega, dt, v_y=0.0):
    """Exact pose update for constant body velocities over dt.

    v_x forward, v_y to the left (lateral skid) in the body frame, omega CCW. Works on numpy
    arrays element-wise. Never Euler: the chord of the arc is used, sinc avoids 0/0 at omega = 0.
    """
    h = omega * dt
    c = np.sinc(h / (2.0 * np.pi))  # sin(h/2)/(h/2)
    mid = theta + h / 2.0
    cm, sm = np.cos(mid), np.sin(mid)
    x_new = x + dt * c * (v_x * cm - v_y * sm)
    y_new = y + dt * c * (v_x * sm + v_y * cm)
    return x_new, y_new, theta + h



# -- scalar forms for the loops: plain floats and the math module (numpy per scalar costs ~20x)


def body_velocities(v_left_mps: float, v_right_mps: float, inv_gauge_1pm: float,
                    icr_shift_m: float = 0.0) -> tuple[float, float, float]:
    """Body velocities (v_x forward, v_y to the left [m/s], omega CCW [rad/s]) from the track
    speeds, for a gauge given as its inverse 1/B [1/m] (an effective gauge, chi * B, in the plant).

    v_x is the mean speed of eq. (1); omega = (v_r - v_l) / B is eq. (4) per unit time; an
    instantaneous centre of rotation x_ICR ahead of the CG makes the body skid sideways,
    v_y = -x_ICR * omega.
    """
    omega = (v_right_mps - v_left_mps) * inv_gauge_1pm
    return (v_left_mps + v_right_mps) * 0.5, -icr_shift_m * omega, omega


def arc_increment(theta_rad: float, v_mps: float, omega_radps: float,
                  dt_s: float) -> tuple[float, float, float]:
    """Pose increment (dx, dy, dtheta) [m, m, rad] over dt_s at constant forward speed v_mps
    and yaw rate: the chord of the arc, as in `arc_step`, with sin(h/2)/(h/2) = 1 - h^2/24
    (h = omega dt; relative error h^4/1920, 3e-9 at h = 0.05 rad). For |h| well below 1.
    """
    h = omega_radps * dt_s
    mid = theta_rad + 0.5 * h
    cv = dt_s * (1.0 - h * h / 24.0) * v_mps
    return cv * _cos(mid), cv * _sin(mid), h


def track_arc_increment(theta_rad: float, v_left_mps: float, v_right_mps: float, inv_gauge_1pm: float,
                        icr_shift_m: float, dt_s: float) -> tuple[float, float, float]:
    """Pose increment (dx, dy, dtheta) over dt_s from constant track speeds: `body_velocities`
    followed by the chord of `arc_increment` with the sideways skid v_y.

    The two written out in one function, operation for operation, because this is the plant's
    200 Hz step, where a second call costs 10 % of its time.
    """
    omega = (v_right_mps - v_left_mps) * inv_gauge_1pm
    v_x = (v_left_mps + v_right_mps) * 0.5
    v_y = -icr_shift_m * omega
    h = omega * dt_s
    mid = theta_rad + 0.5 * h
    c = dt_s * (1.0 - h * h / 24.0)
    cm, sm = _cos(mid), _sin(mid)
    return c * (v_x * cm - v_y * sm), c * (v_x * sm + v_y * cm), h
