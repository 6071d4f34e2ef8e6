"""NavigationEstimator.update_range_down: a down-looking range (a DVL's altitude, DISTANCE_SENSOR) learns the
bottom's depth while the pressure depth is fresh and measures depth from it once the pressure is lost; with
the pressure fresh it changes nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.estimation.navigation import G, NavigationEstimator
from common.frames import euler_to_quat, quat_to_rot

RHO, P_ATM = 997.0, 101325.0
BOTTOM_M = 30.0  # a flat bottom
FIELD_NED = np.array([0.134, 0.008, 0.505])  # gauss, as vehicle_sim.sensors.suite


def depth(t: float) -> float:
    """2 m until 22 s, then a smooth 2 m descent over 10 s, then 4 m."""
    if t < 22.0:
        return 2.0
    s = min((t - 22.0) / 10.0, 1.0)
    return 2.0 + 2.0 * (0.5 - 0.5 * math.cos(math.pi * s))


def fly(est: NavigationEstimator, ranges: bool, pressure_until: float = 20.0, seconds: float = 40.0):
    """IMU 100 Hz (the depth profile's acceleration, noisy; an accelerometer bias of 0.02 m/s^2 down appears
    when the pressure stops: a temperature step the filter has not seen), pressure 50 Hz until
    pressure_until, range 5 Hz (0.02 m noise, tilted 10 deg in roll: the slant range) when `ranges`.
    Returns (t, z true, z estimated) rows."""
    rng, rng_range = (
        np.random.default_rng(3),
        np.random.default_rng(4),
    )  # the same IMU/pressure noise either way
    r = quat_to_rot(euler_to_quat(math.radians(10.0), 0.0, 0.3))
    h, rows = 0.01, []
    for k in range(round(seconds / h)):
        t = k * h
        z = depth(t)
        a_down = (depth(t + h) - 2 * z + depth(t - h)) / h**2
        bias = 0.02 if t >= pressure_until else 0.0
        acc = r.T @ np.array([0.0, 0.0, a_down - G + bias]) + 0.02 * rng.standard_normal(3)
        est.update_imu(t, acc, 1e-3 * rng.standard_normal(3), r.T @ FIELD_NED)
        if k % 2 == 0 and t < pressure_until:
            est.update_pressure(t, P_ATM + RHO * G * z + 20.0 * rng.standard_normal())
        if k % 20 == 0 and ranges:
            slant = (BOTTOM_M - z) / r[2, 2]
            est.update_range_down(t, slant + 0.02 * rng_range.standard_normal(), 0.02)
        rows.append((t, z, est.estimate()[0][2]))
    return np.array(rows)


def _estimator() -> NavigationEstimator:
    return NavigationEstimator(water_density=RHO, atmosphere_pa=P_ATM)


def test_range_keeps_depth_measured_once_the_pressure_is_lost():
    est = _estimator()
    with_range = fly(est, ranges=True)
    without = fly(_estimator(), ranges=False)
    late = with_range[:, 0] >= 20.0
    err = np.abs(with_range[late, 2] - with_range[late, 1])
    err_without = np.abs(without[late, 2] - without[late, 1])
    assert est.bottom is not None and est.bottom[1] == pytest.approx(BOTTOM_M, abs=0.05)
    assert err.max() < 0.15, err.max()  # the 2 m descent without pressure, followed through the range
    assert err_without.max() > 1.0, err_without.max()  # IMU alone: the bias runs the depth away
    assert est.range_used > 50 and est.range_rejects == 0


def test_with_the_pressure_fresh_a_range_changes_nothing():
    a, b = _estimator(), _estimator()
    rows_a = fly(a, ranges=True, pressure_until=math.inf, seconds=25.0)
    rows_b = fly(b, ranges=False, pressure_until=math.inf, seconds=25.0)
    assert np.array_equal(rows_a, rows_b)  # bit for bit: the bottom is only learnt
    assert a.range_used == 0


def test_bad_ranges_are_refused_with_one_line():
    est = _estimator()
    for bad in [(0.0, 0.02), (-1.0, 0.02), (5.0, 0.0), (math.nan, 0.02), (2000.0, 0.02)]:
        with pytest.raises(ValueError) as info:
            est.update_range_down(1.0, *bad)
        assert "\n" not in str(info.value)
