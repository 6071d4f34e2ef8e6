"""The motion limits derived from a vehicle file and a controller's bandwidth (autopilot.guidance.limits):
the numbers docs/guidance.md quotes, the direction rule, the fallbacks and the refusals."""

from __future__ import annotations

import math

import pytest

from autopilot.guidance.limits import (
    DEFAULT,
    MotionLimits,
    controller_limits,
    cruise_thrust,
    thrust_offsets,
    vehicle_limits,
)
from vehicles.model import load_vehicle


def test_bluerov2_heavy_limits_from_thrust_mass_and_bandwidth():
    lim = controller_limits(load_vehicle("bluerov2-heavy"), "pid")
    assert lim.accel == pytest.approx(0.5 * 86.55 / 20.62, rel=1e-3)  # the weaker of X and Y (sway)
    assert lim.accel_z == pytest.approx(0.5 * (122.4 - 0.98) / 32.18, rel=1e-2)  # less the W - B trim
    assert lim.min_ramp_s == 2.0  # 2 / pid's 1 rad/s
    assert lim.yaw_accel == pytest.approx(0.1 * 23.11 / 0.59, rel=1e-2)
    assert 2.55 * lim.yaw_rate + 1.5 * lim.yaw_rate**2 == pytest.approx(0.1 * 23.11, rel=1e-2)
    assert controller_limits(load_vehicle("bluerov2-heavy"), "backstepping").min_ramp_s == 4.0


def test_buoyancy_eats_the_vertical_authority():
    auv = vehicle_limits(load_vehicle("auv-6dof"), 1.0)  # 9.5 N of heave, 7 N of it the buoyancy
    assert auv.accel_z < auv.accel / 3
    assert auv.accel_along((0, 0, 1)) == pytest.approx(auv.accel_z)
    assert auv.accel_along((1, 0, 0)) == pytest.approx(auv.accel)
    diag = auv.accel_along((1, 0, 1))  # the vertical part binds: accel_z sqrt(2)
    assert diag == pytest.approx(auv.accel_z * math.sqrt(2))
    same = MotionLimits(0.3)
    assert same.accel_along((3, 4, 5)) == 0.3  # equal limits: a bound on the magnitude


def test_fallbacks_and_refusals():
    class NoThrusters:
        b_matrix, thrusters = None, []

    assert vehicle_limits(NoThrusters(), 1.0) is DEFAULT
    with pytest.raises(ValueError, match="bandwidth"):
        vehicle_limits(load_vehicle("bluerov2-heavy"), 0.0)
    with pytest.raises(ValueError, match="accel"):
        MotionLimits(-1.0)
    with pytest.raises(ValueError, match="min_ramp_s"):
        MotionLimits(0.1, min_ramp_s=math.nan)


def test_thrust_offsets_point_a_vectored_pair_along_the_track():
    """bluerov2-heavy's horizontal thrusters sit at 45 deg: cruising 38 deg off the track (sway drag makes it
    less than 45) needs a third less summed thrust than nose first, on either side and backwards; a vehicle
    whose least cost is nose first (auv-6dof) keeps 0 and 180 deg; one that cannot translate keeps (0,)."""
    rov = load_vehicle("bluerov2-heavy")
    offs = controller_limits(rov, "pid").thrust_offsets
    assert sorted(round(math.degrees(o)) for o in offs) == [-142, -38, 38, 142]
    nose, best = cruise_thrust(rov, 0.0, 0.3), cruise_thrust(rov, offs[0], 0.3)
    assert nose == pytest.approx(35.7, abs=0.2)  # 17 N of drag: 24 N horizontal + 12 N holding the pitch
    assert best < 0.76 * nose
    assert all(cruise_thrust(rov, math.radians(d), 0.3) >= best for d in range(-180, 180, 5))
    assert [round(math.degrees(o)) for o in thrust_offsets(load_vehicle("auv-6dof"))] == [0, 180]
    assert thrust_offsets(load_vehicle("ac-rov")) == (0.0,)
    assert math.isinf(cruise_thrust(load_vehicle("ac-rov"), 0.0, 0.3))
    with pytest.raises(ValueError, match="thrust_offsets"):
        MotionLimits(0.1, thrust_offsets=(math.nan,))
