"""Compiled inner maths of autopilot.estimation.navigation.NavigationEstimator.update_imu (numba, one call
per sample).

The same equations as the estimator's docstring, written out on scalars so one IMU sample costs a few
microseconds instead of tens of numpy calls:

- Mahony explicit complementary filter (Mahony, Hamel, Pflimlin 2008, IEEE TAC 53(5), the "explicit
  complementary filter"): omega_mes = k_P (v_meas x v_hat) (+ a heading term from the magnetometer),
  b_dot = -k_I omega_mes, q_dot = 1/2 q (x) (gyro - b + omega_mes), integrated as one rotation of
  |w| dt about w / |w| (exact for a constant rate over dt).
- Kalman prediction of the per-axis [p, v, b_a] filters: a = R_hat f + [0, 0, g] - b_a,
  P <- F P F' + Q (white acceleration noise, bias random walk).

Frames/units: body FRD for acc (m/s^2), gyro (rad/s) and mag (gauss); NED for the translation state (m, m/s,
m/s^2). Quaternions scalar-first, body -> NED. Every array is updated in place.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from common.checks import all_finite
from common.frames import quat_euler3, quat_mul4, quat_rot9, quat_unit4
from common.frames import warm_up as _warm_frames


@njit(cache=True, fastmath=False)
def imu_step(
    q, bias, omega, x, p, acc, gyr, mag, has_mag, dt, g, k_p, k_i, k_mag, declination, q_acc, q_bias
):
    """One IMU sample of dt s (> 0): attitude q (4), gyro bias (3), bias-corrected rate omega (3) and the
    translation filters x (3 axes x [p, v, b_a]), p (3 x 3 x 3) are updated in place.

    acc: specific force (m/s^2), gyr: rates (rad/s), mag: field (gauss, used when has_mag), body FRD.
    g: gravity (m/s^2); k_p, k_i, k_mag, declination (rad): filter gains; q_acc, q_bias: noise densities
    ((m/s^2)^2 s, (m/s^2)^2 / s)."""
    # long: one compiled kernel kept whole: it runs for every IMU sample, and split it would pay a call per
    # part and hand the new attitude from the Mahony step to the Kalman prediction through arrays
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    # R = R_b^n of q; row 2 is R' e_z (the estimated body "down"), rows 0-1 rotate mag to the earth frame
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_rot9(qw, qx, qy, qz)
    wm0 = 0.0
    wm1 = 0.0
    wm2 = 0.0
    ax, ay, az = acc[0], acc[1], acc[2]
    na = math.sqrt(ax * ax + ay * ay + az * az)
    if abs(na - g) < 1.5:
        vm0, vm1, vm2 = -ax / na, -ay / na, -az / na  # measured body "down"
        wm0 += k_p * (vm1 * r22 - vm2 * r21)  # k_P (v_meas x v_est), v_est = R' e_z = row 2 of R
        wm1 += k_p * (vm2 * r20 - vm0 * r22)
        wm2 += k_p * (vm0 * r21 - vm1 * r20)
    if has_mag and k_mag > 0:
        me0 = r00 * mag[0] + r01 * mag[1] + r02 * mag[2]
        me1 = r10 * mag[0] + r11 * mag[1] + r12 * mag[2]
        if math.hypot(me0, me1) > 1e-6:
            dpsi = math.atan2(me1, me0) - declination  # psi_hat - psi (mag)
            dpsi = (dpsi + math.pi) % (2 * math.pi) - math.pi
            c = -k_mag * dpsi  # R' [0, 0, c]
            wm0 += r20 * c
            wm1 += r21 * c
            wm2 += r22 * c
    wm = (wm0, wm1, wm2)
    for i in range(3):
        b = bias[i] - k_i * wm[i] * dt
        bias[i] = min(max(b, -0.1), 0.1)  # MEMS gyro bias stays well below 0.1 rad/s
        omega[i] = gyr[i] - bias[i]
    w0, w1, w2 = omega[0] + wm0, omega[1] + wm1, omega[2] + wm2
    nw = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    ang = nw * dt
    if ang > 1e-12:
        cw = math.cos(ang / 2)
        s = math.sin(ang / 2) / nw
        bw, bx, by, bz = cw, s * w0, s * w1, s * w2
        qw, qx, qy, qz = quat_unit4(*quat_mul4(qw, qx, qy, qz, bw, bx, by, bz))  # q (x) dq, normalised
        q[0], q[1], q[2], q[3] = qw, qx, qy, qz
    # --- translation prediction with the new attitude: a_ned = R f + [0, 0, g]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_rot9(qw, qx, qy, qz)
    a0 = r00 * ax + r01 * ay + r02 * az
    a1 = r10 * ax + r11 * ay + r12 * az
    a2 = r20 * ax + r21 * ay + r22 * az + g
    a = (a0, a1, a2)
    f01 = dt
    f02 = -0.5 * dt * dt
    f12 = -dt
    qa = q_acc * dt
    qb = q_bias * dt
    q00 = qa * dt * dt / 3
    q01 = qa * dt / 2
    for i in range(3):
        u = a[i] - x[i, 2]
        x[i, 0] += x[i, 1] * dt + 0.5 * u * dt * dt
        x[i, 1] += u * dt
        # P <- F P F' + Q with F = [[1, dt, -dt^2/2], [0, 1, -dt], [0, 0, 1]]
        m00, m01, m02 = p[i, 0, 0], p[i, 0, 1], p[i, 0, 2]
        m10, m11, m12 = p[i, 1, 0], p[i, 1, 1], p[i, 1, 2]
        m20, m21, m22 = p[i, 2, 0], p[i, 2, 1], p[i, 2, 2]
        # T = F P
        t00 = m00 + f01 * m10 + f02 * m20
        t01 = m01 + f01 * m11 + f02 * m21
        t02 = m02 + f01 * m12 + f02 * m22
        t10 = m10 + f12 * m20
        t11 = m11 + f12 * m21
        t12 = m12 + f12 * m22
        # (F P) F'
        p[i, 0, 0] = t00 + t01 * f01 + t02 * f02 + q00
        p[i, 0, 1] = t01 + t02 * f12 + q01
        p[i, 0, 2] = t02
        p[i, 1, 0] = t10 + t11 * f01 + t12 * f02 + q01
        p[i, 1, 1] = t11 + t12 * f12 + qa
        p[i, 1, 2] = t12
        p[i, 2, 0] = m20 + m21 * f01 + m22 * f02
        p[i, 2, 1] = m21 + m22 * f12
        p[i, 2, 2] = m22 + qb


@njit(cache=True, fastmath=False)
def scalar_update(x, p, idx, z, r, may_reject) -> bool:
    """Scalar Kalman update of one axis filter (x: 3 [p, v, b_a], p: 3 x 3, both in place) with the
    measurement z of state ``idx`` and variance r: K = P[:, idx] / (P[idx, idx] + r), x += K innov,
    P <- sym(P - K P[idx, :]). With may_reject, an innovation beyond 5 sigma is refused (returns False,
    nothing changed)."""
    innov = z - x[idx]
    s = p[idx, idx] + r
    if may_reject and innov * innov / s > 25.0:
        return False
    k0, k1, k2 = p[0, idx] / s, p[1, idx] / s, p[2, idx] / s
    x[0] += k0 * innov
    x[1] += k1 * innov
    x[2] += k2 * innov
    r0, r1, r2 = p[idx, 0], p[idx, 1], p[idx, 2]
    n = np.empty((3, 3))
    for i, k in enumerate((k0, k1, k2)):
        n[i, 0] = p[i, 0] - k * r0
        n[i, 1] = p[i, 1] - k * r1
        n[i, 2] = p[i, 2] - k * r2
    for i in range(3):
        for j in range(3):
            p[i, j] = 0.5 * (n[i, j] + n[j, i])
    return True


@njit(cache=True, fastmath=False)
def estimate_out(q, x, omega, eta, nu) -> None:
    """eta = [p (x[:, 0]), ZYX Euler of q], nu = [R(q)' v (x[:, 1]), omega], written in place (6 each)."""
    w, qx, qy, qz = q[0], q[1], q[2], q[3]
    eta[0], eta[1], eta[2] = x[0, 0], x[1, 0], x[2, 0]
    eta[3], eta[4], eta[5] = quat_euler3(w, qx, qy, qz)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_rot9(w, qx, qy, qz)
    v0, v1, v2 = x[0, 1], x[1, 1], x[2, 1]
    nu[0] = r00 * v0 + r10 * v1 + r20 * v2
    nu[1] = r01 * v0 + r11 * v1 + r21 * v2
    nu[2] = r02 * v0 + r12 * v1 + r22 * v2
    nu[3], nu[4], nu[5] = omega[0], omega[1], omega[2]


@njit(cache=True, fastmath=False)
def imu_sample_ok(acc, gyr, mag, has_mag, acc_max, gyr_max) -> bool:
    """True when accel and gyro (3 each, and mag when has_mag) are finite and within full scale
    (|a_i| <= acc_max m/s^2, |w_i| <= gyr_max rad/s): update_imu's input checks in one call."""
    for i in range(3):
        if not (math.isfinite(acc[i]) and math.isfinite(gyr[i])):
            return False
        if has_mag and not math.isfinite(mag[i]):
            return False
    for i in range(3):
        if abs(acc[i]) > acc_max or abs(gyr[i]) > gyr_max:
            return False
    return True


# indices of the packed IMU parameters (NavigationEstimator._imu_par, kept in sync by its properties)
PAR_G, PAR_KP, PAR_KI, PAR_KMAG, PAR_DECL, PAR_QACC, PAR_QBIAS, PAR_ACC_MAX, PAR_GYR_MAX = range(9)
N_IMU_PAR = 9


@njit(cache=True, fastmath=False)
def imu_update(q, bias, omega, x, p, acc, gyr, mag, has_mag, dt, par) -> bool:
    """imu_sample_ok then imu_step in one call: False (nothing changed) when the sample is not finite or
    beyond full scale, else the step of dt s and True. par: the packed gains (PAR_* indices: g m/s^2, k_p,
    k_i, k_mag, declination rad, q_acc, q_bias, then the full scales acc_max m/s^2 and gyr_max rad/s)."""
    if not imu_sample_ok(acc, gyr, mag, has_mag, par[PAR_ACC_MAX], par[PAR_GYR_MAX]):
        return False
    imu_step(
        q, bias, omega, x, p, acc, gyr, mag, has_mag, dt, par[PAR_G], par[PAR_KP], par[PAR_KI], par[PAR_KMAG],
        par[PAR_DECL], par[PAR_QACC], par[PAR_QBIAS],
    )  # fmt: skip
    return True


@njit(cache=True, fastmath=False)
def axis_update(x, p, axis, idx, z, r, may_reject) -> bool:
    """scalar_update on the filter of NED axis ``axis`` (x: 3 x 3, p: 3 x 3 x 3, in place): no views to
    build on the Python side."""
    return scalar_update(x[axis], p[axis], idx, z, r, may_reject)


@njit(cache=True, fastmath=False)
def imu_pressure_update(q, bias, omega, x, p, acc, gyr, mag, has_mag, dt, par, z, r, may_reject) -> int:
    """One sensor instant of IMU and pressure in one call: imu_update, then (when it took the sample) the
    depth update of the z filter, axis_update(x, p, 2, 0, z, r, may_reject) (z: NED m of the body origin,
    r: variance m^2). -1: the IMU sample refused, nothing changed; 0: IMU stepped, depth rejected; 1: both
    taken. The same arithmetic as the two calls one after the other (fastmath off: no contraction)."""
    if not imu_update(q, bias, omega, x, p, acc, gyr, mag, has_mag, dt, par):
        return -1
    return 1 if scalar_update(x[2], p[2], 0, z, r, may_reject) else 0


@njit(cache=True, fastmath=False)
def imu_pressure_run(
    q, bias, omega, x, p, par, t, acc, gyr, mag, flags, imu_mask, mag_mask, p_mask, pressure, p_scale, k0,
    stop, t_prev, t_now, jump_max, pa_max, p_atm, rho_g, band, r, cons, out,
) -> int:  # fmt: skip
    """Instants k0, k0 + 1, ... (< stop) each as imu_update (an IMU-only instant) or imu_pressure_update (with
    pressure), for as long as each is the regular case: the IMU measured (flags & imu_mask; the magnetometer
    with flags & mag_mask, the pressure with flags & p_mask), its time t within jump_max s of the newest
    (t_now) and 0 < t - t_prev <= 0.5 s after the last IMU sample, a pressure pa = pressure * p_scale (Pa)
    in (0, pa_max] with the depth (pa - p_atm) / rho_g (m) below band, the IMU sample taken; the depth
    update may reject while fewer than 5 in a row were (cons). Returns the instants taken; out = [t_prev,
    t_now, cons, rejected, the last depth update's t or NaN] after them. acc, gyr, mag: (k, 3) body FRD
    (m/s^2, rad/s, gauss); the arithmetic is the one-instant calls' (fastmath off)."""
    n = 0
    rejected = 0
    t_p = math.nan
    for i in range(k0, stop):
        ti = t[i]
        f = np.int64(flags[i])
        if (f & imu_mask) == 0 or not abs(ti - t_now) <= jump_max:
            break
        dt = ti - t_prev
        if not (0.0 < dt <= 0.5):
            break
        has_p = (f & p_mask) != 0
        depth = 0.0
        if has_p:
            pai = pressure[i] * p_scale
            if not (0.0 < pai <= pa_max):  # NaN fails too
                break
            depth = (pai - p_atm) / rho_g
            if depth <= band:
                break
        if not imu_update(q, bias, omega, x, p, acc[i], gyr[i], mag[i], (f & mag_mask) != 0, dt, par):
            break
        if has_p:
            if scalar_update(x[2], p[2], 0, depth - 0.0, r, cons < 5):
                cons = 0
            else:
                cons += 1
                rejected += 1
            t_p = ti
        t_prev = ti
        if ti > t_now:
            t_now = ti
        n += 1
    out[0], out[1], out[2], out[3], out[4] = t_prev, t_now, cons, rejected, t_p
    return n


@njit(cache=True, fastmath=False)
def navfix_update(x, p, pos, v_ned, has_vel, r_pos, r_vel, may_reject) -> bool:
    """A nav fix on filters that all hold a position: the three position updates (pos: NED m, variance r_pos
    m^2), then, with has_vel, the three velocity updates (v_ned: NED m/s, variance r_vel), each as
    scalar_update in that order; True when none was rejected (every update runs either way)."""
    ok = True
    for i in range(3):
        ok &= scalar_update(x[i], p[i], 0, pos[i], r_pos, may_reject)
    if has_vel:
        for i in range(3):
            ok &= scalar_update(x[i], p[i], 1, v_ned[i], r_vel, may_reject)
    return ok


@njit(cache=True, fastmath=False)
def navfix_inputs_plain(pos, vel, quat, has_quat, pos_max, vel_max) -> bool:
    """True when a nav fix is plainly acceptable: pos and vel (3 each) finite and within pos_max (m) and
    vel_max (m/s) per element, and with has_quat the quaternion (4) finite with a squared norm >= 0.2501
    (clear of the 0.5 norm limit). False asks for the exact checks one by one (they name the problem)."""
    for i in range(3):
        if not (abs(pos[i]) <= pos_max and abs(vel[i]) <= vel_max):  # NaN fails too
            return False
    if has_quat:
        n2 = 0.0
        for i in range(4):
            if not math.isfinite(quat[i]):
                return False
            n2 += quat[i] * quat[i]
        if not n2 >= 0.2501:
            return False
    return True


_warm = False


def warm_up() -> None:
    """Load (or compile) imu_step once, at start-up rather than at the first IMU sample (~1 s on a busy
    machine even from numba's cache). Idempotent."""
    global _warm
    if _warm:
        return
    z3 = np.zeros(3)
    imu_step(
        np.array([1.0, 0.0, 0.0, 0.0]), z3.copy(), z3.copy(), np.zeros((3, 3)), np.zeros((3, 3, 3)),
        np.array([0.0, 0.0, -9.8]), z3.copy(), z3.copy(), True, 0.004, 9.80665,
        0.5, 0.02, 0.3, 0.0, 0.0025, 1e-6,
    )  # fmt: skip
    all_finite(z3)
    imu_sample_ok(z3, z3, z3, True, 1.0, 1.0)
    scalar_update(np.zeros(3), np.eye(3), 0, 0.0, 1.0, True)
    estimate_out(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros((3, 3)), z3, np.empty(6), np.empty(6))
    par = np.array([9.80665, 0.5, 0.02, 0.3, 0.0, 0.0025, 1e-6, 160.0, 35.0])
    imu_update(
        np.array([1.0, 0.0, 0.0, 0.0]), z3.copy(), z3.copy(), np.zeros((3, 3)), np.zeros((3, 3, 3)),
        np.array([0.0, 0.0, -9.8]), z3.copy(), z3.copy(), True, 0.004, par,
    )  # fmt: skip
    p3 = np.tile(np.eye(3), (3, 1, 1))
    axis_update(np.zeros((3, 3)), p3, 2, 0, 0.0, 1.0, True)
    imu_pressure_update(
        np.array([1.0, 0.0, 0.0, 0.0]), z3.copy(), z3.copy(), np.zeros((3, 3)), np.tile(np.eye(3), (3, 1, 1)),
        np.array([0.0, 0.0, -9.8]), z3.copy(), z3.copy(), True, 0.004, par, 0.0, 1.0, True,
    )  # fmt: skip
    row = np.zeros((2, 12))  # strided columns of a (k, n) matrix (k >= 2), as the HIL source views its read
    imu_pressure_run(
        np.array([1.0, 0.0, 0.0, 0.0]), z3.copy(), z3.copy(), np.zeros((3, 3)), np.tile(np.eye(3), (3, 1, 1)),
        par, np.zeros(2), row[:, 0:3], row[:, 3:6], row[:, 6:9], row[:, 9], 1, 2, 4, row[:, 10], 100.0,
        0, 0, 0.0, 0.0, 5.0, 1.2e8, 101325.0, 9777.0, 0.02, 4e-4, 0, np.zeros(5),
    )  # fmt: skip
    navfix_update(np.zeros((3, 3)), p3, z3, z3, True, 1.0, 1.0, True)
    navfix_inputs_plain(z3, z3, np.array([1.0, 0.0, 0.0, 0.0]), True, 1.0, 1.0)
    _warm_frames()  # quat_to_rot_into of the navigation fix
    _warm = True
