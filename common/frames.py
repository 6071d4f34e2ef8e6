"""The one set of rigid-body rotations and kinematics of the project (Fossen 2011, ch. 2; SNAME notation).

eta = [x, y, z, phi, theta, psi]: NED position (m) and ZYX Euler angles (rad), earth frame.
nu = [u, v, w, p, q, r]: body FRD linear (m/s) and angular (rad/s) velocity.
Quaternions are scalar-first [w, x, y, z] and rotate body FRD -> NED (as MAVLink sends them).

Two layers, one arithmetic:
- compiled kernels (numba) on scalars that return tuples (``euler_rot9``, ``quat_rot9``, ``euler_quat4``,
  ``quat_euler3``, ``quat_unit4``, ``quat_mul4``, ``t_theta9``, ``t_theta_inv9``) and two that write a 3 x 3
  array (``rot_nb_into``, ``quat_to_rot_into``). Other compiled kernels call them directly (imported as
  module globals, numba compiles them into the caller, so no call overhead and no allocation);
- thin Python wrappers returning numpy arrays (``rot_nb``, ``quat_to_rot``, ``euler_to_quat``,
  ``quat_to_euler``, ``quat_mul``, ``t_theta``, ``t_theta_inv``, ``jacobian``, ``jacobian_inv``) for the
  Python code. Every user, simulator or autopilot, gets the same numbers for the same input.
Pure functions, no state.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


# ------------------------------------------------------------------------------------------ compiled kernels
@njit(cache=True, fastmath=False)
def euler_rot9(phi, theta, psi):
    """R_b^n = Rz(psi) Ry(theta) Rx(phi) (body FRD -> NED) of ZYX Euler angles (rad), row by row (Fossen eq.
    2.18)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (
        cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st,
        sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf,
        -st, ct * sf, ct * cf,
    )  # fmt: skip


@njit(cache=True, fastmath=False)
def quat_rot9(w, x, y, z):
    """R_b^n of the scalar-first quaternion [w, x, y, z] taken as it is (unit for a rotation; not normalised
    here), row by row (Fossen eq. 2.72)."""
    return (
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
        2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
        2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
    )  # fmt: skip


@njit(cache=True, fastmath=False)
def quat_unit4(w, x, y, z):
    """[w, x, y, z] / |q| (|q| = sqrt(w^2 + x^2 + y^2 + z^2), summed in this order)."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return w / n, x / n, y / n, z / n


@njit(cache=True, fastmath=False)
def euler_quat4(phi, theta, psi):
    """Scalar-first unit quaternion (body FRD -> NED) of ZYX Euler angles (rad); w < 0 is possible (the sign
    is not chosen here)."""
    cf, sf = math.cos(phi / 2), math.sin(phi / 2)
    ct, st = math.cos(theta / 2), math.sin(theta / 2)
    cp, sp = math.cos(psi / 2), math.sin(psi / 2)
    return (
        cf * ct * cp + sf * st * sp,
        sf * ct * cp - cf * st * sp,
        cf * st * cp + sf * ct * sp,
        cf * ct * sp - sf * st * cp,
    )


@njit(cache=True, fastmath=False)
def quat_euler3(w, x, y, z):
    """ZYX Euler angles (phi, theta, psi; rad) of a unit scalar-first quaternion (body FRD -> NED); the sine
    of theta is clipped to [-1, 1] (theta = +-pi/2 at the singularity)."""
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


@njit(cache=True, fastmath=False)
def quat_mul4(aw, ax, ay, az, bw, bx, by, bz):
    """Hamilton product a (x) b of scalar-first quaternions."""
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@njit(cache=True, fastmath=False)
def t_theta9(phi, theta):
    """T_Theta: body rates [p, q, r] -> Euler rates, row by row (Fossen eq. 2.28). Singular at theta = +-90
    deg: |cos theta| is held at 1e-6 or more there."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct = math.cos(theta)
    if abs(ct) < 1e-6:
        ct = math.copysign(1e-6, ct)
    tt = math.sin(theta) / ct
    return 1.0, sf * tt, cf * tt, 0.0, cf, -sf, 0.0, sf / ct, cf / ct


@njit(cache=True, fastmath=False)
def t_theta_inv9(phi, theta):
    """T_Theta^-1: Euler rates -> body rates, row by row (Fossen eq. 2.30)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    return 1.0, 0.0, -st, 0.0, cf, ct * sf, 0.0, -sf, ct * cf


@njit(cache=True, fastmath=False)
def _put9(m, r) -> None:
    """r[i, j] (3 x 3, written) = m[3 i + j] for a 9-tuple m, row by row."""
    r[0, 0], r[0, 1], r[0, 2] = m[0], m[1], m[2]
    r[1, 0], r[1, 1], r[1, 2] = m[3], m[4], m[5]
    r[2, 0], r[2, 1], r[2, 2] = m[6], m[7], m[8]


@njit(cache=True, fastmath=False)
def rot_nb_into(phi, theta, psi, r) -> None:
    """r (3 x 3, written) = R_b^n of ZYX Euler angles (euler_rot9)."""
    _put9(euler_rot9(phi, theta, psi), r)


@njit(cache=True, fastmath=False)
def quat_to_rot_into(q, r) -> None:
    """r (3 x 3, written) = R_b^n of the quaternion q (4, float64) taken as it is (quat_rot9)."""
    _put9(quat_rot9(q[0], q[1], q[2], q[3]), r)


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernels once per process, before a timed loop (a first call from a loop would
    pay it there). Idempotent."""
    global _warm
    if _warm:
        return
    r = np.empty((3, 3))
    quat_to_rot_into(np.array([1.0, 0.0, 0.0, 0.0]), r)
    rot_nb_into(0.0, 0.0, 0.0, r)
    quat_euler3(*quat_unit4(*quat_mul4(*euler_quat4(0.0, 0.0, 0.0), 1.0, 0.0, 0.0, 0.0)))
    t_theta9(0.0, 0.0)
    t_theta_inv9(0.0, 0.0)
    # the scalar kernels the Python wrappers call (rot_nb, quat_to_rot: a signature of their own)
    euler_rot9(0.0, 0.0, 0.0)
    quat_rot9(1.0, 0.0, 0.0, 0.0)
    _warm = True


# ------------------------------------------------------------------------------------------ Python wrappers
def wrap_angle(a):
    """Wrap an angle (rad, scalar or array) to [-pi, pi)."""
    if isinstance(a, np.ndarray):
        return np.mod(a + math.pi, 2.0 * math.pi) - math.pi
    return (float(a) + math.pi) % (2.0 * math.pi) - math.pi


def _mat3(m: tuple) -> np.ndarray:
    return np.array(m).reshape(3, 3)


def rot_nb(phi: float, theta: float, psi: float) -> np.ndarray:
    """Rotation matrix R_b^n (3x3), body FRD -> NED, ZYX Euler angles (Fossen eq. 2.18)."""
    return _mat3(euler_rot9(float(phi), float(theta), float(psi)))


def t_theta(phi: float, theta: float) -> np.ndarray:
    """T_Theta (3x3): body rates [p, q, r] -> Euler rates (Fossen eq. 2.28). Singular at theta = +-90 deg."""
    return _mat3(t_theta9(float(phi), float(theta)))


def t_theta_inv(phi: float, theta: float) -> np.ndarray:
    """Inverse of T_Theta: Euler rates -> body rates (Fossen eq. 2.30)."""
    return _mat3(t_theta_inv9(float(phi), float(theta)))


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


def quat_to_euler(q) -> tuple[float, float, float]:
    """Scalar-first unit quaternion (body -> NED) -> ZYX Euler (phi, theta, psi), rad."""
    w, x, y, z = (float(v) for v in q)
    return quat_euler3(w, x, y, z)


def unit_quat_to_euler(q) -> np.ndarray:
    """ZYX Euler angles [phi, theta, psi] (rad) of a scalar-first quaternion of any non-zero norm (normalised
    first, quat_unit4): the attitude of the simulator's state."""
    w, x, y, z = (float(v) for v in q)
    return np.array(quat_euler3(*quat_unit4(w, x, y, z)))


def euler_to_quat(phi: float, theta: float, psi: float) -> np.ndarray:
    """ZYX Euler (rad) -> scalar-first unit quaternion (body -> NED), euler_quat4."""
    return np.array(euler_quat4(float(phi), float(theta), float(psi)))


def quat_to_rot(q) -> np.ndarray:
    """Scalar-first unit quaternion -> R_b^n (3x3), taken as it is (quat_rot9)."""
    w, x, y, z = (float(v) for v in q)
    return _mat3(quat_rot9(w, x, y, z))


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product a * b of scalar-first quaternions."""
    aw, ax, ay, az = (float(v) for v in a)
    bw, bx, by, bz = (float(v) for v in b)
    return np.array(quat_mul4(aw, ax, ay, az, bw, bx, by, bz))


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
