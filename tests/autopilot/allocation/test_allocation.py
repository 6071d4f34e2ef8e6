"""ThrustAllocator: minimum-norm allocation (seed 000 eq. 7), direction-preserving saturation, ESC loss,
rank-deficient B, inverse thrust curves; the compiled allocation, the fused tau -> commands and the
exact interpolation against their numpy forms."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.optimize import linprog

from autopilot.allocation.thrusters import ThrustAllocator
from tests.bits import same_bits
from vehicles.model import load_vehicle
from vehicles.thrust_curves import LinearCurve


@pytest.fixture(scope="module")
def rov():
    return load_vehicle("bluerov2-heavy")


def depth_pitch_vehicle():
    """Two vertical thrusters fore and aft (seed 002's AC-ROV layout): acts on Z and M only."""
    b = np.zeros((6, 2))
    b[2, :] = 1.0  # Z
    b[4, :] = [-0.1, 0.1]  # M = r x d: x = +-0.1 m, d = +z -> M = -x
    th = [
        SimpleNamespace(curve=LinearCurve(k_n_per_v=0.1, v_max_v=10.0), max_forward_n=1.0, max_reverse_n=1.0)
        for _ in range(2)
    ]
    return SimpleNamespace(b_matrix=b, thrusters=th)


def test_unsaturated_matches_eq7_and_reproduces_tau(rov):
    a = ThrustAllocator(rov)
    b = rov.b_matrix
    rng = np.random.default_rng(1)
    for _ in range(20):
        tau = rng.normal(0, 1, 6) * [10, 10, 10, 1, 1, 1]
        f = a.allocate(tau)
        assert a.last_scale == 1.0
        np.testing.assert_allclose(b @ f, tau, atol=1e-9)
        np.testing.assert_allclose(f, b.T @ np.linalg.solve(b @ b.T, tau), atol=1e-9)


def test_saturation_keeps_direction_and_reports_scale(rov):
    a = ThrustAllocator(rov)
    tau = np.array([400.0, 50.0, -30.0, 0.0, 0.0, 20.0])
    f, s = a.allocate_with_scale(tau)
    assert 0 < s < 1
    fmax = np.array([t.max_forward_n for t in rov.thrusters])
    assert np.max(np.abs(f)) == pytest.approx(np.max(fmax), rel=1e-9)
    assert np.all(f <= fmax + 1e-9) and np.all(
        f >= -np.array([t.max_reverse_n for t in rov.thrusters]) - 1e-9
    )
    np.testing.assert_allclose(rov.b_matrix @ f, s * tau, atol=1e-9)


def test_lost_esc_reallocates_over_the_rest(rov):
    a = ThrustAllocator(rov)
    mask = np.ones(rov.b_matrix.shape[1], dtype=bool)
    mask[0] = False
    a.set_enabled(mask)
    tau = np.array([5.0, -3.0, 4.0, 0.2, -0.1, 0.5])
    f = a.allocate(tau)
    assert f[0] == 0.0
    assert a.commands(f)[0] == 0.0
    if a.rank == 6:
        np.testing.assert_allclose(rov.b_matrix @ f, tau, atol=1e-9)
    with pytest.raises(ValueError, match="mask"):
        a.set_enabled([True, False])


def test_rank_deficient_b_gives_least_squares():
    veh = depth_pitch_vehicle()
    a = ThrustAllocator(veh)
    assert a.rank == 2
    tau = np.array([3.0, 1.0, 0.5, 0.0, 0.02, 0.3])  # X, Y, N unreachable
    f = a.allocate(tau)
    got = veh.b_matrix @ f
    assert got[2] == pytest.approx(0.5)
    assert got[4] == pytest.approx(0.02)
    assert got[0] == 0.0 and got[5] == 0.0


def test_commands_invert_the_curves(rov):
    a = ThrustAllocator(rov)
    f = a.allocate(np.array([20.0, 0.0, 10.0, 0.0, 0.0, 1.0]))
    c = a.commands(f)
    assert np.all(np.abs(c) <= 1.0)
    back = np.array([float(th.curve.force(ci)) for th, ci in zip(rov.thrusters, c)])
    np.testing.assert_allclose(back, f, atol=1e-3)
    veh = depth_pitch_vehicle()
    a2 = ThrustAllocator(veh)
    np.testing.assert_allclose(a2.commands(np.array([0.5, -0.25])), [0.5, -0.25])


@pytest.mark.parametrize("bad", [[np.nan, 0, 0, 0, 0, 0], [np.inf, 0, 0, 0, 0, 0], [1, 2, 3]])
def test_bad_tau_is_a_clear_error_and_state_kept(rov, bad):
    a = ThrustAllocator(rov)
    a.allocate(np.ones(6))
    with pytest.raises(ValueError, match="tau"):
        a.allocate(bad)
    assert a.last_scale == 1.0
    with pytest.raises(ValueError, match="f"):
        a.commands(np.full(8, np.nan))


def test_tabulated_inverse_is_accurate():
    """The allocator's tabulated inverse against each curve's force(): force error < 0.01 N."""
    from vehicles.thrust_curves import PropellerCurve, T200Curve, TanhCurve

    for curve in (T200Curve(), PropellerCurve(k1=0.01, k2=0.001, n_max=50.0), TanhCurve(u_max=5.0)):
        veh = SimpleNamespace(
            b_matrix=np.eye(6)[:, :1],
            thrusters=[SimpleNamespace(curve=curve, max_forward_n=1e3, max_reverse_n=1e3)],
        )
        a = ThrustAllocator(veh)
        f_max = float(curve.force(1.0))
        f = np.linspace(-0.999 * f_max, 0.999 * f_max, 501)
        c = np.array([a.commands(np.array([fi]))[0] for fi in f])
        assert np.max(np.abs(np.asarray(curve.force(c)) - f)) < 0.01


def test_both_allocators_are_strategies_of_one_interface():
    from autopilot.allocation.base import Allocator
    from autopilot.allocation.quad_mixer import MixerAllocator
    from vehicles.multicopter import load_multicopter

    quad = load_multicopter("quad-x")
    mixer = MixerAllocator(quad)
    thrusters = ThrustAllocator(load_vehicle("bluerov2-heavy"))
    for alloc in (mixer, thrusters):
        assert all(callable(getattr(alloc, m)) for m in ("tau_to_commands", "set_enabled"))
        assert alloc.enabled.shape == (alloc.n,) and alloc.enabled.all()
    a: Allocator = mixer  # the core's view
    tau, axes = np.array([0.0, 0.0, -15.0, 0.2, -0.1, 0.05]), np.ones(6)
    c, s = a.tau_to_commands(tau, axes)
    f, s_ref = mixer.mixer.thrusts(tau)
    assert s == s_ref and np.array_equal(c, np.clip(mixer.commands(f), -1.0, 1.0))
    assert c is not a.tau_to_commands(tau, axes)[0] and ((c >= 0) & (c <= 1)).all()
    with pytest.raises(ValueError, match="rotors"):
        mixer.set_enabled([True, False, True, True])


@pytest.mark.parametrize("vehicle", ["bluerov2-heavy", "ac-rov", "auv-6dof"])
def test_compiled_allocation_equals_numpy_form(vehicle):
    from autopilot.allocation.thrusters import ThrustAllocator
    from vehicles.model import load_vehicle

    al = ThrustAllocator(load_vehicle(vehicle))
    rng = np.random.default_rng(5)
    saw_saturation = False
    for k in range(300):
        if k == 150 and al.n > 2:
            mask = np.ones(al.n, dtype=bool)
            mask[1] = False
            al.set_enabled(mask)
        tau = rng.normal(0, 60.0 if k % 3 else 5.0, 6)
        f, s = al.allocate_with_scale(tau)
        f_ref = al.pinv @ tau  # the numpy form of the allocator before allocation_kernels
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(f_ref > 0, al.f_max / f_ref, np.where(f_ref < 0, al.f_min / f_ref, np.inf))
        s_ref = max(float(min(1.0, np.min(ratio))), 0.0)
        assert s == pytest.approx(s_ref, rel=1e-13)
        np.testing.assert_allclose(f, f_ref * s_ref, rtol=1e-12, atol=1e-12)
        saw_saturation |= s < 1.0
        c = al.commands(f)
        c_ref = np.zeros(al.n)
        for i, (f_tab, c_tab) in enumerate(al._tables):
            if al.enabled[i] and f[i] != 0.0:
                c_ref[i] = np.interp(f[i], f_tab, c_tab)
        np.testing.assert_array_equal(c, np.clip(c_ref, -1.0, 1.0))
    assert saw_saturation


def test_fused_tau_to_commands_equals_the_two_steps(rov):
    from autopilot.allocation.thrusters import ThrustAllocator

    alloc = ThrustAllocator(rov)
    rng = np.random.default_rng(5)
    for k in range(300):
        tau = rng.normal(0, 10 ** (k % 4), 6)
        f, s = alloc.allocate_with_scale(tau)
        c_ref = alloc.commands(f)
        c, s2 = alloc.tau_to_commands(tau)
        assert s == s2 == alloc.last_scale
        np.testing.assert_array_equal(c, c_ref)
    mask = np.ones(alloc.n, dtype=bool)
    mask[2] = False
    alloc.set_enabled(mask)
    c, _ = alloc.tau_to_commands(np.array([10.0, 0, 5.0, 0, 0, 1.0]))
    assert c[2] == 0.0
    for bad, msg in ((np.array([math.nan, 0, 0, 0, 0, 0]), "tau is not finite"), (np.zeros(5), "6 elements")):
        with pytest.raises(ValueError, match=msg):
            alloc.tau_to_commands(bad)


VEHICLES = ["bluerov2-heavy", "ac-rov", "auv-6dof", "seed-uuv"]


def test_interp_increasing_is_numpys_interp_bit_for_bit():
    from numba import njit

    from autopilot.allocation.kernels import interp_increasing
    from autopilot.allocation.thrusters import ThrustAllocator
    from vehicles.model import load_vehicle

    @njit
    def numba_interp(x, xp, fp):
        return np.interp(x, xp, fp)

    rng = np.random.default_rng(0)
    for name in VEHICLES:
        a = ThrustAllocator(load_vehicle(name))
        for i in range(a.n):
            ln = int(a._lengths[i])
            xp, fp = a._f_tab[i, :ln].copy(), a._c_tab[i, :ln].copy()
            xs = np.concatenate(
                [
                    rng.uniform(1.1 * xp[0], 1.1 * xp[-1], 2000),
                    xp[::37],  # exactly on a sample
                    xp[:40] + 1e-12,
                    [xp[0], xp[-1], np.nan, np.inf, -np.inf, 0.0, -0.0],
                ]
            )
            for x in xs:
                got = interp_increasing(float(x), a._f_tab[i], a._c_tab[i], ln)
                assert same_bits(got, numba_interp(float(x), xp, fp)), (name, i, x)
                assert same_bits(got, np.interp(float(x), xp, fp)), (name, i, x)


@pytest.mark.parametrize("vehicle", ["bluerov2-heavy", "ac-rov"])
def test_masked_allocation_equals_the_two_steps_on_tau_times_axes(vehicle):
    from autopilot.allocation.thrusters import ThrustAllocator
    from vehicles.model import load_vehicle

    a = ThrustAllocator(load_vehicle(vehicle))
    rng = np.random.default_rng(1)
    for k in range(300):
        tau = rng.normal(0, [40, 40, 40, 5, 5, 5])
        axes = np.ones(6) if k % 3 else (rng.uniform(size=6) > 0.5).astype(float)
        c, s = a.tau_to_commands(tau, axes)
        f, s_ref = a.allocate_with_scale(tau * axes)
        assert s == s_ref and same_bits(c, a.commands(f))
        c2, s2 = a.tau_to_commands(tau * axes)  # the axes applied before: the same numbers
        assert s2 == s and same_bits(c2, c)
        assert a.last_scale == s
    c1, _ = a.tau_to_commands(np.ones(6))
    c2, _ = a.tau_to_commands(np.ones(6))
    assert c1 is not c2  # a fresh array each call


def test_allocation_still_refuses_bad_tau():
    from autopilot.allocation.thrusters import ThrustAllocator
    from vehicles.model import load_vehicle

    a = ThrustAllocator(load_vehicle("bluerov2-heavy"))
    with pytest.raises(ValueError, match="tau is not finite"):
        a.tau_to_commands(np.array([0, 0, np.nan, 0, 0, 0.0]))
    with pytest.raises(ValueError, match="tau is not finite"):  # inf on a dropped axis: inf * 0 is NaN
        a.tau_to_commands(np.array([np.inf, 0, 0, 0, 0, 0.0]), np.array([0.0, 1, 1, 1, 1, 1]))
    with pytest.raises(ValueError, match="6 elements"):
        a.tau_to_commands(np.zeros(5), np.ones(6))


@pytest.mark.parametrize(
    "tau",
    [
        [17.0, 0, 0, 0, 0, 0],  # bluerov2-square's cruise at 0.3 m/s, nose first
        [17.0, 0, -0.98, 0, 0, 0.4],  # ... with the W - B trim and the corners' mean yaw moment
        [9.25, 14.2, -0.98, 0, 0, 0],  # cruising 45 deg off the track (WP_YAW_MODE 4)
        [0, 0, 0, 0, 1.43, 0],  # the pitch moment of 17 N of horizontal thrust, 8.5 cm below the centre
        [0, 5.0, 0, 0.3, 0, 0],
    ],
)
def test_the_minimum_norm_forces_spend_the_least_summed_thrust(rov, tau):
    """Thrust used is sum |f| (hil.papers.ardusub_compare): on bluerov2-heavy the pseudo-inverse's forces for
    the demands of a mission spend no more than the L1-optimal allocation (a linear programme over the same B
    and limits): no thruster pair fights another beyond what the demand needs."""
    a = ThrustAllocator(rov)
    f = a.allocate(np.array(tau))
    n = a.n
    lp = linprog(np.ones(2 * n), A_eq=np.hstack([a.b, -a.b]), b_eq=tau, bounds=[(0, 30.6)] * (2 * n))
    assert lp.success
    np.testing.assert_allclose(a.b @ f, tau, atol=1e-9)
    assert np.abs(f).sum() <= lp.fun * (1 + 1e-6)
