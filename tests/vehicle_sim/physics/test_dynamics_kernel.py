"""The compiled RK4 kernel of vehicle_sim.physics.dynamics against the dense formulation it replaces.

``dense_deriv`` / ``dense_rk4`` below are the right-hand side and RK4 loop as they were before the kernel
kept the wrench sum in locals, took its matrices flat and skipped the zero off-diagonal terms of diagonal
matrix groups: every 6x6 product a dense sum over j = 0..5, in plain Python (IEEE doubles like the compiled
code, which numba builds without fastmath, so without reordering or fused multiply-adds). They are the
oracle: the kernel must give the same float64 bits (compared as int64) for every bundled vehicle, for one
with off-diagonal M_A, D_l, D_q (so M^-1 too) and for the free-surface path (submerged fraction < 1, the 6x6
solve), over random states, commands, thruster states, current and disturbance, and on the edge cases
zero and -0.0. A non-finite input is not bit for bit (the dense sum's 0 * inf is NaN where a skipped term
is not): there both must end non-finite, which the simulator's state check turns into its reset.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.frames import quat_rot9, quat_unit4
from vehicle_sim.physics.dynamics import (
    BP_DIAG_CA,
    BP_DIAG_MI,
    NX,
    TP_LEN,
    Plant,
    diagonal_flags,
    run_truth,
    state_finite,
)
from vehicle_sim.physics.surface import solve6, submerged_fraction
from vehicles.files import available, kind_of, read
from vehicles.model import load_vehicle

_curve = Plant.__init__.__globals__["_curve_force"].py_func
_rot9, _unit4 = quat_rot9.py_func, quat_unit4.py_func
_frac, _solve6 = submerged_fraction.py_func, solve6.py_func

# bp offsets of the dense formulation (the same as the kernel's)
BP_MASS, BP_W, BP_B, BP_RG, BP_RB, BP_IO, BP_VC, BP_TAUD, BP_HULL = 0, 1, 2, 3, 6, 9, 18, 21, 27
TP_KIND, TP_PAR, TP_FMAX, TP_FREV, TP_TAU, TP_RATE, TP_B = 6, 7, 11, 12, 13, 14, 15


def dense_deriv(y, c, mats, bp, tp, dy, fout, acc):
    """The dense right-hand side (the oracle): dy = f(y), fout = thruster forces, acc = nu_dot."""
    # long: the oracle is the replaced kernel's body as it was, kept whole so it reads line by line against it
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rot9(y[3], y[4], y[5], y[6])
    u, v, w = y[7], y[8], y[9]
    p, q, r = y[10], y[11], y[12]
    qw, qx, qy, qz = y[3], y[4], y[5], y[6]
    dy[0] = r00 * u + r01 * v + r02 * w
    dy[1] = r10 * u + r11 * v + r12 * w
    dy[2] = r20 * u + r21 * v + r22 * w
    dy[3] = -0.5 * (qx * p + qy * q + qz * r)
    dy[4] = 0.5 * (qw * p + qy * r - qz * q)
    dy[5] = 0.5 * (qw * q - qx * r + qz * p)
    dy[6] = 0.5 * (qw * r + qx * q - qy * p)
    frac = _frac(y[2], bp[BP_HULL])
    vn0, vn1, vn2 = bp[BP_VC], bp[BP_VC + 1], bp[BP_VC + 2]
    vcx = r00 * vn0 + r10 * vn1 + r20 * vn2
    vcy = r01 * vn0 + r11 * vn1 + r21 * vn2
    vcz = r02 * vn0 + r12 * vn1 + r22 * vn2
    ur, vr, wr = u - vcx, v - vcy, w - vcz
    nur = [ur, vr, wr, p, q, r]
    rhs = [bp[BP_TAUD + k] for k in range(6)]
    a = [0.0] * 6
    for i in range(len(tp)):
        px, py, pz = tp[i][0], tp[i][1], tp[i][2]
        lx = ur + (q * pz - r * py)
        ly = vr + (r * px - p * pz)
        lz = wr + (p * py - q * px)
        va = tp[i][3] * lx + tp[i][4] * ly + tp[i][5] * lz
        si = y[NX + i]
        f = _curve(int(tp[i][TP_KIND]), tp[i][TP_PAR], tp[i][TP_PAR + 1], tp[i][TP_PAR + 2], si, va)
        if f > tp[i][TP_FMAX]:
            f = tp[i][TP_FMAX]
        elif f < -tp[i][TP_FREV]:
            f = -tp[i][TP_FREV]
        fout[i] = f
        for k in range(6):
            rhs[k] += tp[i][TP_B + k] * f
        tau = tp[i][TP_TAU]
        if tau > 0.0:
            sd = (c[i] - si) / tau
            rate = tp[i][TP_RATE]
            if sd > rate:
                sd = rate
            elif sd < -rate:
                sd = -rate
            dy[NX + i] = sd
        else:
            dy[NX + i] = 0.0
    mass = bp[BP_MASS]
    gx, gy, gz = bp[BP_RG], bp[BP_RG + 1], bp[BP_RG + 2]
    wvx = q * w - r * v
    wvy = r * u - p * w
    wvz = p * v - q * u
    wgx = q * gz - r * gy
    wgy = r * gx - p * gz
    wgz = p * gy - q * gx
    rhs[0] -= mass * (wvx + (q * wgz - r * wgy))
    rhs[1] -= mass * (wvy + (r * wgx - p * wgz))
    rhs[2] -= mass * (wvz + (p * wgy - q * wgx))
    io = BP_IO
    iwx = bp[io] * p + bp[io + 1] * q + bp[io + 2] * r
    iwy = bp[io + 3] * p + bp[io + 4] * q + bp[io + 5] * r
    iwz = bp[io + 6] * p + bp[io + 7] * q + bp[io + 8] * r
    rhs[3] -= (q * iwz - r * iwy) + mass * (gy * wvz - gz * wvy)
    rhs[4] -= (r * iwx - p * iwz) + mass * (gz * wvx - gx * wvz)
    rhs[5] -= (p * iwy - q * iwx) + mass * (gx * wvy - gy * wvx)
    for k in range(6):
        s1 = 0.0
        s2 = 0.0
        for j in range(6):
            nj = nur[j]
            s1 += mats[1][k][j] * nj
            s2 += (mats[2][k][j] + mats[3][k][j] * abs(nj)) * nj
        a[k] = frac * s1
        rhs[k] -= frac * s2
    rhs[0] -= q * a[2] - r * a[1]
    rhs[1] -= r * a[0] - p * a[2]
    rhs[2] -= p * a[1] - q * a[0]
    rhs[3] -= (vr * a[2] - wr * a[1]) + (q * a[5] - r * a[4])
    rhs[4] -= (wr * a[0] - ur * a[2]) + (r * a[3] - p * a[5])
    rhs[5] -= (ur * a[1] - vr * a[0]) + (p * a[4] - q * a[3])
    ncx = -(q * vcz - r * vcy)
    ncy = -(r * vcx - p * vcz)
    ncz = -(p * vcy - q * vcx)
    for k in range(6):
        rhs[k] += frac * (mats[1][k][0] * ncx + mats[1][k][1] * ncy + mats[1][k][2] * ncz)
    kx, ky, kz = r20, r21, r22
    wgt = bp[BP_W]
    buoy = bp[BP_B] * frac
    bx, by, bz = bp[BP_RB], bp[BP_RB + 1], bp[BP_RB + 2]
    fz = wgt - buoy
    rhs[0] += fz * kx
    rhs[1] += fz * ky
    rhs[2] += fz * kz
    rhs[3] += wgt * (gy * kz - gz * ky) - buoy * (by * kz - bz * ky)
    rhs[4] += wgt * (gz * kx - gx * kz) - buoy * (bz * kx - bx * kz)
    rhs[5] += wgt * (gx * ky - gy * kx) - buoy * (bx * ky - by * kx)
    if frac == 1.0:
        for k in range(6):
            s1 = 0.0
            for j in range(6):
                s1 += mats[0][k][j] * rhs[j]
            acc[k] = s1
            dy[7 + k] = s1
    else:
        mm = np.array([[mats[4][k][j] + frac * mats[1][k][j] for j in range(6)] for k in range(6)])
        x = np.zeros(6)
        _solve6(mm, np.array(rhs), x)
        for k in range(6):
            acc[k] = float(x[k])
            dy[7 + k] = acc[k]


def dense_rk4(y, c, nsteps, dt, mats, bp, tp, fout, acc):
    """The RK4 loop as it was (the oracle's), on Python lists; y is advanced in place."""
    n = len(y)
    nthr = n - NX
    k1, k2, k3, k4 = [0.0] * n, [0.0] * n, [0.0] * n, [0.0] * n
    yt = [0.0] * n
    for _ in range(nsteps):
        for i in range(nthr):
            if tp[i][TP_TAU] <= 0.0:
                d = c[i] - y[NX + i]
                lim = tp[i][TP_RATE] * dt
                if d > lim:
                    d = lim
                elif d < -lim:
                    d = -lim
                y[NX + i] += d
        dense_deriv(y, c, mats, bp, tp, k1, fout, acc)
        for j in range(n):
            yt[j] = y[j] + 0.5 * dt * k1[j]
        dense_deriv(yt, c, mats, bp, tp, k2, fout, acc)
        for j in range(n):
            yt[j] = y[j] + 0.5 * dt * k2[j]
        dense_deriv(yt, c, mats, bp, tp, k3, fout, acc)
        for j in range(n):
            yt[j] = y[j] + dt * k3[j]
        dense_deriv(yt, c, mats, bp, tp, k4, fout, acc)
        for j in range(n):
            y[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        y[3], y[4], y[5], y[6] = _unit4(y[3], y[4], y[5], y[6])
        for i in range(nthr):
            if y[NX + i] > 1.0:
                y[NX + i] = 1.0
            elif y[NX + i] < -1.0:
                y[NX + i] = -1.0


def dense_truth(y, c, mats, bp, tp, g):
    """The truth vector (state, specific force at CO) of the dense formulation, and its fout and acc."""
    n = len(y)
    dy, fout, acc = [0.0] * n, [0.0] * (n - NX), [0.0] * 6
    dense_deriv(y, c, mats, bp, tp, dy, fout, acc)
    u, v, w = y[7], y[8], y[9]
    p, q, r = y[10], y[11], y[12]
    r20, r21, r22 = _rot9(*_unit4(y[3], y[4], y[5], y[6]))[6:9]
    sf = [
        dy[7] + (q * w - r * v) - g * r20,
        dy[8] + (r * u - p * w) - g * r21,
        dy[9] + (p * v - q * u) - g * r22,
    ]
    return list(y[:NX]) + sf, fout, acc


def bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.int64)


def underwater_vehicles() -> list[str]:
    return [n for n in available() if kind_of(read(n)[1], n) == "underwater"]


def coupled(name: str):
    """A bundled vehicle with symmetric off-diagonal M_A, D_l and D_q terms (so M^-1 is full too)."""
    v = load_vehicle(name)
    rng = np.random.default_rng(7)
    off = rng.uniform(-0.3, 0.3, (3, 6, 6)) * (1.0 - np.eye(6))
    off = 0.5 * (off + off.transpose(0, 2, 1))
    ma = v.added_mass + off[0] * np.sqrt(np.outer(np.diag(v.added_mass), np.diag(v.added_mass)))
    dl = v.damping_linear + off[1] * np.sqrt(np.outer(np.diag(v.damping_linear), np.diag(v.damping_linear)))
    dq = v.damping_quadratic + off[2]
    return v.copy(added_mass=ma, damping_linear=dl, damping_quadratic=dq)


CASES = [(n, False) for n in underwater_vehicles()] + [("bluerov2-heavy", True), ("ac-rov", True)]


def _plant(name: str, off_diagonal: bool) -> Plant:
    return Plant(coupled(name) if off_diagonal else load_vehicle(name))


def _random_inputs(rng, plant: Plant, k: int):
    """State, commands, current and disturbance of case k: random, with zero and -0.0 edge cases among them;
    the depth spans the free-surface band where the vehicle has one."""
    n = plant.n_thrusters
    h = plant.vehicle.hull_height_m
    y = np.zeros(NX + n)
    y[0:3] = rng.normal(0.0, 3.0, 3)
    y[2] = rng.uniform(-h, 1.5 * h) if h > 0 and k % 2 == 0 else rng.uniform(0.5, 20.0)
    q = rng.normal(size=4)
    y[3:7] = q / np.linalg.norm(q)
    y[7:10] = rng.normal(0.0, 0.8, 3)
    y[10:13] = rng.normal(0.0, 0.6, 3)
    y[NX:] = rng.uniform(-1.0, 1.0, n)
    c = rng.uniform(-1.0, 1.0, n)
    vc = rng.normal(0.0, 0.4, 3)
    td = rng.normal(0.0, 5.0, 6)
    if k % 5 == 1:  # at rest, level, no current, no disturbance, thrusters idle: the zero edge
        y[7:] = 0.0
        y[3:7] = [1.0, 0.0, 0.0, 0.0]
        c[:] = 0.0
        vc[:] = 0.0
        td[:] = 0.0
    if k % 5 == 3:  # negative zeros where a term's sign of zero could show
        y[7:13] = -0.0
        td[::2] = -0.0
        vc[1] = -0.0
        c[::2] = -0.0
        y[NX::3] = -0.0
    return y, c, vc, td


@pytest.mark.parametrize("name,off_diagonal", CASES)
def test_kernel_steps_bit_for_bit_as_the_dense_formulation(name, off_diagonal):
    """run_truth (RK4 steps, then the truth, forces and nu_dot of the new state) against the dense oracle:
    every float64 bit of the state, the truth vector, fout and acc, over random inputs and the edge cases."""
    plant = _plant(name, off_diagonal)
    _, _, dt, prm, out, _ = plant.truth_arrays()
    n = plant.n_thrusters
    mats, bp, tp = plant._mats.tolist(), plant._bp.tolist(), plant._tp.tolist()
    rng = np.random.default_rng(hash(name) % 1000 + off_diagonal)
    surface = 0
    for k in range(25):
        y, c, vc, td = _random_inputs(rng, plant, k)
        plant.set_environment(vc, td)
        bp = plant._bp.tolist()
        nsteps = 1 + k % 3
        ya = y.copy()
        run_truth(ya, c, nsteps, dt, prm, out)
        yb = y.tolist()
        fb, ab = [0.0] * n, [0.0] * 6
        dense_rk4(yb, c.tolist(), nsteps, dt, mats, bp, tp, fb, ab)
        tvb, fb, ab = dense_truth(yb, c.tolist(), mats, bp, tp, plant.vehicle.g)
        assert np.array_equal(bits(ya), bits(yb)), (name, k)
        assert np.array_equal(bits(out[n + 6 : n + 9 + NX]), bits(tvb)), (name, k)
        assert np.array_equal(bits(out[0:n]), bits(fb)), (name, k)
        assert np.array_equal(bits(out[n : n + 6]), bits(ab)), (name, k)
        surface += submerged_fraction(y[2], plant.vehicle.hull_height_m) < 1.0
    assert (surface > 0) == (plant.vehicle.hull_height_m > 0)  # the free-surface solve was exercised


@pytest.mark.parametrize(
    "name,off_diagonal", [("bluerov2-heavy", False), ("auv-6dof", False), ("seed-uuv", True)]
)
def test_plant_outputs_bit_for_bit_as_the_dense_formulation(name, off_diagonal):
    """The Plant methods over the kernel (advance without kept truth, nu_dot, forces, specific force, the
    truth vector) give the dense formulation's bits."""
    plant = _plant(name, off_diagonal)
    mats, tp = plant._mats.tolist(), plant._tp.tolist()
    rng = np.random.default_rng(3)
    for k in range(10):
        y, c, vc, td = _random_inputs(rng, plant, k)
        plant.set_environment(vc, td)
        plant.set_thruster_commands(c)
        plant._y[:] = y
        bp = plant._bp.tolist()
        cl = plant.thruster_commands().tolist()
        tvb, fb, ab = dense_truth(y.tolist(), cl, mats, bp, tp, plant.vehicle.g)
        assert np.array_equal(bits(plant.truth_vector()), bits(tvb))
        assert np.array_equal(bits(plant.specific_force_body()), bits(tvb[NX:]))
        assert np.array_equal(bits(plant.nu_dot()), bits(ab))
        assert np.array_equal(bits(plant.thruster_forces()), bits(fb))
        plant.advance(0.004)  # 4 substeps, keep_truth off: run_steps
        yb = y.tolist()
        dense_rk4(yb, cl, 4, plant.dt, mats, bp, tp, [0.0] * plant.n_thrusters, [0.0] * 6)
        assert np.array_equal(bits(plant._y), bits(yb))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e300])
def test_non_finite_or_overflowing_state_ends_non_finite_as_the_dense_one(bad):
    """Where a value is NaN, inf or overflows, the dense sums give NaN in places the kernel does not: both
    step into a non-finite state, which the simulator's state check catches alike (no bit-for-bit claim);
    where the step stays finite (a far position, a thruster state the step clips) it is bit for bit."""
    for name, off in [("bluerov2-heavy", False), ("seed-uuv", False), ("bluerov2-heavy", True)]:
        plant = _plant(name, off)
        _, c, dt, prm, out, _ = plant.truth_arrays()
        mats, bp, tp = plant._mats.tolist(), plant._bp.tolist(), plant._tp.tolist()
        for idx in (2, 4, 7, 9, 11, NX):
            y = np.zeros(NX + plant.n_thrusters)
            y[3] = 1.0
            y[idx] = bad
            ya = y.copy()
            run_truth(ya, c, 2, dt, prm, out)
            yb = y.tolist()
            dense_rk4(yb, c.tolist(), 2, dt, mats, bp, tp, [0.0] * plant.n_thrusters, [0.0] * 6)
            finite = state_finite(ya, NX)
            assert finite == state_finite(np.array(yb), NX), (name, off, idx)
            if finite:  # nothing overflowed (a far position; an inf thruster state is clipped): bit for bit
                assert np.array_equal(bits(ya), bits(yb)), (name, off, idx)
            else:
                assert not (math.isfinite(bad) and idx == 2)


def test_diagonal_flags_are_the_matrices_nonzero_pattern():
    """The flags the kernel branches on: a group is diagonal when no off-diagonal entry is nonzero (-0.0
    counts as zero); the bundled BlueROV2 has both groups diagonal, seed-uuv's M^-1 is coupled by r_g, and a
    single off-diagonal term in any of M_A, D_l, D_q clears the first flag."""
    assert diagonal_flags(load_vehicle_mats("bluerov2-heavy")) == (1.0, 1.0)
    assert diagonal_flags(load_vehicle_mats("seed-uuv")) == (1.0, 0.0)
    for g in (1, 2, 3):
        m = load_vehicle_mats("bluerov2-heavy")
        m[g, 4, 1] = 1e-300
        assert diagonal_flags(m)[0] == 0.0
        m[g, 4, 1] = -0.0
        assert diagonal_flags(m) == (1.0, 1.0)
    m = load_vehicle_mats("bluerov2-heavy")
    m[0, 0, 5] = -2.0
    assert diagonal_flags(m) == (1.0, 0.0)
    p = Plant(load_vehicle("bluerov2-heavy"))
    assert (p._bp[BP_DIAG_CA], p._bp[BP_DIAG_MI]) == (1.0, 1.0)
    p.set_vehicle(coupled("bluerov2-heavy"))  # set_vehicle loads the new pattern
    assert (p._bp[BP_DIAG_CA], p._bp[BP_DIAG_MI]) == (0.0, 0.0)
    assert p._tp.shape[1] == TP_LEN


def load_vehicle_mats(name: str) -> np.ndarray:
    return Plant(load_vehicle(name))._mats.copy()
