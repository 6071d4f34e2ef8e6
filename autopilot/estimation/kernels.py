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

The estimator's whole state lives in one float64 array (NavigationEstimator._s, layout S_* below: attitude,
bias, rate, the three axis filters, the packed gains, the source clocks, counters and the pressure constants),
so a regular IMU or pressure sample is one compiled call on it (imu_intake, pressure_intake,
imu_pressure_intake) with the sample's own arrays: no Python bookkeeping, no array built per sample. Those
three take exactly float64 vectors (explicit signatures, no compile at run time): any other input raises
numba's TypeError, and the estimator then takes its general path, which converts and checks.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba import types as nt

from common.checks import all_finite
from common.frames import quat_euler3, quat_mul4, quat_rot9, quat_unit4
from common.frames import warm_up as _warm_frames

# ----------------------------------------------------------------------------- the estimator's state array
G = 9.80665  # standard gravity, m/s^2 (the pressure depth's rho g)
MAX_TIME_JUMP_S = 5.0  # navigation.MAX_TIME_JUMP_S: a stamp this far from the newest is not a regular one
PRESSURE_MAX_PA = 1.2e8  # navigation.PRESSURE_MAX_PA: deeper than the deepest ocean (~1.1e8 Pa at 11 km)
NAVFIX_POS_MAX_M = 1e6  # navigation.NAVFIX_POS_MAX_M: a fix 1000 km from home is broken
NAVFIX_VEL_MAX = 100.0  # navigation.NAVFIX_VEL_MAX: m/s
NAN = math.nan

# NavigationEstimator._s: the slots of its state (a time NaN = none yet; flags and counts as 0.0 / 1.0 / n)
S_Q, S_BIAS, S_OMEGA, S_X, S_P = 0, 4, 7, 10, 19  # q (4), gyro bias (3), omega (3), x (3 x 3), P (3 x 3 x 3)
S_PAR = 46  # the packed gains (N_IMU_PAR, PAR_* offsets)
S_T_IMU, S_T_PRESSURE, S_T_NAVFIX, S_T_GPS = 55, 56, 57, 58  # each source's last sample time (s)
S_T_NOW, S_T_COAST, S_JUMPS, S_ATT_INIT = 59, 60, 61, 62  # newest time, coasting time, time jumps, levelled
S_POS_INIT = 63  # per NED axis: the filter holds a position (3)
S_CONS, S_REJ, S_REJ_TOTAL = 66, 69, 72  # per source (navfix, gps, pressure): refused in a row, in all; total
S_P_ATM, S_RHO, S_BAND, S_R_DEPTH, S_LEVER = 73, 74, 75, 76, 77  # Pa, kg/m^3, m, m^2, the port (3, body m)
S_R_POS, S_R_VEL, S_K_QUAT = 80, 81, 82  # nav-fix variances (m^2, (m/s)^2), attitude blend (0..1)
N_STATE = 83
K_NAVFIX, K_GPS, K_PRESSURE = 0, 1, 2  # offsets in S_CONS and S_REJ


# offsets of the packed IMU gains from S_PAR (NavigationEstimator's k_p .. q_bias properties write them)
PAR_G, PAR_KP, PAR_KI, PAR_KMAG, PAR_DECL, PAR_QACC, PAR_QBIAS, PAR_ACC_MAX, PAR_GYR_MAX = range(9)
N_IMU_PAR = 9


@njit(cache=True, fastmath=False)
def imu_step(st, acc, gyr, mag, has_mag, dt) -> None:
    """One IMU sample of dt s (> 0) on the state array st (S_* slots, written in place): attitude q, gyro
    bias, bias-corrected rate omega and the translation filters x (3 axes x [p, v, b_a]) and P (3 x 3 x 3),
    with the packed gains of st (PAR_* at S_PAR: g m/s^2, k_P, k_I, k_mag, declination rad, q_acc
    (m/s^2)^2 s, q_bias (m/s^2)^2 / s). Every slot read and written by its flat index: no views (each would
    cost a reference count and an array struct per sample).

    acc: specific force (m/s^2), gyr: rates (rad/s), mag: field (gauss, used when has_mag), body FRD."""
    par = S_PAR
    g, k_p, k_i, k_mag = st[par + PAR_G], st[par + PAR_KP], st[par + PAR_KI], st[par + PAR_KMAG]
    declination, q_acc, q_bias = st[par + PAR_DECL], st[par + PAR_QACC], st[par + PAR_QBIAS]
    # long: one compiled kernel kept whole: it runs for every IMU sample, and split it would pay a call per
    # part and hand the new attitude from the Mahony step to the Kalman prediction through arrays
    qw, qx, qy, qz = st[S_Q + 0], st[S_Q + 1], st[S_Q + 2], st[S_Q + 3]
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
        b = st[S_BIAS + i] - k_i * wm[i] * dt
        st[S_BIAS + i] = min(max(b, -0.1), 0.1)  # MEMS gyro bias stays well below 0.1 rad/s
        st[S_OMEGA + i] = gyr[i] - st[S_BIAS + i]
    w0, w1, w2 = st[S_OMEGA + 0] + wm0, st[S_OMEGA + 1] + wm1, st[S_OMEGA + 2] + wm2
    nw = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    ang = nw * dt
    if ang > 1e-12:
        cw = math.cos(ang / 2)
        s = math.sin(ang / 2) / nw
        bw, bx, by, bz = cw, s * w0, s * w1, s * w2
        qw, qx, qy, qz = quat_unit4(*quat_mul4(qw, qx, qy, qz, bw, bx, by, bz))  # q (x) dq, normalised
        st[S_Q + 0], st[S_Q + 1], st[S_Q + 2], st[S_Q + 3] = qw, qx, qy, qz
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
        u = a[i] - st[S_X + 3 * i + 2]
        st[S_X + 3 * i + 0] += st[S_X + 3 * i + 1] * dt + 0.5 * u * dt * dt
        st[S_X + 3 * i + 1] += u * dt
        # P <- F P F' + Q with F = [[1, dt, -dt^2/2], [0, 1, -dt], [0, 0, 1]]
        m00, m01, m02 = st[S_P + 9 * i + 0], st[S_P + 9 * i + 1], st[S_P + 9 * i + 2]
        m10, m11, m12 = st[S_P + 9 * i + 3], st[S_P + 9 * i + 4], st[S_P + 9 * i + 5]
        m20, m21, m22 = st[S_P + 9 * i + 6], st[S_P + 9 * i + 7], st[S_P + 9 * i + 8]
        # T = F P
        t00 = m00 + f01 * m10 + f02 * m20
        t01 = m01 + f01 * m11 + f02 * m21
        t02 = m02 + f01 * m12 + f02 * m22
        t10 = m10 + f12 * m20
        t11 = m11 + f12 * m21
        t12 = m12 + f12 * m22
        # (F P) F'
        st[S_P + 9 * i + 0] = t00 + t01 * f01 + t02 * f02 + q00
        st[S_P + 9 * i + 1] = t01 + t02 * f12 + q01
        st[S_P + 9 * i + 2] = t02
        st[S_P + 9 * i + 3] = t10 + t11 * f01 + t12 * f02 + q01
        st[S_P + 9 * i + 4] = t11 + t12 * f12 + qa
        st[S_P + 9 * i + 5] = t12
        st[S_P + 9 * i + 6] = m20 + m21 * f01 + m22 * f02
        st[S_P + 9 * i + 7] = m21 + m22 * f12
        st[S_P + 9 * i + 8] = m22 + qb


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
    # N = P - K P[idx, :] on scalars (no array per update), then P = (N + N') / 2
    n00, n01, n02 = p[0, 0] - k0 * r0, p[0, 1] - k0 * r1, p[0, 2] - k0 * r2
    n10, n11, n12 = p[1, 0] - k1 * r0, p[1, 1] - k1 * r1, p[1, 2] - k1 * r2
    n20, n21, n22 = p[2, 0] - k2 * r0, p[2, 1] - k2 * r1, p[2, 2] - k2 * r2
    p[0, 0], p[0, 1], p[0, 2] = 0.5 * (n00 + n00), 0.5 * (n01 + n10), 0.5 * (n02 + n20)
    p[1, 0], p[1, 1], p[1, 2] = 0.5 * (n10 + n01), 0.5 * (n11 + n11), 0.5 * (n12 + n21)
    p[2, 0], p[2, 1], p[2, 2] = 0.5 * (n20 + n02), 0.5 * (n21 + n12), 0.5 * (n22 + n22)
    return True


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


@njit(cache=True, fastmath=False)
def imu_update(st, acc, gyr, mag, has_mag, dt) -> bool:
    """imu_sample_ok then imu_step on the state st in one call: False (nothing changed) when the sample is not
    finite or beyond full scale (the full scales at S_PAR + PAR_ACC_MAX, PAR_GYR_MAX), else the step of dt s
    and True."""
    if not imu_sample_ok(acc, gyr, mag, has_mag, st[S_PAR + PAR_ACC_MAX], st[S_PAR + PAR_GYR_MAX]):
        return False
    imu_step(st, acc, gyr, mag, has_mag, dt)
    return True


@njit(cache=True, fastmath=False)
def axis_update(x, p, axis, idx, z, r, may_reject) -> bool:
    """scalar_update on the filter of NED axis ``axis`` (x: 3 x 3, p: 3 x 3 x 3, in place): no views to
    build on the Python side."""
    return scalar_update(x[axis], p[axis], idx, z, r, may_reject)


@njit(cache=True, fastmath=False)
def _imu_dt(s, t) -> float:
    """The interval (s) of an IMU sample at t when it is the regular case (a levelled filter, t within
    MAX_TIME_JUMP_S of the newest time, 0 < t - the last IMU time <= 0.5 s), else -1.0."""
    if not abs(t - s[S_T_NOW]) <= MAX_TIME_JUMP_S or s[S_ATT_INIT] == 0.0:  # NaN (no time yet) fails too
        return -1.0
    dt = t - s[S_T_IMU]
    return dt if 0.0 < dt <= 0.5 else -1.0


@njit(cache=True, fastmath=False)
def _depth_regular(s, pa, imu_alive) -> float:
    """The depth (m) of a pressure pa (Pa) when it is the regular case (pa in (0, PRESSURE_MAX_PA], the IMU
    alive, the port at the origin, the depth filter anchored, the depth below the surface band), else NaN."""
    if not (0.0 < pa <= PRESSURE_MAX_PA) or not imu_alive:
        return NAN
    if s[S_LEVER] != 0.0 or s[S_LEVER + 1] != 0.0 or s[S_LEVER + 2] != 0.0 or s[S_POS_INIT + 2] == 0.0:
        return NAN
    depth = (pa - s[S_P_ATM]) / (s[S_RHO] * G)
    return depth if depth > s[S_BAND] else NAN


@njit(cache=True, fastmath=False)
def _imu_take(s, acc, gyr, mag, has_mag, t, dt) -> bool:
    """The IMU step of a regular sample (False, nothing changed: not 3-vectors, not finite or beyond full
    scale) and its bookkeeping: the IMU time t, the newest time, no time jump pending."""
    if acc.shape[0] != 3 or gyr.shape[0] != 3 or (has_mag and mag.shape[0] != 3):
        return False
    if not imu_update(s, acc, gyr, mag, has_mag, dt):
        return False
    s[S_JUMPS] = 0.0
    s[S_T_IMU] = t
    if t > s[S_T_NOW]:
        s[S_T_NOW] = t
    return True


@njit(cache=True, fastmath=False)
def _depth_take(s, t, depth) -> None:
    """The depth update (z of the body origin = depth, the port at the origin) of a regular pressure sample
    at t and its bookkeeping: the pressure time, no coasting; accepted: none rejected in a row, refused (5
    sigma, while fewer than 5 in a row were): one more in a row and in all."""
    s[S_T_PRESSURE] = t
    s[S_T_COAST] = NAN
    cons = s[S_CONS + K_PRESSURE]
    x, p = s[S_X : S_X + 9].reshape((3, 3)), s[S_P : S_P + 27].reshape((3, 3, 3))
    if scalar_update(x[2], p[2], 0, depth - 0.0, s[S_R_DEPTH], cons < 5.0):
        s[S_CONS + K_PRESSURE] = 0.0
    else:
        s[S_CONS + K_PRESSURE] = cons + 1.0
        s[S_REJ + K_PRESSURE] += 1.0
        s[S_REJ_TOTAL] += 1.0


# The intakes' signatures: contiguous float64 vectors only (the estimator's _vec64 sends a strided view to
# the general path), the magnetometer a vector or None: every one compiled at import, two per intake
_C = nt.float64[::1]  # a contiguous float64 vector
_F = nt.float64
_IMU_SIGS = [nt.boolean(_C, _C, _C, m, _F) for m in (_C, nt.none)]
_IMU_P_SIGS = [nt.boolean(_C, _C, _C, m, _F, _F, _F) for m in (_C, nt.none)]


@njit(cache=True, fastmath=False)
def imu_intake_nomag(s, acc, gyr, t) -> bool:
    """imu_intake of a sample without a magnetometer reading (mag None): the same step, for a compiled
    caller that runs the estimator's IMU intake inside its own loop (hil.run.fused_inprocess)."""
    dt = _imu_dt(s, t)
    if dt < 0.0:
        return False
    return _imu_take(s, acc, gyr, acc, False, t, dt)


@njit(cache=True, fastmath=False)
def imu_intake_mag(s, acc, gyr, mag, t) -> bool:
    """imu_intake of a sample with a magnetometer reading mag, for a compiled caller (as
    imu_intake_nomag)."""
    dt = _imu_dt(s, t)
    if dt < 0.0:
        return False
    return _imu_take(s, acc, gyr, mag, True, t, dt)


@njit(_IMU_SIGS, cache=True, fastmath=False)
def imu_intake(s, acc, gyr, mag, t) -> bool:
    """NavigationEstimator.update_imu of a regular sample on the state s in one call: True, done; False,
    nothing changed (the first samples, gaps, stale or repeated stamps, refused samples: the general path
    takes them). acc (m/s^2), gyr (rad/s), mag (gauss or None), body FRD; t (s)."""
    if mag is None:
        return imu_intake_nomag(s, acc, gyr, t)
    return imu_intake_mag(s, acc, gyr, mag, t)


@njit(nt.boolean(_C, nt.float64, nt.float64, nt.float64), cache=True, fastmath=False)
def pressure_intake(s, t, pa, imu_timeout) -> bool:
    """NavigationEstimator.update_pressure of a regular sample (t finite and within MAX_TIME_JUMP_S of the
    newest time, the IMU alive: its last sample at most imu_timeout s old or none yet, then _depth_regular)
    in one call: True, done; False, nothing changed."""
    t_imu = s[S_T_IMU]
    if not abs(t) <= math.inf or not abs(t - s[S_T_NOW]) <= MAX_TIME_JUMP_S:
        return False
    if not (t_imu != t_imu or t - t_imu <= imu_timeout):  # the IMU lost: the general path coasts
        return False
    depth = _depth_regular(s, pa, True)
    if depth != depth:
        return False
    s[S_JUMPS] = 0.0
    if t > s[S_T_NOW]:
        s[S_T_NOW] = t
    _depth_take(s, t, depth)
    return True


@njit(_IMU_P_SIGS, cache=True, fastmath=False)
def imu_pressure_intake(s, acc, gyr, mag, t, pa, imu_timeout) -> bool:
    """imu_intake then pressure_intake of one instant t in one call, when both are the regular case: True,
    done; False, nothing changed (the caller makes the two calls). imu_timeout (s): the pressure's "IMU
    alive" holds when it is >= 0, the IMU sample being of the same instant."""
    dt = _imu_dt(s, t)
    if dt < 0.0:
        return False
    depth = _depth_regular(s, pa, imu_timeout >= 0.0)
    if depth != depth:
        return False
    if mag is None:
        took = _imu_take(s, acc, gyr, acc, False, t, dt)
    else:
        took = _imu_take(s, acc, gyr, mag, True, t, dt)
    if took:
        _depth_take(s, t, depth)
    return took


@njit(cache=True, fastmath=False)
def imu_pressure_run(
    s, t, acc, gyr, mag, flags, imu_mask, mag_mask, p_mask, pressure, p_scale, k0, stop, imu_timeout
) -> int:
    """Instants k0, k0 + 1, ... (< stop) each as imu_intake (an IMU-only instant) or imu_pressure_intake
    (with pressure) on the state s, for as long as each is the regular case: the IMU measured (flags &
    imu_mask; the magnetometer with flags & mag_mask, the pressure with flags & p_mask), a pressure pa =
    pressure * p_scale (Pa). None at all unless the filter is levelled, the depth anchored, the port at the
    origin and imu_timeout >= 0 (s). Returns the instants taken. acc, gyr, mag: (k, 3) body FRD (m/s^2,
    rad/s, gauss)."""
    if s[S_ATT_INIT] == 0.0 or s[S_POS_INIT + 2] == 0.0 or not imu_timeout >= 0.0:
        return 0
    if s[S_LEVER] != 0.0 or s[S_LEVER + 1] != 0.0 or s[S_LEVER + 2] != 0.0:
        return 0
    n = 0
    for i in range(k0, stop):
        ti = t[i]
        f = np.int64(flags[i])
        if (f & imu_mask) == 0:
            break
        dt = _imu_dt(s, ti)
        if dt < 0.0:
            break
        has_p = (f & p_mask) != 0
        depth = 0.0
        if has_p:
            depth = _depth_regular(s, pressure[i] * p_scale, True)
            if depth != depth:
                break
        if not _imu_take(s, acc[i], gyr[i], mag[i], (f & mag_mask) != 0, ti, dt):
            break
        if has_p:
            _depth_take(s, ti, depth)
        n += 1
    return n


@njit(cache=True, fastmath=False)
def estimate_state(s, eta, nu) -> None:
    """eta = [p (x[:, 0]), ZYX Euler of q], nu = [R(q)' v (x[:, 1]), omega] of the state s, written in place
    (6 each)."""
    w, qx, qy, qz = s[S_Q], s[S_Q + 1], s[S_Q + 2], s[S_Q + 3]
    eta[0], eta[1], eta[2] = s[S_X], s[S_X + 3], s[S_X + 6]
    eta[3], eta[4], eta[5] = quat_euler3(w, qx, qy, qz)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_rot9(w, qx, qy, qz)
    v0, v1, v2 = s[S_X + 1], s[S_X + 4], s[S_X + 7]
    nu[0] = r00 * v0 + r10 * v1 + r20 * v2
    nu[1] = r01 * v0 + r11 * v1 + r21 * v2
    nu[2] = r02 * v0 + r12 * v1 + r22 * v2
    nu[3], nu[4], nu[5] = s[S_OMEGA], s[S_OMEGA + 1], s[S_OMEGA + 2]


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


_NAVFIX_SIGS = [nt.boolean(_C, _C, _C, _C, m, _F, _F) for m in (_C, nt.none)]


@njit(_NAVFIX_SIGS, cache=True, fastmath=False)
def navfix_intake(s, pos, vel, v_ned, quat, t, imu_timeout) -> bool:
    """NavigationEstimator.update_navfix of a regular fix on the state s in one call: True, done; False,
    nothing changed (the general path takes it). Regular: t finite, pos (NED m) and vel (body m/s) both
    given and plainly acceptable (navfix_inputs_plain, the quaternion too when given), the IMU alive (its
    last sample at most imu_timeout s old, or none yet: no coasting), t no time jump, the quaternion ignored
    (none, or a blend gain <= 0), the filter not lost (fewer than 5 fixes refused in a row) and holding a
    position on every axis. v_ned: vel rotated to NED by the caller (numpy's product, R(q) of s). Then the
    six updates of navfix_update and their count, as the general path."""
    if not abs(t) <= math.inf or pos.shape[0] != 3 or vel.shape[0] != 3 or v_ned.shape[0] != 3:
        return False
    if quat is None:
        plain = navfix_inputs_plain(pos, vel, pos, False, NAVFIX_POS_MAX_M, NAVFIX_VEL_MAX)
    else:
        plain = quat.shape[0] == 4 and s[S_K_QUAT] <= 0.0
        plain = plain and navfix_inputs_plain(pos, vel, quat, True, NAVFIX_POS_MAX_M, NAVFIX_VEL_MAX)
    if not plain:
        return False
    t_imu, t_now = s[S_T_IMU], s[S_T_NOW]
    if not (t_imu != t_imu or t - t_imu <= imu_timeout):  # the IMU lost: the general path coasts
        return False
    if t_now == t_now and not abs(t - t_now) <= MAX_TIME_JUMP_S:
        return False
    cons = s[S_CONS + K_NAVFIX]
    if cons >= 5.0 or s[S_POS_INIT] == 0.0 or s[S_POS_INIT + 1] == 0.0 or s[S_POS_INIT + 2] == 0.0:
        return False
    s[S_T_COAST] = NAN
    s[S_JUMPS] = 0.0
    s[S_T_NAVFIX] = t
    if t_now != t_now or t > t_now:
        s[S_T_NOW] = t
    x, p = s[S_X : S_X + 9].reshape((3, 3)), s[S_P : S_P + 27].reshape((3, 3, 3))
    if navfix_update(x, p, pos, v_ned, True, s[S_R_POS], s[S_R_VEL], True):  # cons < 5: may reject
        s[S_CONS + K_NAVFIX] = 0.0
    else:
        s[S_CONS + K_NAVFIX] = cons + 1.0
        s[S_REJ + K_NAVFIX] += 1.0
        s[S_REJ_TOTAL] += 1.0
    return True


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernels without explicit signatures once, at start-up rather than at the first
    sample (~1 s on a busy machine even from numba's cache). Idempotent."""
    global _warm
    if _warm:
        return
    z3 = np.zeros(3)
    all_finite(z3)
    imu_sample_ok(z3, z3, z3, True, 1.0, 1.0)
    scalar_update(np.zeros(3), np.eye(3), 0, 0.0, 1.0, True)
    p3 = np.tile(np.eye(3), (3, 1, 1))
    axis_update(np.zeros((3, 3)), p3, 2, 0, 0.0, 1.0, True)
    st = np.zeros(N_STATE)  # imu_intake & co. are compiled for their signatures at import (from the cache)
    estimate_state(st, np.empty(6), np.empty(6))
    st[S_PAR : S_PAR + N_IMU_PAR] = (9.80665, 0.5, 0.02, 0.3, 0.0, 0.0025, 1e-6, 160.0, 35.0)
    imu_update(st, np.array([0.0, 0.0, -9.8]), z3, z3, True, 0.004)  # the general path's (contiguous) vectors
    row = np.zeros((1, 9))[0]
    imu_update(st, row[0:3], row[3:6], row[6:9], True, 0.004)  # ... and its flattened views
    row = np.zeros((2, 12))  # strided columns of a (k, n) matrix (k >= 2), as the HIL source views its read
    imu_pressure_run(st, np.zeros(2), row[:, 0:3], row[:, 3:6], row[:, 6:9], row[:, 9], 1, 2, 4, row[:, 10],
                     100.0, 0, 0, 0.1)  # fmt: skip
    navfix_update(np.zeros((3, 3)), p3, z3, z3, True, 1.0, 1.0, True)
    navfix_inputs_plain(z3, z3, np.array([1.0, 0.0, 0.0, 0.0]), True, 1.0, 1.0)
    _warm_frames()  # quat_to_rot_into of the navigation fix
    _warm = True
