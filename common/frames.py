"""Rigid-body kinematics shared by the autopilot cores (Fossen 2011, ch. 2; SNAME notation).

eta = [x, y, z, phi, theta, psi]: NED position (m) and ZYX Euler angles (rad), earth frame.
nu = [u, v, w, p, q, r]: body FRD linear (m/s) and angular (rad/s) velocity.
Quaternions are scalar-first [w, x, y, z] and rotate body FRD -> NED (as MAVLink sends them).
Pure functions, no state.
"""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(a):
    """Wrap an angle (rad, scalar or array) to [-pi, pi)."""
    if isinstance(a, np.ndarray):
        return np.mod(a + math.pi, 2.0 * math.pi) - math.pi
    return (float(a) + math.pi) % (2.0 * math.pi) - math.pi


def rot_nb(phi: float, theta: float, psi: float) -> np.ndarray:
    """Rotation matrix R_b^n (3x3), body FRD -> NED, ZYX Euler angles (Fossen eq. 2.18)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
            [sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf],
            [-st, ct * sf, ct * cf],
        ]
    )


def t_theta(phi: float, theta: float) -> np.ndarray:
    """T_Theta (3x3): body rates [p, q, r] -> Euler rates (Fossen eq. 2.28). Singular at theta = +-90 deg."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct = math.cos(theta)
    if abs(ct) < 1e-6:
        ct = math.copysign(1e-6, ct)
    tt = math.sin(theta) / ct
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


def t_theta_inv(phi: float, theta: float) -> np.ndarray:
    """Inverse of T_Theta: Euler rates -> body rates (Fossen eq. 2.30)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    return np.array([[1.0, 0.0, -st], [0.0, cf, ct * sf], [0.0, -sf, ct * cf]])


def jacobian(eta: np.ndarray) -> np.ndarray:
    """J(eta) (6x6): eta_dot = J(eta) nu (Fossen eq. 2.40)."""
    j = np.zeros((6, 6))
    j[:3, :3] = rot_nb(eta[3], eta[4], eta[5])
    j[3:, 3:] = t_theta(eta[3], eta[4])
    return j


def jacobian_inv(eta: np.ndarray) -> np.ndarray:
    """J(eta)^-1 (6x6): nu = J^-1 eta_dot."""
    j = np.zeros((6, 6))
    j[:3, :3] = rot_nb(eta[3], eta[4], eta[5]).T
    j[3:, 3:] = t_theta_inv(eta[3], eta[4])
    return j


def quat_to_euler(q: np.ndarray) -> tuple[float, float, float]:
    """Scalar-first unit quaternion (body -> NED) -> ZYX Euler (phi, theta, psi), rad."""
    w, x, y, z = (float(v) for v in q)
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    theta = math.asin(s)
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


def euler_to_quat(phi: float, theta: float, psi: float) -> np.ndarray:
    """ZYX Euler (rad) -> scalar-first unit quaternion (body -> NED)."""
    cf, sf = math.cos(phi / 2), math.sin(phi / 2)
    ct, st = math.cos(theta / 2), math.sin(theta / 2)
    cp, sp = math.cos(psi / 2), math.sin(psi / 2)
    return np.array(
        [
            cf * ct * cp + sf * st * sp,
            sf * ct * cp - cf * st * sp,
            cf * st * cp + sf * ct * sp,
            cf * ct * sp - sf * st * cp,
        ]
    )


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Scalar-first unit quaternion -> R_b^n (3x3)."""
    w, x, y, z = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b of scalar-first quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def restoring_forces(
    eta: np.ndarray, weight_n: float, buoyancy_n: float, r_g: np.ndarray, r_b: np.ndarray
) -> np.ndarray:
    """g(eta) (6, body FRD, N / N m) of M nu_dot + C nu + D nu + g(eta) = tau (Fossen eq. 4.6).

    weight_n W = m g and buoyancy_n B (N); r_g, r_b centres of gravity and buoyancy (body, m, from the CO).
    """
    phi, theta = float(eta[3]), float(eta[4])
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    w, b = float(weight_n), float(buoyancy_n)
    xg, yg, zg = (float(v) for v in r_g)
    xb, yb, zb = (float(v) for v in r_b)
    return np.array(
        [
            (w - b) * st,
            -(w - b) * ct * sf,
            -(w - b) * ct * cf,
            -(yg * w - yb * b) * ct * cf + (zg * w - zb * b) * ct * sf,
            (zg * w - zb * b) * st + (xg * w - xb * b) * ct * cf,
            -(xg * w - xb * b) * ct * sf - (yg * w - yb * b) * st,
        ]
    )


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors (np.cross costs ~40 us a call through its axis handling; this ~2 us)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])
