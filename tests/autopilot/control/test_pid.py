"""PID baseline: parameter API, frames of the error, feed-forward, anti-windup, bad input, closed loop with
the Plant (bluerov2-heavy) on a square mission; the compiled law and its telemetry against the numpy form
(kept here as the oracle)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.allocation.thrusters import ThrustAllocator
from autopilot.control.pid import PIDController
from autopilot.control.registry import available_controllers, make_controller
from autopilot.guidance.mission import MissionGuidance
from autopilot.guidance.mission_items import MissionItem
from autopilot.types import Reference
from common.frames import restoring_forces, wrap_angle
from common.geo import DEFAULT_ORIGIN
from tests.bits import same_bits
from vehicles.model import load_vehicle


@pytest.fixture(scope="module")
def rov():
    return load_vehicle("bluerov2-heavy")


def test_registry(rov):
    assert "pid" in available_controllers()
    assert isinstance(make_controller("PID", rov), PIDController)
    with pytest.raises(ValueError, match=r"known: .*pid"):
        make_controller("nope", rov)


def test_params_and_telemetry_names(rov):
    c = PIDController(rov)
    names = [p.name for p in c.params()]
    assert "PID_KP_X" in names and "PID_KD_N" in names
    assert all(len(n) <= 16 for n in names) and len(set(names)) == len(names)
    assert all(len(n) <= 10 for n in c.telemetry())
    c.set_param("PID_KP_X", 33.0)
    assert c.get_param("PID_KP_X") == 33.0
    for bad in (float("nan"), -1.0, float("inf"), "abc"):
        with pytest.raises(ValueError, match="PID_KP_X"):
            c.set_param("PID_KP_X", bad)
    assert c.get_param("PID_KP_X") == 33.0
    with pytest.raises(ValueError, match="unknown"):
        c.set_param("PID_NOPE", 1.0)


def test_static_reference_gives_restoring_feed_forward(rov):
    c = PIDController(rov)
    eta = np.array([1.0, 2.0, 3.0, 0.1, -0.05, 0.7])
    tau = c.update(0.0, eta, np.zeros(6), Reference(eta.copy()))
    np.testing.assert_allclose(tau, restoring_forces(eta, rov.weight_n, rov.buoyancy_n, rov.r_g, rov.r_b))


def test_position_error_is_rotated_into_body(rov):
    c = PIDController(rov)
    c.set_param("PID_FF_G", 0.0)
    eta = np.array([0.0, 0.0, 0.0, 0.0, 0.0, math.pi / 2])  # facing east: body y points south
    tau = c.update(0.0, eta, np.zeros(6), Reference([1.0, 0, 0, 0, 0, math.pi / 2]))  # target 1 m north
    assert tau[1] == pytest.approx(-c.get_param("PID_KP_Y"))  # push towards body -y = north
    assert abs(tau[0]) < 1e-9
    # heading error wraps: psi = 179 deg, target -179 deg is a 2 deg error, not 358
    eta2 = np.array([0, 0, 0, 0, 0, math.radians(179)])
    tau2 = PIDController(rov).update(0.0, eta2, np.zeros(6), Reference([0, 0, 0, 0, 0, math.radians(-179)]))
    kp_n = c.get_param("PID_KP_N")
    assert tau2[5] == pytest.approx(kp_n * math.radians(2), rel=1e-6)


def test_reference_acceleration_feed_forward(rov):
    c = PIDController(rov)
    c.set_param("PID_FF_G", 0.0)
    c.set_param("PID_FF_DAMP", 0.0)
    eta = np.zeros(6)
    ref = Reference(eta, np.zeros(6), np.array([0.1, 0, 0, 0, 0, 0]))
    tau = c.update(0.0, eta, np.zeros(6), ref)
    np.testing.assert_allclose(tau, c.m @ np.array([0.1, 0, 0, 0, 0, 0]), atol=1e-12)


def test_integral_clamped_and_frozen_in_saturation(rov):
    c = PIDController(rov)
    ref = Reference(np.array([0.0, 0.0, 0.5, 0, 0, 0]))  # 0.5 m error in depth, inside the zone
    eta = np.zeros(6)
    t = 0.0
    for _ in range(2000):
        c.update(t, eta, np.zeros(6), ref)
        t += c.h
    assert abs(c.ki[2] * c.integral[2]) == pytest.approx(c.get_param("PID_IMAX_Z"))
    c.reset()
    c.notify_saturation(0.4)
    for _ in range(100):
        c.update(t, eta, np.zeros(6), ref)
        t += c.h
    assert np.all(c.integral == 0.0)
    c.notify_saturation(1.0)
    c.update(t, eta, np.zeros(6), ref)
    c.update(t + c.h, eta, np.zeros(6), ref)
    assert c.integral[2] != 0.0


def test_zero_order_hold_between_samples(rov):
    c = PIDController(rov, h=0.1)
    ref = Reference(np.array([1.0, 0, 0, 0, 0, 0]))
    a = c.update(0.0, np.zeros(6), np.zeros(6), ref)
    b = c.update(0.05, np.array([0.5, 0, 0, 0, 0, 0]), np.zeros(6), ref)
    np.testing.assert_array_equal(a, b)
    d = c.update(0.1, np.array([0.5, 0, 0, 0, 0, 0]), np.zeros(6), ref)
    assert not np.allclose(a, d)


def test_bad_input_is_rejected_without_touching_state(rov):
    c1, c2 = PIDController(rov), PIDController(rov)
    ref = Reference(np.array([0.2, 0, 0.3, 0, 0, 0]))
    for c in (c1, c2):
        c.update(0.0, np.zeros(6), np.zeros(6), ref)
    with pytest.raises(ValueError, match="non-finite"):
        c1.update(0.02, np.full(6, np.nan), np.zeros(6), ref)
    with pytest.raises(ValueError, match="6 elements"):
        c1.update(0.02, np.zeros(3), np.zeros(6), ref)
    with pytest.raises(ValueError):
        Reference(np.zeros(5))
    np.testing.assert_array_equal(
        c1.update(0.04, np.zeros(6), np.zeros(6), ref), c2.update(0.04, np.zeros(6), np.zeros(6), ref)
    )


def _wp(seq: int, n: float, e: float, depth: float) -> MissionItem:
    lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(n, e, 0.0)
    return MissionItem(
        seq=seq, frame=6, command=16, x=round(lat * 1e7), y=round(lon * 1e7), z=-depth, param4=math.nan
    )


def _fly_square(rov, current, side=4.0):
    from vehicle_sim.physics.dynamics import Plant

    plant = Plant(rov)
    plant.reset(np.zeros(6))
    plant.set_environment(current_ned=current)
    ctl, alloc = PIDController(rov), ThrustAllocator(rov)
    g = MissionGuidance(DEFAULT_ORIGIN)
    g.load(
        [_wp(0, 0, 0, 2), _wp(1, side, 0, 2), _wp(2, side, side, 2), _wp(3, 0, side, 3), _wp(4, 0, 0, 2)],
        np.zeros(6),
    )
    t, errs = 0.0, []
    while not g.finished and t < 300:
        eta, nu = plant.eta(), plant.nu()
        ref = g.reference(t, eta)
        tau = ctl.update(t, eta, nu, ref)
        f, s = alloc.allocate_with_scale(tau)
        ctl.notify_saturation(s)
        plant.set_thruster_commands(alloc.commands(f))
        plant.advance(ctl.h)
        t += ctl.h
        e = eta - ref.eta_r
        e[3:] = wrap_angle(e[3:])
        if t > 10.0:  # after the descent to the first waypoint has started smoothly
            errs.append(e)
    return g, np.abs(np.array(errs))


@pytest.mark.parametrize("name", ["bluerov2-heavy", "seed-uuv"])
def test_closed_loop_square_mission_still_water(name):
    g, err = _fly_square(load_vehicle(name), np.zeros(3), side=2.0)
    assert g.finished
    # measured: max 5 mm (bluerov2-heavy) / 25 mm (seed-uuv) position, <= 0.01 rad attitude
    assert err[:, :3].max() < 0.05
    assert err[:, 3:].max() < 0.04


def test_closed_loop_depth_only_vehicle():
    """ac-rov acts on depth and pitch only (rank-2 B): PID + pinv allocation still hold depth and pitch.
    Starts 0.2 m deep, just under water (at z = 0 half the hull is out and the surface model drops it 0.2 m
    before the thrusters can hold it: that is the surface, not the allocation,
    tests/vehicle_sim/physics/test_surface.py)."""
    from vehicle_sim.physics.dynamics import Plant

    veh = load_vehicle("ac-rov")
    plant = Plant(veh)
    eta0 = np.array([0.0, 0.0, 0.2, 0.0, 0.0, 0.0])
    plant.reset(eta0)
    ctl, alloc = PIDController(veh), ThrustAllocator(veh)
    g = MissionGuidance(DEFAULT_ORIGIN, cruise_speed=0.1, acceptance_axes=(False, False, True))
    g.load([_wp(0, 0, 0, 1.0), _wp(1, 0, 0, 0.5)], eta0)
    t, worst = 0.0, np.zeros(6)
    while not g.finished and t < 120:
        eta = plant.eta()
        ref = g.reference(t, eta)
        c, s = alloc.tau_to_commands(ctl.update(t, eta, plant.nu(), ref))
        ctl.notify_saturation(s)
        plant.set_thruster_commands(c)
        plant.advance(ctl.h)
        t += ctl.h
        worst = np.maximum(worst, np.abs(eta - ref.eta_r))
    assert g.finished and g.reached == [0, 1]
    assert worst[2] < 0.02 and worst[4] < 0.02  # measured: 2 mm depth, ~0 pitch


def test_closed_loop_square_mission_in_current(rov):
    g, err = _fly_square(rov, np.array([0.1, 0.05, 0.0]))
    assert g.finished
    # measured: max 0.15 m horizontal, RMS 5 cm; depth within 1 cm
    assert err[:, :2].max() < 0.25
    assert np.sqrt((err[:, :2] ** 2).mean()) < 0.08
    assert err[:, 2].max() < 0.03


def _pid_numpy(c, t, eta, nu, ref):
    """The PID law in its numpy form (the controller's update() before autopilot.control.pid_kernel)."""
    from common.frames import cross3, jacobian_inv, restoring_forces, rot_nb, t_theta_inv, wrap_angle

    if c._in_hold(t):
        return c.tau.copy()
    dt = c._elapsed(t)
    v = c._values
    jinv = jacobian_inv(eta)
    r = rot_nb(eta[3], eta[4], eta[5])
    err = eta - ref.eta_r
    err[3:] = wrap_angle(err[3:])
    e = jinv @ err
    nu_r = jinv @ ref.eta_r_dot
    e_v = nu - nu_r
    a_r = np.zeros(6)
    a_r[:3] = r.T @ ref.eta_r_ddot[:3] - cross3(nu[3:], r.T @ ref.eta_r_dot[:3])
    a_r[3:] = t_theta_inv(eta[3], eta[4]) @ ref.eta_r_ddot[3:]
    if dt > 0:
        zone = np.repeat([v["PID_IZONE_T"], v["PID_IZONE_R"]], 3)
        e_int = np.concatenate((err[:3], e[3:]))
        new_i = c.integral + np.where(np.abs(e_int) <= zone, e_int, 0.0) * dt
        if c.saturated:
            grow = np.abs(new_i) > np.abs(c.integral)
            new_i = np.where(grow, c.integral, new_i)
        c.integral = new_i
        c._clamp_integral()
    ff = (
        v["PID_FF_ACC"] * (c.m @ a_r)
        + v["PID_FF_DAMP"] * (c.d_lin @ nu_r + c.d_quad @ (np.abs(nu_r) * nu_r))
        + v["PID_FF_G"] * restoring_forces(eta, c.weight_n, c.buoyancy_n, c.r_g, c.r_b)
    )
    i_body = np.concatenate((r.T @ c.integral[:3], c.integral[3:]))
    tau = ff - c.kp * e - c.kd * e_v - c.ki * i_body
    c.tau, c.e, c.e_v, c.t_last = tau, e, e_v, float(t)
    return tau.copy()


@pytest.mark.parametrize("vehicle", ["bluerov2-heavy", "auv-6dof", "seed-uuv"])
def test_compiled_pid_law_equals_numpy_form(vehicle):
    from autopilot.control.pid import PIDController
    from autopilot.types import Reference
    from vehicles.model import load_vehicle

    veh = load_vehicle(vehicle)
    fast, ref_c = PIDController(veh), PIDController(veh)
    rng = np.random.default_rng(3)
    for k in range(400):
        t = 0.02 * k
        eta = rng.normal(0, [2, 2, 2, 0.3, 0.3, 3.5])
        nu = rng.normal(0, [0.3, 0.3, 0.3, 0.2, 0.2, 0.2])
        ref = Reference(rng.normal(0, [2, 2, 2, 0.1, 0.1, 3]), rng.normal(0, 0.2, 6), rng.normal(0, 0.05, 6))
        if k % 50 == 0:
            ref = Reference(eta + rng.normal(0, 0.05, 6))  # inside the integration zone
        sat = bool(k % 7 == 0)
        fast.saturated = ref_c.saturated = sat
        a = fast.update(t, eta, nu, ref)
        b = _pid_numpy(ref_c, t, eta.copy(), nu.copy(), ref)
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(fast.integral, ref_c.integral, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(fast.e, ref_c.e, rtol=1e-12, atol=1e-14)
    assert np.any(fast.integral != 0)


def test_compiled_pid_still_refuses_bad_input():
    from autopilot.control.pid import PIDController
    from autopilot.types import Reference
    from vehicles.model import load_vehicle

    c = PIDController(load_vehicle("bluerov2-heavy"))
    with pytest.raises(ValueError, match="non-finite"):
        c.update(0.0, np.array([0, 0, np.nan, 0, 0, 0]), np.zeros(6), Reference(np.zeros(6)))
    with pytest.raises(ValueError, match="6 elements"):
        c.update(0.0, np.zeros(5), np.zeros(6), Reference(np.zeros(6)))
    bad = Reference(np.zeros(6))
    bad.eta_r_dot[2] = np.inf
    with pytest.raises(ValueError, match="non-finite reference"):
        c.update(0.0, np.zeros(6), np.zeros(6), bad)
    assert c.t_last is None and not c.integral.any()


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
        assert (
            same_bits(ta, tb)
            and same_bits(a.integral, b.integral)
            and same_bits(a.e, b.e)
            and same_bits(a.e_v, b.e_v)
        )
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
    assert same_bits(c.integral, integral) and c.t_last == t_last
