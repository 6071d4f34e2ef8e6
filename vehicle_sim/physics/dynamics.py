"""Fossen 6-DOF underwater vehicle dynamics with thrusters, in one numba-compiled fixed-step RK4 loop.

Model (Fossen 2011, "Handbook of Marine Craft Hydrodynamics and Motion Control", eqs. 8.1-8.3 / 10.1; seed 000
eqs. (1)-(2)), body FRD about the body origin CO, earth NED:

    p_n_dot = R(q) v                                         (NED m/s)
    q_dot   = 1/2 q (x) [0, w]                               (scalar-first, body FRD -> NED, renormalised)
    M_RB nu_dot + C_RB(nu) nu + M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r + g(q) = tau + tau_dist

with nu = [v; w], nu_r = nu - nu_c, nu_c = [R^T v_c; 0] for an irrotational current v_c (NED), so
nu_r_dot = nu_dot - nu_c_dot with nu_c_dot = [-w x R^T v_c; 0] (v_c constant over a call), hence
M nu_dot = tau + tau_dist - C_RB(nu) nu - C_A(nu_r) nu_r - D(nu_r) nu_r - g + M_A nu_c_dot,  M = M_RB + M_A.

- C_RB(nu) nu from the Newton-Euler equations about CO (Fossen 2011 eqs. 3.19-3.20):
  [m (w x v + w x (w x r_g)); w x (I_o w) + m r_g x (w x v)].
- C_A(nu_r) nu_r (Fossen 2011 eq. 6.43, general symmetric M_A): with a = M_A nu_r = [a1; a2],
  [w x a1; v_r x a1 + w x a2]. Both are energy-neutral (nu' C nu = 0).
- D(nu_r) nu_r = D_l nu_r + D_q (|nu_r| .* nu_r).
- g(q) = -[f_g + f_b; r_g x f_g + r_b x f_b], f_g = R^T [0 0 W], f_b = -R^T [0 0 B] (Fossen 2011 eq. 4.6).
- Free surface (vehicle_sim.physics.surface, vehicles that set [surface] hull_height_m): with the submerged
fraction
  f(z) in [0, 1], B -> f B, D -> f D, M_A -> f M_A (so M = M_RB + f M_A, solved per evaluation when f < 1).
  f = 1 under water (z >= h/2), where every term is exactly the fully submerged one.
- Thrusters: lagged normalised command s_i, T_i s_i_dot = c_i - s_i, |s_i_dot| <= rate_i; force
  f_i = clip(curve_i(s_i, va_i), -max_reverse_i, max_forward_i), va_i = d_i . (v_r + w x r_i);
  tau = B f, B columns [d_i; r_i x d_i] (seed 000 eq. 7). s is integrated in the same RK4 as the body.

Inputs (commands c, current, tau_dist) are held constant over each `advance` call (zero-order hold).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from common.checks import all_finite as _cmd_finite
from common.checks import clip_unit as _cmd_clip
from common.checks import warm_up as _warm_cmd_kernels
from common.frames import euler_to_quat, quat_rot9, quat_to_rot, quat_unit4, unit_quat_to_euler
from vehicle_sim.physics.surface import solve6, submerged_fraction
from vehicles.model import VehicleModel

NX = 13
WORK_LEN = 54  # _deriv scratch: nu_r, rhs, M_A nu_r (18) and a 6x6 mass matrix (36)


# ---------------------------------------------------------------------------------------------------------
# Compiled core


@njit(cache=True, fastmath=False)
def _curve_force(kind, p0, p1, p2, s, va):
    """Force (N) of one thruster at lagged command s and advance speed va; formulas of thrust_curves.py."""
    if kind == 0:  # linear
        return p0 * s
    elif kind == 1:  # propeller, seed 000 eq. (8)
        n = s * p2
        return p0 * abs(n) * n - p1 * abs(n) * va
    elif kind == 2:  # T200 polynomial held flat beyond V*
        v = min(max(s, -p1), p1)
        v2 = v * v
        return p0 * v * (8.9 + v2 * (176.0 + v2 * (-404.1 + v2 * (389.9 - 140.3 * v2))))
    else:  # tanh, seed 003 eq. (9)
        return p0 * math.tanh(p1 * s)


# Packed parameters (few arguments keep the numba call overhead low; the Python call advances many steps):
# mats (5, 6, 6): M^-1, M_A, D_l, D_q, M_RB; _deriv takes it flat (180), matrix g's (k, j) at M_* + 6 k + j.
# bp (BP_LEN): mass, W, B, r_g (3), r_b (3), I_o (9, row-major), v_c NED (3), tau_dist (6), hull height (m,
# 0 = no surface model), the two diagonal flags.
# tp (n, 21): r_i (3), d_i (3), curve kind, curve p0..p3, max_forward, max_reverse, T, rate, B column (6).
# BP_DIAG_CA: 1.0 where M_A, D_l and D_q are all diagonal, else 0.0; BP_DIAG_MI: the same of M^-1
# (diagonal_flags, set when the parameters load).
BP_MASS, BP_W, BP_B, BP_RG, BP_RB, BP_IO, BP_VC, BP_TAUD, BP_HULL = 0, 1, 2, 3, 6, 9, 18, 21, 27
BP_DIAG_CA, BP_DIAG_MI, BP_LEN = 28, 29, 30
M_MINV, M_MA, M_DL, M_DQ, M_RB = 0, 36, 72, 108, 144
TP_POS, TP_DIR, TP_KIND, TP_PAR, TP_FMAX, TP_FREV, TP_TAU, TP_RATE, TP_B, TP_LEN = (
    0,
    3,
    6,
    7,
    11,
    12,
    13,
    14,
    15,
    21,
)


@njit(cache=True, fastmath=False)
def _rigid_kinematics(y, dy):
    """Kinematics of the 13-state y = [p (3, NED m), q (4, scalar-first body FRD -> NED), v (3, body m/s),
    w (3, body rad/s)]: writes dy[0:3] = R v (NED m/s) and dy[3:7] = q_dot = 1/2 q (x) [0, w]; returns R
    (body FRD -> NED) as its nine elements, row by row."""
    qw, qx, qy, qz = y[3], y[4], y[5], y[6]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_rot9(qw, qx, qy, qz)
    u, v, w = y[7], y[8], y[9]
    p, q, r = y[10], y[11], y[12]
    dy[0] = r00 * u + r01 * v + r02 * w
    dy[1] = r10 * u + r11 * v + r12 * w
    dy[2] = r20 * u + r21 * v + r22 * w
    dy[3] = -0.5 * (qx * p + qy * q + qz * r)
    dy[4] = 0.5 * (qw * p + qy * r - qz * q)
    dy[5] = 0.5 * (qw * q - qx * r + qz * p)
    dy[6] = 0.5 * (qw * r + qx * q - qy * p)
    return r00, r01, r02, r10, r11, r12, r20, r21, r22


@njit(cache=True, fastmath=False)
def _ca_d_row(mats, k, n0, n1, n2, n3, n4, n5):
    """Row k of M_A nu_r and of D_l nu_r + D_q (|nu_r| .* nu_r), nu_r = (n0..n5): each a sum from +0.0 over
    j = 0..5 in order (the general, dense form)."""
    s1 = 0.0
    s2 = 0.0
    nu = (n0, n1, n2, n3, n4, n5)
    for j in range(6):
        nj = nu[j]
        s1 += mats[M_MA + k * 6 + j] * nj
        s2 += (mats[M_DL + k * 6 + j] + mats[M_DQ + k * 6 + j] * abs(nj)) * nj
    return s1, s2


@njit(cache=True, fastmath=False)
def _minv_row(mats, k, r0, r1, r2, r3, r4, r5):
    """Row k of M^-1 rhs, rhs = (r0..r5): a sum from +0.0 over j = 0..5 in order (the general, dense form)."""
    s = 0.0
    rhs = (r0, r1, r2, r3, r4, r5)
    for j in range(6):
        s += mats[M_MINV + k * 6 + j] * rhs[j]
    return s


@njit(cache=True, fastmath=False)
def _deriv(y, c, mats, bp, tp, dy, fout, work):
    """dy = f(y). y = [p(3), q(4), v(3), w(3), s(n)] (nu_dot is dy[7:13]). Also fills fout (thruster forces,
    N). mats, tp: the packed matrices and thruster table flat (180 and n * TP_LEN: fewer words per call than
    3-D and 2-D arrays, this being called 4 times a substep); work: scratch of WORK_LEN floats (the
    free-surface solve's).

    The wrench sum rhs (t0..t5), nu_r and M_A nu_r (a0..a5) are locals (registers, not scratch memory the
    compiler must reload after every store). Where the plant's parameters say a group is diagonal (BP_DIAG_CA:
    M_A, D_l and D_q; BP_DIAG_MI: M^-1), its rows are their one diagonal term added to +0.0: the dense row's
    other terms have coefficient 0.0, so for finite nu_r / rhs they are +-0.0, and a sum from +0.0 is never
    -0.0, so adding them changes no bit (for a non-finite one the dense sum is NaN where this is not; the
    state after such a step is non-finite either way: tests/vehicle_sim/physics/test_dynamics_kernel.py)."""
    # long: the compiled right-hand side of the RK4 loop, kept whole for speed (one numba function)
    # rotation body -> NED and kinematics
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rigid_kinematics(y, dy)
    frac = submerged_fraction(y[2], bp[BP_HULL])  # 1.0 under water: every term below unchanged
    u, v, w = y[7], y[8], y[9]
    p, q, r = y[10], y[11], y[12]
    # current in body, relative velocity
    vn0, vn1, vn2 = bp[BP_VC], bp[BP_VC + 1], bp[BP_VC + 2]
    vcx = r00 * vn0 + r10 * vn1 + r20 * vn2
    vcy = r01 * vn0 + r11 * vn1 + r21 * vn2
    vcz = r02 * vn0 + r12 * vn1 + r22 * vn2
    ur, vr, wr = u - vcx, v - vcy, w - vcz
    t0, t1, t2 = bp[BP_TAUD], bp[BP_TAUD + 1], bp[BP_TAUD + 2]
    t3, t4, t5 = bp[BP_TAUD + 3], bp[BP_TAUD + 4], bp[BP_TAUD + 5]
    # thrusters
    nthr = y.shape[0] - NX
    for i in range(nthr):
        o = i * TP_LEN  # thruster i's row of tp
        px, py, pz = tp[o], tp[o + 1], tp[o + 2]
        # velocity of the thruster through the water: v_r + w x r_i
        lx = ur + (q * pz - r * py)
        ly = vr + (r * px - p * pz)
        lz = wr + (p * py - q * px)
        va = tp[o + 3] * lx + tp[o + 4] * ly + tp[o + 5] * lz
        si = y[NX + i]
        f = _curve_force(int(tp[o + TP_KIND]), tp[o + TP_PAR], tp[o + TP_PAR + 1], tp[o + TP_PAR + 2], si, va)
        if f > tp[o + TP_FMAX]:
            f = tp[o + TP_FMAX]
        elif f < -tp[o + TP_FREV]:
            f = -tp[o + TP_FREV]
        fout[i] = f
        t0 += tp[o + TP_B] * f
        t1 += tp[o + TP_B + 1] * f
        t2 += tp[o + TP_B + 2] * f
        t3 += tp[o + TP_B + 3] * f
        t4 += tp[o + TP_B + 4] * f
        t5 += tp[o + TP_B + 5] * f
        tau = tp[o + TP_TAU]
        if tau > 0.0:
            sd = (c[i] - si) / tau
            rate = tp[o + TP_RATE]
            if sd > rate:
                sd = rate
            elif sd < -rate:
                sd = -rate
            dy[NX + i] = sd
        else:
            dy[NX + i] = 0.0
    # C_RB(nu) nu (Newton-Euler about CO)
    mass = bp[BP_MASS]
    gx, gy, gz = bp[BP_RG], bp[BP_RG + 1], bp[BP_RG + 2]
    wvx = q * w - r * v
    wvy = r * u - p * w
    wvz = p * v - q * u
    wgx = q * gz - r * gy
    wgy = r * gx - p * gz
    wgz = p * gy - q * gx
    t0 -= mass * (wvx + (q * wgz - r * wgy))
    t1 -= mass * (wvy + (r * wgx - p * wgz))
    t2 -= mass * (wvz + (p * wgy - q * wgx))
    io = BP_IO
    iwx = bp[io] * p + bp[io + 1] * q + bp[io + 2] * r
    iwy = bp[io + 3] * p + bp[io + 4] * q + bp[io + 5] * r
    iwz = bp[io + 6] * p + bp[io + 7] * q + bp[io + 8] * r
    t3 -= (q * iwz - r * iwy) + mass * (gy * wvz - gz * wvy)
    t4 -= (r * iwx - p * iwz) + mass * (gz * wvx - gx * wvz)
    t5 -= (p * iwy - q * iwx) + mass * (gx * wvy - gy * wvx)
    # C_A(nu_r) nu_r, damping: a = f M_A nu_r, rhs -= f D(nu_r) nu_r
    if bp[BP_DIAG_CA] != 0.0:
        a0 = frac * (0.0 + mats[M_MA + 0] * ur)
        t0 -= frac * (0.0 + (mats[M_DL + 0] + mats[M_DQ + 0] * abs(ur)) * ur)
        a1 = frac * (0.0 + mats[M_MA + 7] * vr)
        t1 -= frac * (0.0 + (mats[M_DL + 7] + mats[M_DQ + 7] * abs(vr)) * vr)
        a2 = frac * (0.0 + mats[M_MA + 14] * wr)
        t2 -= frac * (0.0 + (mats[M_DL + 14] + mats[M_DQ + 14] * abs(wr)) * wr)
        a3 = frac * (0.0 + mats[M_MA + 21] * p)
        t3 -= frac * (0.0 + (mats[M_DL + 21] + mats[M_DQ + 21] * abs(p)) * p)
        a4 = frac * (0.0 + mats[M_MA + 28] * q)
        t4 -= frac * (0.0 + (mats[M_DL + 28] + mats[M_DQ + 28] * abs(q)) * q)
        a5 = frac * (0.0 + mats[M_MA + 35] * r)
        t5 -= frac * (0.0 + (mats[M_DL + 35] + mats[M_DQ + 35] * abs(r)) * r)
    else:
        s1, s2 = _ca_d_row(mats, 0, ur, vr, wr, p, q, r)
        a0 = frac * s1
        t0 -= frac * s2
        s1, s2 = _ca_d_row(mats, 1, ur, vr, wr, p, q, r)
        a1 = frac * s1
        t1 -= frac * s2
        s1, s2 = _ca_d_row(mats, 2, ur, vr, wr, p, q, r)
        a2 = frac * s1
        t2 -= frac * s2
        s1, s2 = _ca_d_row(mats, 3, ur, vr, wr, p, q, r)
        a3 = frac * s1
        t3 -= frac * s2
        s1, s2 = _ca_d_row(mats, 4, ur, vr, wr, p, q, r)
        a4 = frac * s1
        t4 -= frac * s2
        s1, s2 = _ca_d_row(mats, 5, ur, vr, wr, p, q, r)
        a5 = frac * s1
        t5 -= frac * s2
    t0 -= q * a2 - r * a1
    t1 -= r * a0 - p * a2
    t2 -= p * a1 - q * a0
    t3 -= (vr * a2 - wr * a1) + (q * a5 - r * a4)
    t4 -= (wr * a0 - ur * a2) + (r * a3 - p * a5)
    t5 -= (ur * a1 - vr * a0) + (p * a4 - q * a3)
    # M_A nu_c_dot, nu_c_dot = [-w x v_cb; 0] (dense: its zero terms' signs reach the free-surface solve)
    ncx = -(q * vcz - r * vcy)
    ncy = -(r * vcx - p * vcz)
    ncz = -(p * vcy - q * vcx)
    t0 += frac * (mats[M_MA + 0] * ncx + mats[M_MA + 1] * ncy + mats[M_MA + 2] * ncz)
    t1 += frac * (mats[M_MA + 6] * ncx + mats[M_MA + 7] * ncy + mats[M_MA + 8] * ncz)
    t2 += frac * (mats[M_MA + 12] * ncx + mats[M_MA + 13] * ncy + mats[M_MA + 14] * ncz)
    t3 += frac * (mats[M_MA + 18] * ncx + mats[M_MA + 19] * ncy + mats[M_MA + 20] * ncz)
    t4 += frac * (mats[M_MA + 24] * ncx + mats[M_MA + 25] * ncy + mats[M_MA + 26] * ncz)
    t5 += frac * (mats[M_MA + 30] * ncx + mats[M_MA + 31] * ncy + mats[M_MA + 32] * ncz)
    # restoring: k = R^T e3 (down axis in body)
    kx, ky, kz = r20, r21, r22
    wgt = bp[BP_W]
    buoy = bp[BP_B] * frac
    bx, by, bz = bp[BP_RB], bp[BP_RB + 1], bp[BP_RB + 2]
    fz = wgt - buoy  # net downward force (N)
    t0 += fz * kx
    t1 += fz * ky
    t2 += fz * kz
    # moments r_g x (W k) - r_b x (B k)
    t3 += wgt * (gy * kz - gz * ky) - buoy * (by * kz - bz * ky)
    t4 += wgt * (gz * kx - gx * kz) - buoy * (bz * kx - bx * kz)
    t5 += wgt * (gx * ky - gy * kx) - buoy * (bx * ky - by * kx)
    if frac == 1.0:
        if bp[BP_DIAG_MI] != 0.0:
            dy[7 + 0] = 0.0 + mats[M_MINV + 0] * t0
            dy[7 + 1] = 0.0 + mats[M_MINV + 7] * t1
            dy[7 + 2] = 0.0 + mats[M_MINV + 14] * t2
            dy[7 + 3] = 0.0 + mats[M_MINV + 21] * t3
            dy[7 + 4] = 0.0 + mats[M_MINV + 28] * t4
            dy[7 + 5] = 0.0 + mats[M_MINV + 35] * t5
        else:
            dy[7 + 0] = _minv_row(mats, 0, t0, t1, t2, t3, t4, t5)
            dy[7 + 1] = _minv_row(mats, 1, t0, t1, t2, t3, t4, t5)
            dy[7 + 2] = _minv_row(mats, 2, t0, t1, t2, t3, t4, t5)
            dy[7 + 3] = _minv_row(mats, 3, t0, t1, t2, t3, t4, t5)
            dy[7 + 4] = _minv_row(mats, 4, t0, t1, t2, t3, t4, t5)
            dy[7 + 5] = _minv_row(mats, 5, t0, t1, t2, t3, t4, t5)
    else:  # M = M_RB + f M_A changes with the depth: solve M nu_dot = rhs
        rhs = work[6:12]
        rhs[0], rhs[1], rhs[2], rhs[3], rhs[4], rhs[5] = t0, t1, t2, t3, t4, t5
        mm = work[18:54].reshape((6, 6))
        for k in range(6):
            for j in range(6):
                mm[k, j] = mats[M_RB + k * 6 + j] + frac * mats[M_MA + k * 6 + j]
        solve6(mm, rhs, dy[7:13])  # x is written in back substitution only: dy[7:13] may take it


@njit(cache=True, fastmath=False)
def state_finite(y, nx) -> bool:
    """The first ``nx`` entries of y (the 13-state) all finite and its quaternion y[3:7] not zero: the
    answer of np.isfinite(y[:nx]).all() and y[3:7] @ y[3:7] > 0 in one call (0.2 us instead of 5 per tick)."""
    for i in range(nx):
        if not math.isfinite(y[i]):
            return False
    return y[3] * y[3] + y[4] * y[4] + y[5] * y[5] + y[6] * y[6] > 0.0


@njit(cache=True, fastmath=False)
def rk4_steps(y, c, nsteps, dt, mats, bp, tp, fout, acc, scr, work):
    """nsteps RK4 steps of dt s of y in place, commands c held; then fout and acc (nu_dot) are those of the
    last derivative evaluation (unchanged when nsteps is 0). mats (5, 6, 6), bp, tp (n, TP_LEN): the packed
    parameters above; the rows of scr (5, >= n) hold the stages k1..k4 and the trial state, work (>=
    WORK_LEN) is the _deriv scratch (both only scratch: their contents before and after do not matter)."""
    n = y.shape[0]
    nthr = n - NX
    k1, k2, k3, k4, yt = scr[0], scr[1], scr[2], scr[3], scr[4]
    tp2 = tp
    mats = mats.reshape(180)  # flat views for _deriv (module comment at BP_LEN)
    tp = tp2.reshape(nthr * TP_LEN)
    for _ in range(nsteps):
        for i in range(nthr):  # thrusters without lag: rate-limited jump towards the command
            if tp2[i, TP_TAU] <= 0.0:
                d = c[i] - y[NX + i]
                lim = tp2[i, TP_RATE] * dt
                if d > lim:
                    d = lim
                elif d < -lim:
                    d = -lim
                y[NX + i] += d
        _deriv(y, c, mats, bp, tp, k1, fout, work)
        for j in range(n):
            yt[j] = y[j] + 0.5 * dt * k1[j]
        _deriv(yt, c, mats, bp, tp, k2, fout, work)
        for j in range(n):
            yt[j] = y[j] + 0.5 * dt * k2[j]
        _deriv(yt, c, mats, bp, tp, k3, fout, work)
        for j in range(n):
            yt[j] = y[j] + dt * k3[j]
        _deriv(yt, c, mats, bp, tp, k4, fout, work)
        for j in range(n):
            y[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        y[3], y[4], y[5], y[6] = quat_unit4(y[3], y[4], y[5], y[6])
        for i in range(nthr):
            if y[NX + i] > 1.0:
                y[NX + i] = 1.0
            elif y[NX + i] < -1.0:
                y[NX + i] = -1.0
        for k in range(6):
            acc[k] = k4[7 + k]  # nu_dot of the last evaluation (_deriv writes it into dy)


# inline="always" (here and on truth_vector): numba pastes the function into its compiled callers (the same
# operations, so the same numbers) instead of a call that passes 11 arrays (~0.1 us). Not on _deriv: its 8
# pasted copies would cost ~13 s more of compilation on a cold cache for ~0.3 us a tick.
@njit(cache=True, fastmath=False, inline="always")
def _specific_force(y, c, mats, bp, tp, dy, fout, acc, work, g, out):
    """out = accelerometer truth at the CO (body FRD, m/s^2): nu_dot[:3] + w x v - R^T [0, 0, g].

    One compiled call (derivative, cross product and gravity in body) instead of several numpy ones; also
    fills fout and acc (nu_dot) as rk4_steps does."""
    _deriv(y, c, mats.reshape(180), bp, tp.reshape(tp.shape[0] * TP_LEN), dy, fout, work)
    for k in range(6):
        acc[k] = dy[7 + k]
    u, v, w = y[7], y[8], y[9]
    p, q, r = y[10], y[11], y[12]
    qw, qx, qy, qz = quat_unit4(y[3], y[4], y[5], y[6])
    # third row of R (body -> NED): R^T [0, 0, g] = g * R[2, :]
    r20, r21, r22 = quat_rot9(qw, qx, qy, qz)[6:9]
    out[0] = dy[7] + (q * w - r * v) - g * r20
    out[1] = dy[8] + (r * u - p * w) - g * r21
    out[2] = dy[9] + (p * v - q * u) - g * r22


@njit(cache=True, fastmath=False, inline="always")
def truth_vector(y, c, mats, bp, tp, dy, fout, acc, work, g, out):
    """out[:13] = the state [p, q, nu] (a copy of y[:13]), out[13:16] = _specific_force (the same call, so the
    same numbers): what the simulator's truth needs per tick, in one compiled call instead of two."""
    for j in range(NX):
        out[j] = y[j]
    _specific_force(y, c, mats, bp, tp, dy, fout, acc, work, g, out[NX : NX + 3])


# Packed for run_truth and run_steps (one array argument each instead of six, the numba call costs ~60 ns
# per array): prm = [mats (5 x 6 x 6), bp (BP_LEN), g, tp (n x TP_LEN)], out = [fout (n), acc (6), tv (NX +
# 3), scratch (5 x (NX + n) + WORK_LEN)]; Plant's _mats, _bp, _tp, _fout, _acc, _tv are views of them.
PRM_MATS, PRM_BP, PRM_G, PRM_TP = 0, 180, 180 + BP_LEN, 181 + BP_LEN


@njit(cache=True, fastmath=False)
def _packed(prm, out, nthr):
    """The views of the packed arrays above for nthr thrusters: mats, bp, tp, fout, acc, tv, scr, work."""
    n = NX + nthr
    mats = prm[PRM_MATS:PRM_BP].reshape((5, 6, 6))
    bp = prm[PRM_BP:PRM_G]
    tp = prm[PRM_TP : PRM_TP + nthr * TP_LEN].reshape((nthr, TP_LEN))
    k = nthr + 9 + NX
    scr = out[k : k + 5 * n].reshape((5, n))  # C-contiguous (a 2-D slice would not be: slower loops)
    work = out[k + 5 * n : k + 5 * n + WORK_LEN]
    return mats, bp, tp, out[0:nthr], out[nthr : nthr + 6], out[nthr + 6 : nthr + 6 + NX + 3], scr, work


@njit(cache=True, fastmath=False)
def run_steps(y, c, nsteps, dt, prm, out):
    """rk4_steps on the packed arrays above (its scratch in out): Plant.advance without the kept truth."""
    mats, bp, tp, fout, acc, _, scr, work = _packed(prm, out, y.shape[0] - NX)
    rk4_steps(y, c, nsteps, dt, mats, bp, tp, fout, acc, scr, work)


@njit(cache=True, fastmath=False)
def run_truth(y, c, nsteps, dt, prm, out):
    """run_steps, then tv = truth_vector of the new state: the advance and the next tick's truth in one
    compiled call. prm, out: the packed arrays above (scratch: 5 x n for the RK4 stages and trial state, the
    first of them dy of the truth after the steps, then the _deriv work)."""
    mats, bp, tp, fout, acc, tv, scr, work = _packed(prm, out, y.shape[0] - NX)
    rk4_steps(y, c, nsteps, dt, mats, bp, tp, fout, acc, scr, work)
    truth_vector(y, c, mats, bp, tp, scr[0], fout, acc, work, prm[PRM_G], tv)


# ---------------------------------------------------------------------------------------------------------
# Plant


def diagonal_flags(mats: np.ndarray) -> tuple[float, float]:
    """The nonzero pattern _deriv uses, of the packed (5, 6, 6) matrices [M^-1, M_A, D_l, D_q, M_RB]: (1.0 if
    M_A, D_l and D_q have no nonzero entry off the diagonal else 0.0, the same of M^-1). A -0.0 counts as
    zero (its terms are +-0.0 as well)."""
    off = ~np.eye(6, dtype=bool)
    return float(not np.any(mats[1:4][:, off] != 0.0)), float(not np.any(mats[0][off] != 0.0))


def finite_vector(a, n: int, what: str) -> np.ndarray:
    """A fresh float copy of `a` flattened to n values; ValueError naming `what` if the length is wrong or a
    value is NaN/inf."""
    arr = np.asarray(a, dtype=float).reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f"{what} must have {n} values, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite, got {arr}")
    return arr.copy()


class RigidBodyPlant:
    """State and output methods shared by the plants with the 13-state rigid body (Plant, MulticopterPlant).

    A subclass keeps y = [p_n (3, NED m), q (4, scalar-first body FRD -> NED), nu (6, body FRD: u v w m/s,
    p q r rad/s), actuator states...] in `_y`, the held commands in `_c`, time t = `_t0` + `_steps` * `dt`
    (s), and defines `_eval()` -> dy/dt at the current state and inputs.
    """

    _y: np.ndarray
    _c: np.ndarray
    _t0: float
    _steps: int
    dt: float
    #: a request of the simulator: compute the truth of the new state within advance() where the plant can
    #: (Plant: one compiled call for both); truth_vector() then hands that out
    keep_truth: bool = False

    def _eval(self) -> np.ndarray:  # pragma: no cover - every subclass defines it
        raise NotImplementedError

    # -- state ------------------------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self._t0 + self._steps * self.dt

    @property
    def x(self) -> np.ndarray:
        return self._y[:NX].copy()

    def state_ok(self) -> bool:
        """The 13-state is finite and its quaternion not zero (the simulator checks it every tick)."""
        return state_finite(self._y, NX)

    def set_state(self, x: np.ndarray) -> None:
        """Set the 13-state directly (q is renormalised)."""
        x = finite_vector(x, NX, "x")
        nq = np.linalg.norm(x[3:7])
        if nq < 1e-9:
            raise ValueError("x: quaternion must be non-zero")
        self._y[:NX] = x
        self._y[3:7] /= nq
        self._tv_ok = False  # Plant's cached truth (Plant.truth_vector) is of the old state

    def thruster_commands(self) -> np.ndarray:
        return self._c.copy()

    # -- outputs ----------------------------------------------------------------------------------------
    def eta(self) -> np.ndarray:
        """[x, y, z (NED m), phi, theta, psi (rad, ZYX)]."""
        return np.concatenate([self._y[0:3], unit_quat_to_euler(self._y[3:7])])

    def nu(self) -> np.ndarray:
        """[u, v, w (m/s), p, q, r (rad/s)], body FRD."""
        return self._y[7:13].copy()

    def quaternion(self) -> np.ndarray:
        return self._y[3:7].copy()

    def rotation(self) -> np.ndarray:
        """Body FRD -> NED rotation matrix of the state's quaternion, normalised (numpy's norm) first."""
        q = self._y[3:7]
        return quat_to_rot(q / np.linalg.norm(q))

    def nu_dot(self) -> np.ndarray:
        """d nu / dt (body components, 6) at the current state and inputs."""
        return self._eval()[7:13].copy()

    def specific_force_body(self) -> np.ndarray:  # pragma: no cover - every subclass defines it
        raise NotImplementedError

    def truth_vector(self) -> np.ndarray:
        """A fresh 16-vector: the state x (13: p NED m, q, nu body FRD) and specific_force_body() (3, m/s^2):
        the simulator's truth per tick."""
        return np.concatenate((self._y[:NX], self.specific_force_body()))


class Plant(RigidBodyPlant):
    """Simulated vehicle: state, inputs and the compiled integrator.

    State x (13) = [p_n (3, NED m), q (4, scalar-first body FRD -> NED), nu (6, body FRD: u v w m/s, p q r
    rad/s)]; plus the lagged normalised thruster commands (thruster_states()). Time t in s.
    """

    def __init__(self, vehicle: VehicleModel, physics_rate_hz: float = 1000.0) -> None:
        if not (math.isfinite(physics_rate_hz) and physics_rate_hz > 0):
            raise ValueError(f"physics_rate_hz must be positive and finite, got {physics_rate_hz!r}")
        self.physics_rate_hz = float(physics_rate_hz)
        self.dt = 1.0 / self.physics_rate_hz
        self._steps = 0
        self._t0 = 0.0
        self._vehicle: VehicleModel
        # keep_truth: advance() also computes the truth vector of the new state (one compiled call for both;
        # the simulator core sets it, it reads truth_vector() every tick); valid until an input changes
        self.keep_truth = False
        self._tv_ok = False
        self._load_params(vehicle)
        self._c = np.zeros(self.n_thrusters)
        self._y = np.zeros(NX + self.n_thrusters)
        self.reset()
        _warm_cmd_kernels()
        # compile / load from the cache now, not in the first tick: the state check and both integrators (no
        # step, on copies: nothing changes)
        state_finite(self._y, NX)
        y, c, out = self._y.copy(), self._c.copy(), self._out.copy()
        run_steps(y, c, 0, self.dt, self._prm, out)
        run_truth(y, c, 0, self.dt, self._prm, out)
        # and _deriv alone (_eval: nu_dot, the truth log's accelerations)
        mats, bp, tp = self._mats_flat.copy(), self._bp.copy(), self._tp_flat.copy()
        _deriv(y, c, mats, bp, tp, np.zeros_like(y), self._fout.copy(), self._work.copy())

    # -- parameters -------------------------------------------------------------------------------------
    def _load_params(self, veh: VehicleModel) -> None:
        n = len(veh.thrusters)
        self._vehicle = veh
        self.n_thrusters = n
        prm = np.zeros(PRM_TP + n * TP_LEN)  # the packed parameters (run_truth); the arrays below are views
        mats = prm[PRM_MATS:PRM_BP].reshape(5, 6, 6)
        mats[0] = np.linalg.inv(veh.mass_matrix)
        mats[1] = veh.added_mass
        mats[2] = veh.damping_linear
        mats[3] = veh.damping_quadratic
        mats[4] = veh.m_rb
        self._mats = mats
        self._mats_flat = prm[PRM_MATS:PRM_BP]
        bp = prm[PRM_BP:PRM_G]
        bp[BP_MASS], bp[BP_W], bp[BP_B] = veh.mass_kg, veh.weight_n, veh.buoyancy_n
        bp[BP_RG : BP_RG + 3] = veh.r_g
        bp[BP_RB : BP_RB + 3] = veh.r_b
        bp[BP_IO : BP_IO + 9] = np.asarray(veh.inertia, dtype=float).reshape(9)
        bp[BP_HULL] = veh.hull_height_m
        bp[BP_DIAG_CA], bp[BP_DIAG_MI] = diagonal_flags(mats)
        if hasattr(self, "_bp"):
            bp[BP_VC : BP_TAUD + 6] = self._bp[BP_VC : BP_TAUD + 6]  # keep current and disturbance
        self._bp = bp
        tp = prm[PRM_TP:].reshape(n, TP_LEN)
        bmat = veh.b_matrix.reshape(6, n)
        for i, t in enumerate(veh.thrusters):
            kp = t.curve.kernel_params()
            tp[i, TP_POS : TP_POS + 3] = t.position
            tp[i, TP_DIR : TP_DIR + 3] = t.direction
            tp[i, TP_KIND] = kp[0]
            tp[i, TP_PAR : TP_PAR + 4] = kp[1:]
            tp[i, TP_FMAX] = t.max_forward_n
            tp[i, TP_FREV] = t.max_reverse_n
            tp[i, TP_TAU] = t.time_constant_s
            tp[i, TP_RATE] = min(t.rate_limit_per_s, 1e12)
            tp[i, TP_B : TP_B + 6] = bmat[:, i]
        self._tp = tp
        self._tp_flat = prm[PRM_TP:]
        self._bmat = np.ascontiguousarray(bmat)
        self._g = float(veh.g)
        prm[PRM_G] = self._g
        self._prm = prm
        # the packed outputs and scratch (run_truth): fout, acc, the truth vector, scratch
        out = np.zeros(n + 6 + NX + 3 + 5 * (NX + n) + WORK_LEN)
        self._fout = out[0:n]
        self._acc = out[n : n + 6]
        self._tv = out[n + 6 : n + 9 + NX]  # the truth vector run_truth wrote, while _tv_ok
        self._out = out
        self._work = np.zeros(WORK_LEN)
        self._tv_ok = False
        self._adv = (math.nan, 0)  # (duration_s, RK4 substeps) of the last advance(): checked once per value

    @property
    def vehicle(self) -> VehicleModel:
        return self._vehicle

    def set_vehicle(self, vehicle: VehicleModel) -> None:
        """Swap the vehicle description (events: mass/CG/buoyancy change), keeping state and time.
        Thruster states are kept when the thruster count is unchanged, else reset to 0."""
        n_old = self.n_thrusters
        self._load_params(vehicle)
        if self.n_thrusters != n_old:
            self._y = np.concatenate([self._y[:NX], np.zeros(self.n_thrusters)])
            self._c = np.zeros(self.n_thrusters)

    # -- state (t, x, set_state, thruster_commands: RigidBodyPlant) -------------------------------------
    def reset(self, eta0: np.ndarray | None = None, nu0: np.ndarray | None = None, t0: float = 0.0) -> None:
        """Set eta (6: x y z NED m, phi theta psi rad ZYX) and nu (6, body); thrusters at rest; t = t0."""
        eta = np.zeros(6) if eta0 is None else self._finite(eta0, 6, "eta0")
        nu = np.zeros(6) if nu0 is None else self._finite(nu0, 6, "nu0")
        y = np.zeros(NX + self.n_thrusters)
        y[0:3] = eta[:3]
        y[3:7] = euler_to_quat(*eta[3:])
        y[7:13] = nu
        self._y = y
        self._c = np.zeros(self.n_thrusters)
        self._steps = 0
        self._t0 = float(t0)
        self._tv_ok = False

    _finite = staticmethod(finite_vector)

    # -- inputs -----------------------------------------------------------------------------------------
    def set_thruster_commands(self, c: np.ndarray) -> None:
        """Normalised commands (n, in [-1, 1]; clipped). NaN/inf or a wrong length raise ValueError."""
        arr = np.array(c, dtype=float).reshape(-1)  # a fresh copy: clipped in place below
        if arr.shape != (self.n_thrusters,):
            raise ValueError(f"thruster commands must have {self.n_thrusters} values, got {arr.shape[0]}")
        if not _cmd_finite(arr):  # compiled np.isfinite(arr).all()
            raise ValueError(f"thruster commands must be finite, got {arr}")
        _cmd_clip(arr)  # compiled np.clip(arr, -1, 1, out=arr)
        self._c = arr
        self._tv_ok = False

    def set_environment(
        self, current_ned: np.ndarray | None = None, tau_dist_body: np.ndarray | None = None
    ) -> None:
        """Ocean current (NED, m/s) and body disturbance wrench (6, N / N m); None leaves a value as is."""
        vc = None if current_ned is None else self._finite(current_ned, 3, "current_ned")
        td = None if tau_dist_body is None else self._finite(tau_dist_body, 6, "tau_dist_body")
        if vc is not None:
            self._bp[BP_VC : BP_VC + 3] = vc
        if td is not None:
            self._bp[BP_TAUD : BP_TAUD + 6] = td
        self._tv_ok = False

    @property
    def current_ned(self) -> np.ndarray:
        return self._bp[BP_VC : BP_VC + 3].copy()

    @property
    def tau_dist_body(self) -> np.ndarray:
        return self._bp[BP_TAUD : BP_TAUD + 6].copy()

    # -- integration ------------------------------------------------------------------------------------
    def advance(self, duration_s: float) -> None:
        """Integrate round(duration_s * rate) RK4 substeps with inputs held (ZOH)."""
        last_s, n = self._adv
        if duration_s != last_s:  # the simulator passes the same tick every time: check and round it once
            if not (math.isfinite(duration_s) and duration_s >= 0):
                raise ValueError(f"duration_s must be finite and >= 0, got {duration_s!r}")
            n = round(duration_s * self.physics_rate_hz)
            self._adv = (duration_s, n)
        if n == 0:
            return
        if self.keep_truth:  # the same steps, then the truth of the new state (truth_vector hands it out)
            run_truth(self._y, self._c, n, self.dt, self._prm, self._out)
            self._tv_ok = True
        else:
            run_steps(self._y, self._c, n, self.dt, self._prm, self._out)
            self._tv_ok = False
        self._steps += n

    def kept_steps(self, duration_s: float) -> int:
        """For a caller that runs advance(duration_s) inside its own compiled call with run_truth on
        ``truth_arrays`` (vehicle_sim.fused_tick): the RK4 substeps of that advance while the kept truth is
        valid and advance(duration_s) ran before (its step count checked and known); 0 otherwise, also for
        an advance of no substep (which leaves the kept truth alone). The caller then says with
        ``count_steps`` how many it ran."""
        last_s, n = self._adv
        return n if self._tv_ok and last_s == duration_s and n > 0 else 0

    def held_steps(self, duration_s: float) -> int:
        """The RK4 substeps of advance(duration_s) when advance(duration_s) ran before (its step count
        checked and known), whether or not the kept truth is valid (an input set since: the steps then
        write the truth anew); 0 otherwise, also for an advance of no substep. For a caller that runs such
        an advance inside its own compiled call with run_truth on ``truth_arrays`` and then says
        ``ran_truth`` (hil.run.fused_inprocess: the control tick's advance at the head of the next block)."""
        last_s, n = self._adv
        return n if last_s == duration_s and n > 0 else 0

    def ran_truth(self, n: int) -> None:
        """``n`` > 0 RK4 substeps were run on the state outside advance() by run_truth on ``truth_arrays``
        with the inputs held now: the plant's clock moves on and the kept truth (of the new state) is valid,
        as after advance() with keep_truth."""
        self._steps += n
        self._tv_ok = True

    def truth_arrays(self) -> tuple:
        """(y, c, dt, prm, out, tv): run_truth's arguments but the step count, and the kept truth tv (a view
        of out that run_truth rewrites). The plant's own arrays, valid until the next reset, set_vehicle or
        set_thruster_commands."""
        return self._y, self._c, self.dt, self._prm, self._out, self._tv

    def clock(self) -> tuple[float, int]:
        """(t0 in s, RK4 substeps since): t = t0 + steps * dt, for a compiled caller that keeps the count
        (vehicle_sim.json_physics.frame) and computes t the same way, bit for bit."""
        return self._t0, self._steps

    def count_steps(self, n: int) -> None:
        """``n`` RK4 substeps were run on the state outside advance() by run_truth (truth_steps): the
        plant's clock moves on, the kept truth (of the new state) stays valid."""
        self._steps += n

    def _eval(self) -> np.ndarray:
        dy = np.zeros_like(self._y)
        _deriv(self._y, self._c, self._mats_flat, self._bp, self._tp_flat, dy, self._fout, self._work)
        self._acc[:] = dy[7:13]
        return dy

    # -- outputs (eta, nu, quaternion, rotation, nu_dot: RigidBodyPlant) --------------------------------
    def specific_force_body(self) -> np.ndarray:
        """Accelerometer at CO (FRD, m/s^2): a_CO - g, a_CO = v_dot + w x v; at rest [0, 0, -g]."""
        out = np.empty(3)
        dy = np.empty_like(self._y)
        _specific_force(
            self._y, self._c, self._mats, self._bp, self._tp, dy, self._fout, self._acc, self._work,
            float(self._vehicle.g), out,
        )  # fmt: skip
        return out

    def truth_vector(self) -> np.ndarray:
        """A fresh 16-vector: the state x (13: p NED m, q, nu body FRD) and specific_force_body() (3, m/s^2),
        in one compiled call (the simulator's truth per tick; with keep_truth the one the last advance()
        wrote, while no input changed since: the same numbers)."""
        if self._tv_ok:
            return self._tv.copy()
        out = np.empty(NX + 3)
        truth_vector(
            self._y, self._c, self._mats, self._bp, self._tp, np.empty_like(self._y), self._fout, self._acc,
            self._work, self._g, out,
        )  # fmt: skip
        return out

    def thruster_forces(self) -> np.ndarray:
        """Thruster forces (N) at the current state (after curve and limits). While the truth the last
        advance() wrote is valid (keep_truth, no input changed since), its derivative evaluation at this
        state and these inputs left exactly these forces in the packed outputs: they are handed out without
        evaluating again (the recorders ask every control step)."""
        if not self._tv_ok:
            self._eval()
        return self._fout.copy()

    def thruster_states(self) -> np.ndarray:
        """Lagged normalised commands (what the motors actually do), in [-1, 1]."""
        return self._y[NX:].copy()

    def tau_thrusters(self) -> np.ndarray:
        """B f (6, body) at the current state."""
        return self._bmat @ self.thruster_forces()

    def kinetic_energy(self) -> float:
        """1/2 nu' M nu (J), M = M_RB + M_A (relative to still water; exact invariant without forces)."""
        nu = self._y[7:13]
        return 0.5 * float(nu @ self._vehicle.mass_matrix @ nu)
