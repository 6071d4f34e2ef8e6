"""The autopilot's fused compiled paths (issue 4, in-process speed) give exactly what the code they stand in
for gives, bit for bit, and still refuse bad input with the same one-line errors: the IMU check+step, the
pressure and nav-fix updates, the estimate with its finite check, the PID checks+law on packed parameters,
the allocation of tau * axes with the exact bisection for the inverse curves, the compiled leg reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

VEHICLES = ["bluerov2-heavy", "ac-rov", "auv-6dof", "seed-uuv"]


def _same(a, b) -> bool:
    """Equal bit for bit (NaN == NaN, and the sign of zeros too)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    same_values = a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
    return same_values and np.array_equal(np.signbit(a), np.signbit(b))


# --------------------------------------------------------------------------------------------- allocation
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
                assert _same(got, numba_interp(float(x), xp, fp)), (name, i, x)
                assert _same(got, np.interp(float(x), xp, fp)), (name, i, x)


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
        assert s == s_ref and _same(c, a.commands(f))
        c2, s2 = a.tau_to_commands(tau * axes)  # the axes applied before: the same numbers
        assert s2 == s and _same(c2, c)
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


# --------------------------------------------------------------------------------------------- guidance
def _python_leg(leg, t: float):
    """The leg profile of autopilot.guidance.mission's docstring in Python (what _Leg.evaluate computed
    before it was
    compiled): (eta_r, eta_r_dot, eta_r_ddot as float lists, done)."""
    from autopilot.guidance.mission import _wrap

    def ramp(tt):
        ta = leg.t_acc
        if ta <= 0:
            return 0.0, 0.0, 0.0
        x = min(max(tt / ta, 0.0), 1.0)
        v = leg.v
        return v * ta * (x**3 - 0.5 * x**4), v * (3 * x**2 - 2 * x**3), v / ta * (6 * x - 6 * x**2)

    def path(tm):
        if tm <= 0:
            return 0.0, 0.0, 0.0
        if tm >= leg.t_move:
            return leg.length, 0.0, 0.0
        if tm < leg.t_acc:
            return ramp(tm)
        if tm < leg.t_acc + leg.t_cruise:
            return 0.5 * leg.v * leg.t_acc + leg.v * (tm - leg.t_acc), leg.v, 0.0
        s, v, a = ramp(leg.t_move - tm)
        return leg.length - s, v, -a

    def yaw(ty):
        if leg.t_yaw <= 0 or ty >= leg.t_yaw:
            return _wrap(leg.yaw0 + leg.dyaw), 0.0, 0.0
        x = max(ty, 0.0) / leg.t_yaw
        d, tt = leg.dyaw, leg.t_yaw
        return (
            _wrap(leg.yaw0 + d * (10 * x**3 - 15 * x**4 + 6 * x**5)),
            d / tt * (30 * x**2 - 60 * x**3 + 30 * x**4),
            d / tt**2 * (60 * x - 180 * x**2 + 120 * x**3),
        )

    tl = t - leg.t0
    psi, r, rd = yaw(tl)
    s, sd, sdd = path(tl - leg.t_yaw)
    p, u = leg.p0.tolist(), leg.u.tolist()
    return (
        [p[i] + s * u[i] for i in range(3)] + [0.0, 0.0, psi],
        [sd * u[i] for i in range(3)] + [0.0, 0.0, r],
        [sdd * u[i] for i in range(3)] + [0.0, 0.0, rd],
        tl >= leg.duration,
    )


def test_compiled_leg_reference_equals_the_python_profile_bit_for_bit():
    from autopilot.guidance.mission import _Leg

    rng = np.random.default_rng(7)
    for k in range(150):
        p0 = rng.normal(0, 5, 3)
        p1 = p0 + (rng.normal(0, 3, 3) if k % 5 else np.zeros(3))  # some zero-length legs (turn only)
        leg = _Leg(
            rng.uniform(0, 100), p0, p1, rng.uniform(-4, 4), rng.uniform(-4, 4), rng.uniform(0.05, 1.5),
            rng.uniform(0.01, 0.2), rng.uniform(0.05, 0.5),
        )  # fmt: skip
        special = [leg.t0, leg.t0 + leg.t_yaw, leg.t0 + leg.duration, leg.t0 + leg.t_yaw + leg.t_acc]
        for t in np.concatenate([leg.t0 + rng.uniform(-1, leg.duration + 2, 200), special]):
            (a, da), (*b, db) = leg.evaluate(float(t)), _python_leg(leg, float(t))
            assert da == db
            for x, y in zip((a.eta_r, a.eta_r_dot, a.eta_r_ddot), b):
                assert _same(x, np.array(y)), (k, t)


# --------------------------------------------------------------------------------------------- estimator
def _imu_stream(n: int, seed: int = 4):
    rng = np.random.default_rng(seed)
    for k in range(n):
        acc = np.array([0.0, 0.0, -9.80665]) + rng.normal(0, 0.3, 3)
        gyr = rng.normal(0, 0.05, 3)
        mag = np.array([0.2, 0.02, 0.45]) + rng.normal(0, 0.01, 3) if k % 5 == 0 else None
        yield 0.004 * (k + 1), acc, gyr, mag


def _state(est):
    return [est.q, est.gyro_bias, est.omega, est.x, est.P]


def test_update_imu_fast_path_equals_the_general_path():
    """Arrays (the fused compiled call) and lists (the general path, fresh copies) give the same state."""
    from autopilot.estimation.navigation import NavigationEstimator

    fast, slow = NavigationEstimator(k_mag=0.3), NavigationEstimator(k_mag=0.3)
    for t, acc, gyr, mag in _imu_stream(600):
        fast.update_imu(t, acc, gyr, mag)
        slow.update_imu(t, list(acc), list(gyr), None if mag is None else list(mag))
        if t > 0.2 and t < 0.21:  # a fix and a depth in between, on both
            for e in (fast, slow):
                e.update_navfix(t, np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.0, 0.0]))
                e.update_pressure(t, 101325.0 + 997.0 * 9.80665 * 3.0)
    for a, b in zip(_state(fast), _state(slow), strict=True):
        assert _same(a, b)
    assert fast.t_now == slow.t_now and fast.t_last == slow.t_last


def test_refused_imu_sample_changes_nothing_and_names_the_problem():
    from autopilot.estimation.navigation import NavigationEstimator

    est = NavigationEstimator()
    for t, acc, gyr, mag in _imu_stream(50):
        est.update_imu(t, acc, gyr, mag)
    before = [a.copy() for a in _state(est)] + [dict(est.t_last), est.t_now]
    t = 0.004 * 51
    with pytest.raises(ValueError, match="gyro is not finite"):
        est.update_imu(t, np.array([0.0, 0.0, -9.8]), np.array([0.0, np.nan, 0.0]))
    with pytest.raises(ValueError, match="beyond full scale"):
        est.update_imu(t, np.array([0.0, 0.0, -9.8 * 20]), np.zeros(3))
    with pytest.raises(ValueError, match="mag is not finite"):
        est.update_imu(t, np.array([0.0, 0.0, -9.8]), np.zeros(3), np.array([np.inf, 0.0, 0.0]))
    with pytest.raises(ValueError, match="imu t is not finite"):
        est.update_imu(math.nan, np.array([0.0, 0.0, -9.8]), np.zeros(3))
    after = [a.copy() for a in _state(est)] + [dict(est.t_last), est.t_now]
    for a, b in zip(before, after, strict=True):
        assert (a == b) if isinstance(a, dict | float) else _same(a, b)


def test_gains_set_after_construction_reach_the_compiled_step():
    """k_p .. declination live in the packed array of the compiled step: a GCS change (app.py sets
    declination) acts on the next sample as a constructor argument would."""
    from autopilot.estimation.navigation import NavigationEstimator

    changed, built = NavigationEstimator(), NavigationEstimator(k_p=0.9, k_mag=0.5, mag_declination_rad=0.2)
    changed.k_p, changed.k_mag, changed.declination = 0.9, 0.5, 0.2
    assert (changed.k_p, changed.k_mag, changed.declination) == (0.9, 0.5, 0.2)
    for t, acc, gyr, mag in _imu_stream(300, seed=9):
        changed.update_imu(t, acc, gyr, mag)
        built.update_imu(t, acc, gyr, mag)
    for a, b in zip(_state(changed), _state(built), strict=True):
        assert _same(a, b)


def _fixed_estimators():
    from autopilot.estimation.navigation import NavigationEstimator

    ests = [NavigationEstimator(k_quat=0.5), NavigationEstimator(k_quat=0.5)]
    for e in ests:
        for t, acc, gyr, mag in _imu_stream(100):
            e.update_imu(t, acc, gyr, mag)
    return ests


def test_navfix_and_pressure_fast_paths_equal_the_general_path():
    fast, slow = _fixed_estimators()
    rng = np.random.default_rng(11)
    for k in range(200):
        t = 0.4 + 0.02 * k
        p, v = rng.normal(0, [2, 2, 0.5]) + np.array([0.0, 0.0, 3.0]), rng.normal(0, 0.2, 3)
        q = np.array([1.0, 0.01, -0.02, 0.03])
        q = q / np.linalg.norm(q)
        fast.update_navfix(t, p, v, q if k % 2 else None)
        slow.update_navfix(t, list(p), list(v), (list(q) if k % 2 else None))
        pa = 101325.0 + 997.0 * 9.80665 * (3.0 + 0.01 * rng.normal())
        fast.update_pressure(t, pa)
        slow.update_pressure(np.float64(t), np.float64(pa))  # numpy scalars: the general path
    for a, b in zip(_state(fast), _state(slow), strict=True):
        assert _same(a, b)
    assert fast.rejects == slow.rejects and fast.t_last == slow.t_last


@pytest.mark.parametrize(
    ("pos", "vel", "quat", "match"),
    [
        ([0, np.nan, 0], [0, 0, 0], None, "pos_ned is not finite"),
        ([0, 0, 0], [0, 0, np.inf], None, "vel_body is not finite"),
        ([0, 0, 2e6], [0, 0, 0], None, "pos_ned beyond"),
        ([0, 0, 0], [0, 200.0, 0], None, "vel_body beyond"),
        ([0, 0, 0], [0, 0, 0], [0.1, 0.0, 0.0, 0.0], "not a unit quaternion"),
        ([0, 0, 0], [0, 0, 0], [1.0, 0.0, np.nan, 0.0], "quat is not finite"),
        ([0, 0, 0], [0, 0, 0], [1.0, 0.0, 0.0], "quat must have 4 elements"),
    ],
)
def test_bad_navfix_is_refused_with_its_reason_and_changes_nothing(pos, vel, quat, match):
    est, _ = _fixed_estimators()
    before = [a.copy() for a in _state(est)] + [dict(est.t_last)]
    q = None if quat is None else np.array(quat, dtype=float)
    with pytest.raises(ValueError, match=match):
        est.update_navfix(1.0, np.array(pos, dtype=float), np.array(vel, dtype=float), q)
    after = [a.copy() for a in _state(est)] + [dict(est.t_last)]
    for a, b in zip(before, after, strict=True):
        assert (a == b) if isinstance(a, dict) else _same(a, b)


def test_quat_to_rot_into_is_quat_to_rot():
    from common.frames import quat_to_rot, quat_to_rot_into

    rng = np.random.default_rng(2)
    r = np.empty((3, 3))
    for _ in range(2000):
        q = rng.normal(size=4)
        quat_to_rot_into(q, r)
        assert _same(r, quat_to_rot(q))


# --------------------------------------------------------------------------------------------- PID
def test_pid_is_a_function_of_its_inputs_and_follows_param_changes():
    from autopilot.control.pid import PIDController
    from autopilot.types import Reference
    from vehicles.model import load_vehicle

    veh = load_vehicle("bluerov2-heavy")
    a, b = PIDController(veh), PIDController(veh)
    rng = np.random.default_rng(3)
    for k in range(300):
        if k == 100:
            for c in (a, b):
                c.set_param("PID_KP_Z", 2.5 * c.get_param("PID_KP_Z"))
                c.set_param("PID_FF_G", 0.5)
                c.set_param("PID_IZONE_T", 5.0)
        t = 0.02 * k
        eta, nu = rng.normal(0, [1, 1, 1, 0.1, 0.1, 2]), rng.normal(0, 0.1, 6)
        eta_r = rng.normal(0, [1, 1, 1, 0.05, 0.05, 2])
        ref = Reference(eta_r, rng.normal(0, 0.1, 6), rng.normal(0, 0.01, 6))
        ta = a.update(t, eta, nu, ref)
        tb = b.update(t, eta.copy(), nu.copy(), ref)  # other arrays of the same numbers
        assert _same(ta, tb) and _same(a.integral, b.integral) and _same(a.e, b.e) and _same(a.e_v, b.e_v)
        ta[0] = 1e9  # the caller's copy: the controller's state is not touched
        assert a.tau[0] != 1e9
    assert np.any(a.integral != 0)


def test_pid_telemetry_equals_its_numpy_form():
    from autopilot.control.pid import PIDController
    from autopilot.types import Reference
    from vehicles.model import load_vehicle

    c = PIDController(load_vehicle("bluerov2-heavy"))
    rng = np.random.default_rng(8)
    for k in range(50):
        c.update(0.02 * k, rng.normal(0, 0.3, 6), rng.normal(0, 0.1, 6), Reference(rng.normal(0, 0.3, 6)))
        tel, i_term = c.telemetry(), c.ki * c.integral
        assert tel["pid_inorm"] == float(np.linalg.norm(i_term))
        assert tel["pid_tau"] == float(np.linalg.norm(c.tau))
        assert [tel[n] for n in ("pid_ex", "pid_ey", "pid_ez", "pid_epsi")] == [
            float(c.e[i]) for i in (0, 1, 2, 5)
        ]
        assert tel["pid_iz"] == float(i_term[2]) and all(type(v) is float for v in tel.values())


def test_pid_refuses_non_finite_input_before_touching_state():
    from autopilot.control.pid import PIDController
    from autopilot.types import Reference
    from vehicles.model import load_vehicle

    c = PIDController(load_vehicle("bluerov2-heavy"))
    c.update(0.0, np.full(6, 0.1), np.zeros(6), Reference(np.zeros(6)))
    integral, t_last = c.integral.copy(), c.t_last
    with pytest.raises(ValueError, match="non-finite t, eta or nu"):
        c.update(0.02, np.array([0, 0, np.nan, 0, 0, 0.0]), np.zeros(6), Reference(np.zeros(6)))
    with pytest.raises(ValueError, match="non-finite reference"):
        bad = Reference(np.zeros(6), np.zeros(6), np.full(6, np.inf))
        c.update(0.02, np.zeros(6), np.zeros(6), bad)
    with pytest.raises(ValueError, match="non-finite t, eta or nu"):
        c.update(math.inf, np.zeros(6), np.zeros(6), Reference(np.zeros(6)))
    assert _same(c.integral, integral) and c.t_last == t_last


# --------------------------------------------------------------------------------------------- core step
def test_core_step_hands_out_fresh_arrays_every_step():
    """The recorder keeps StepOutput's arrays: no step may reuse (and so overwrite) an earlier one's."""
    from autopilot.commander import Commander
    from autopilot.core import AutopilotCore, CoreConfig
    from hil.commands.bench import depth_step_mission
    from vehicles.model import load_vehicle

    core = AutopilotCore(load_vehicle("bluerov2-heavy"), Commander(), CoreConfig())
    outs = []
    for t, acc, gyr, mag in _imu_stream(500):
        core.on_imu(t, acc, gyr, mag)
        core.on_pressure(t, 101325.0 + 997.0 * 9.80665 * 0.5)
        if abs(t - 0.2) < 1e-9:
            core.commander.replace_mission(depth_step_mission())
            core.commander.start_mission()
            core.commander.arm(force=True)
        if core.control_due(t):
            out = core.step(t)
            outs.append((out, [x.copy() for x in (out.commands, out.tau, out.eta, out.nu)]))
    assert sum(o.controller_ran for o, _ in outs) > 10
    for out, saved in outs:  # nothing handed out earlier was changed by a later step
        for x, y in zip((out.commands, out.tau, out.eta, out.nu), saved, strict=True):
            assert _same(x, y)
    ids = {id(a) for o, _ in outs for a in (o.commands, o.tau, o.eta, o.nu)}
    assert len(ids) == 4 * len(outs)
