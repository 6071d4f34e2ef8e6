"""Compiled per-sample law of autopilot.control.pid.PIDController (numba, one call per control sample).

The equations of the PID module docstring written out on scalars and 6-vectors, so one sample is one compiled
call rather than some forty small numpy operations. Frames/units as there: eta NED m / ZYX rad, nu body FRD
m/s, rad/s, tau body FRD N / N m. The result agrees with the numpy form to rounding (summation order only;
tests/autopilot/control/test_pid.py keeps the numpy form as its oracle).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from common.checks import all_finite  # one kernel for both modules
from common.frames import euler_rot9, t_theta_inv9


@njit(cache=True, fastmath=False)
def pid_law(
    eta, nu, eta_r, eta_r_dot, eta_r_ddot, integral, saturated, dt, kp, ki, kd, imax, izone_t, izone_r,
    ff_acc, ff_damp, ff_g, m, d_lin, d_quad, weight, buoy, r_g, r_b, tau, e, e_v,
):  # fmt: skip
    """One PID sample. Updates ``integral`` (6: NED position part, body attitude part) when dt > 0 and writes
    tau, e (body error), e_v (body velocity error), all 6-vectors, in place. saturated: the allocator scaled
    the last tau down (conditional integration)."""
    phi, theta, psi = eta[3], eta[4], eta[5]
    cf, sf = math.cos(phi), math.sin(phi)  # for g(eta) below
    ct, st = math.cos(theta), math.sin(theta)
    rm = euler_rot9(phi, theta, psi)  # R = R_b^n (ZYX); rt = R^T
    # rt, ti (3 x 3), err, nu_r, a_r, g (6): views of one allocation (six cost ~0.36 us a sample, one ~0.07)
    buf = np.empty(42)
    rt = buf[0:9].reshape((3, 3))
    rt[0, 0], rt[1, 0], rt[2, 0] = rm[0], rm[1], rm[2]
    rt[0, 1], rt[1, 1], rt[2, 1] = rm[3], rm[4], rm[5]
    rt[0, 2], rt[1, 2], rt[2, 2] = rm[6], rm[7], rm[8]
    ti = buf[9:18].reshape((3, 3))  # T_Theta^-1
    tm = t_theta_inv9(phi, theta)
    ti[0, 0], ti[0, 1], ti[0, 2] = tm[0], tm[1], tm[2]
    ti[1, 0], ti[1, 1], ti[1, 2] = tm[3], tm[4], tm[5]
    ti[2, 0], ti[2, 1], ti[2, 2] = tm[6], tm[7], tm[8]
    err = buf[18:24]
    for i in range(3):
        err[i] = eta[i] - eta_r[i]
        err[3 + i] = (eta[3 + i] - eta_r[3 + i] + math.pi) % (2.0 * math.pi) - math.pi
    nu_r = buf[24:30]
    a_r = buf[30:36]
    for i in range(3):
        s_e = s_t = s_n = s_a = s_d = s_ad = 0.0
        for j in range(3):
            s_e += rt[i, j] * err[j]
            s_t += ti[i, j] * err[3 + j]
            s_n += rt[i, j] * eta_r_dot[j]
            s_d += ti[i, j] * eta_r_dot[3 + j]
            s_a += rt[i, j] * eta_r_ddot[j]
            s_ad += ti[i, j] * eta_r_ddot[3 + j]
        e[i], e[3 + i] = s_e, s_t
        nu_r[i], nu_r[3 + i] = s_n, s_d
        a_r[i], a_r[3 + i] = s_a, s_ad
    # a_r[:3] -= omega x (R^T p_r_dot)
    w0, w1, w2 = nu[3], nu[4], nu[5]
    v0, v1, v2 = nu_r[0], nu_r[1], nu_r[2]
    a_r[0] -= w1 * v2 - w2 * v1
    a_r[1] -= w2 * v0 - w0 * v2
    a_r[2] -= w0 * v1 - w1 * v0
    for i in range(6):
        e_v[i] = nu[i] - nu_r[i]
    if dt > 0:
        for i in range(6):
            ei = err[i] if i < 3 else e[i]
            zone = izone_t if i < 3 else izone_r
            new_i = integral[i] + (ei if abs(ei) <= zone else 0.0) * dt
            if saturated and abs(new_i) > abs(integral[i]):  # conditional integration: only shrink
                new_i = integral[i]
            lim = imax[i] / max(ki[i], 1e-12) if ki[i] > 0 else 0.0
            integral[i] = min(max(new_i, -lim), lim)
    # restoring forces g(eta) (Fossen eq. 4.6)
    wb = weight - buoy
    xg, yg, zg = r_g[0], r_g[1], r_g[2]
    xb, yb, zb = r_b[0], r_b[1], r_b[2]
    g = buf[36:42]
    g[0] = wb * st
    g[1] = -wb * ct * sf
    g[2] = -wb * ct * cf
    g[3] = -(yg * weight - yb * buoy) * ct * cf + (zg * weight - zb * buoy) * ct * sf
    g[4] = (zg * weight - zb * buoy) * st + (xg * weight - xb * buoy) * ct * cf
    g[5] = -(xg * weight - xb * buoy) * ct * sf - (yg * weight - yb * buoy) * st
    for i in range(6):
        s_m = s_l = s_q = 0.0
        for j in range(6):
            s_m += m[i, j] * a_r[j]
            s_l += d_lin[i, j] * nu_r[j]
            s_q += d_quad[i, j] * (abs(nu_r[j]) * nu_r[j])
        if i < 3:
            ib = rt[i, 0] * integral[0] + rt[i, 1] * integral[1] + rt[i, 2] * integral[2]
        else:
            ib = integral[i]
        ff = ff_acc * s_m + ff_damp * (s_l + s_q) + ff_g * g[i]
        tau[i] = ff - kp[i] * e[i] - kd[i] * e_v[i] - ki[i] * ib


# layout of the packed parameters of pid_step (PIDController._par): 6-vectors kp, ki, kd, imax, then the
# scalars izone_t, izone_r, ff_acc, ff_damp, ff_g, weight, buoyancy, then r_g (3) and r_b (3)
P_KP, P_KI, P_KD, P_IMAX = 0, 6, 12, 18
P_IZONE_T, P_IZONE_R, P_FF_ACC, P_FF_DAMP, P_FF_G, P_WEIGHT, P_BUOY = range(24, 31)
P_RG, P_RB = 31, 34
N_PAR = 37


@njit(cache=True, fastmath=False)
def pid_step(eta, nu, eta_r, eta_r_dot, eta_r_ddot, integral, saturated, dt, par, mats, out) -> bool:
    """The input checks and pid_law in one call: False (nothing changed) when eta, nu or a reference vector
    (6 each) holds NaN/inf; else pid_law with the packed parameters par (P_* layout), mats = [M, D_lin,
    D_quad] (3 x 6 x 6) and out = [tau, e, e_v] (3 x 6, written), and True."""
    for i in range(6):
        if not (
            math.isfinite(eta[i])
            and math.isfinite(nu[i])
            and math.isfinite(eta_r[i])
            and math.isfinite(eta_r_dot[i])
            and math.isfinite(eta_r_ddot[i])
        ):
            return False
    pid_law(
        eta, nu, eta_r, eta_r_dot, eta_r_ddot, integral, saturated, dt, par[P_KP:P_KP + 6],
        par[P_KI:P_KI + 6], par[P_KD:P_KD + 6], par[P_IMAX:P_IMAX + 6], par[P_IZONE_T], par[P_IZONE_R],
        par[P_FF_ACC], par[P_FF_DAMP], par[P_FF_G], mats[0], mats[1], mats[2], par[P_WEIGHT], par[P_BUOY],
        par[P_RG:P_RG + 3], par[P_RB:P_RB + 3], out[0], out[1], out[2],
    )  # fmt: skip
    return True


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernels once per process at construction, not at the first armed step (a real-
    time loop would miss deadlines there). Idempotent."""
    global _warm
    if _warm:
        return
    z6, m6 = np.zeros(6), np.eye(6)
    all_finite(z6)
    pid_law(
        z6, z6, z6, z6, z6, np.zeros(6), False, 0.02, z6, z6, z6, z6, 1.0, 0.2, 1.0, 1.0, 1.0, m6, m6, m6,
        0.0, 0.0, np.zeros(3), np.zeros(3), np.empty(6), np.empty(6), np.empty(6),
    )  # fmt: skip
    pid_step(
        z6, z6, z6, z6, z6, np.zeros(6), False, 0.02, np.zeros(N_PAR), np.zeros((3, 6, 6)), np.empty((3, 6))
    )
    _warm = True
