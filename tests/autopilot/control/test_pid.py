"""PID baseline: parameter API, frames of the error, feed-forward, anti-windup, bad input, closed loop with
the Plant (bluerov2-heavy) on a square mission."""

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
