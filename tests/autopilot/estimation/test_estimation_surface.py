"""NavigationEstimator at and above the water surface: a pressure reading at or below the surface pressure
is a one-sided measurement (port at or above that depth), so nav fixes above the water are followed, not
rejected; readings clearly under water give bit-for-bit the estimates of the plain equality update."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.estimation.navigation import G, NavigationEstimator
from common.frames import euler_to_quat, quat_to_rot

FIELD_NED = np.array([0.134, 0.008, 0.505])  # gauss, as vehicle_sim.sensors.suite
RHO = 997.0
P_ATM = 101325.0
STEP_PA = RHO * G * 0.002  # the MS5837 model's 2 mm output quantum


def pressure_reading(z_port: float, rng: np.random.Generator, noise_pa: float = 20.0) -> float:
    """What vehicle_sim's pressure sensor reads at port depth z_port (m): atmosphere above the water, 20 Pa
    noise, quantised to 2 mm of water."""
    p = P_ATM + RHO * G * max(z_port, 0.0) + noise_pa * rng.standard_normal()
    return P_ATM + round((p - P_ATM) / STEP_PA) * STEP_PA


class EqualityPressureEstimator(NavigationEstimator):
    """The estimator before the surface handling: every pressure reading an equality depth update."""

    def update_pressure(self, t: float, abs_pressure_pa: float) -> None:
        pa = float(abs_pressure_pa)
        self._coast(t)
        self._vertical_fix(t, self.depth_from_pressure(pa), self.r_depth)


def fly(est, depth_of_t, seconds: float, seed: int = 0, attitude=lambda t: (0.0, 0.0, 0.3), fix_until=None):
    """Feed est with a vehicle at depth depth_of_t(t) (m, NED z of CO), IMU 100 Hz (accelerations of the
    depth profile, noisy), pressure 50 Hz, nav fix 10 Hz (0.02 m vertical noise; none after fix_until s).
    Returns rows (t, z_true, z_est, eta, nu) after every sample step."""
    rng = np.random.default_rng(seed)
    rows = []
    h = 0.01
    for k in range(round(seconds / h)):
        t = k * h
        z = depth_of_t(t)
        a_down = (depth_of_t(t + h) - 2 * z + depth_of_t(t - h)) / h**2
        v_down = (depth_of_t(t + h) - depth_of_t(t - h)) / (2 * h)
        r = quat_to_rot(euler_to_quat(*attitude(t)))
        acc = r.T @ np.array([0.0, 0.0, a_down - G]) + 0.02 * rng.standard_normal(3)
        est.update_imu(t, acc, 1e-3 * rng.standard_normal(3), r.T @ FIELD_NED)
        if k % 2 == 0:
            lever_z = float((r @ est.pressure_lever)[2])
            est.update_pressure(t, pressure_reading(z + lever_z, rng))
        if k % 10 == 0 and (fix_until is None or t < fix_until):
            pos = np.array([2.0, -1.0, z]) + np.array([0.05, 0.05, 0.02]) * rng.standard_normal(3)
            est.update_navfix(t, pos, r.T @ np.array([0.0, 0.0, v_down]) + 0.01 * rng.standard_normal(3))
        eta, nu = est.estimate()
        rows.append((t, z, eta[2], eta, nu))
    return rows


@pytest.mark.parametrize("z_above", [-0.2, -0.5])
def test_above_the_surface_the_estimate_follows_the_nav_fixes(z_above):
    """Vehicle held above the water (pressure reads atmosphere, nav fixes say z = -0.2 or -0.5 m). Bound
    after 2 s: z within 0.03 m of the truth (1.5 sigma of one fix; the filter averages), no fix or pressure
    rejected. The equality update of before stays near the pressure's "depth 0" (and at -0.5 m rejects
    fixes as outliers)."""
    est = NavigationEstimator()
    rows = fly(est, lambda t: z_above, 10.0)
    err = [abs(ze - z) for t, z, ze, _, _ in rows if t > 2.0]
    assert max(err) < 0.03
    assert est.rejects == {"navfix": 0, "gps": 0, "pressure": 0}
    old = EqualityPressureEstimator()
    rows_old = fly(old, lambda t: z_above, 10.0)
    assert abs(rows_old[-1][2]) < 0.1  # held near 0 by the pressure: the failure this test guards against
    assert old.rejects["navfix"] > 0 or z_above > -0.3


def test_leap_out_of_the_water_and_back():
    """CO depth 1 m -> -0.3 m (above the water) -> 1 m, cosine ramps of 4 s, holds of 4 s. Bound: estimate
    within 0.05 m of truth after the first 2 s, and no nav fix rejected."""

    def depth(t: float) -> float:
        def ramp(t0, a, b):
            s = min(max((t - t0) / 4.0, 0.0), 1.0)
            return a + (b - a) * 0.5 * (1 - math.cos(math.pi * s))

        return ramp(2.0, 1.0, -0.3) if t < 8.0 else ramp(10.0, -0.3, 1.0)

    est = NavigationEstimator()
    rows = fly(est, depth, 18.0, seed=4)
    assert min(z for _, z, _, _, _ in rows) == pytest.approx(-0.3)
    assert max(abs(ze - z) for t, z, ze, _, _ in rows if t > 2.0) < 0.05
    assert est.rejects["navfix"] == 0


def test_surface_reading_without_nav_fix_holds_z_at_the_surface():
    """Floating at the surface (port at z = 0), nav fixes lost after 2 s: nothing else bounds z, so the
    reading acts as before (equality) and z stays within 0.02 m of 0 for 60 s instead of drifting with the
    IMU (an accelerometer bias of 0.02 m/s^2 up would run it 36 m into the air)."""
    est = NavigationEstimator()
    rows = fly(est, lambda t: 0.0, 60.0, seed=2, fix_until=2.0)
    assert not est.health["navfix"]
    assert max(abs(ze) for _, _, ze, _, _ in rows) < 0.02


def test_estimate_deeper_than_a_surface_reading_is_pulled_up():
    """Estimate 0.3 m deep (a wrong fix), then readings of atmosphere: the one-sided bound is violated and
    is applied as a depth update, so z comes up to the surface (|z| < 0.02 m within 1 s)."""
    est = NavigationEstimator()
    acc = np.array([0.0, 0.0, -G])
    est.update_imu(0.0, acc, np.zeros(3), FIELD_NED)
    est.update_navfix(0.0, [0.0, 0.0, 0.3], [0.0, 0.0, 0.0])
    for k in range(1, 101):
        t = k * 0.01
        est.update_imu(t, acc, np.zeros(3), FIELD_NED)
        if k % 2 == 0:
            est.update_pressure(t, P_ATM)
    assert abs(est.estimate()[0][2]) < 0.02


@pytest.mark.parametrize(
    ("name", "depth", "lever", "attitude"),
    [
        ("1 m", lambda t: 1.0, (0.0, 0.0, 0.0), lambda t: (0.0, 0.0, 0.3)),
        (
            "dive 0.1 -> 2 m",
            lambda t: 1.05 - 0.95 * math.cos(0.2 * t),
            (0.0, 0.0, 0.0),
            lambda t: (0, 0, 0.3),
        ),
        (
            "lever arm, rolling",
            lambda t: 0.6 + 0.4 * math.sin(0.3 * t),
            (0.2, 0.05, -0.1),
            lambda t: (0.2 * math.sin(0.5 * t), 0.1, 0.3),
        ),
    ],
)
def test_under_water_bit_identical_to_the_equality_update(name, depth, lever, attitude):
    """Readings clearly under water (deeper than surface_band_m): every estimate, covariance and reject
    count identical (==, not approx) to the equality update of before, over 40 s of noisy samples."""
    new = NavigationEstimator(pressure_lever_body=lever)
    old = EqualityPressureEstimator(pressure_lever_body=lever)
    rows_new = fly(new, depth, 40.0, seed=7, attitude=attitude)
    rows_old = fly(old, depth, 40.0, seed=7, attitude=attitude)
    for a, b in zip(rows_new, rows_old, strict=True):
        np.testing.assert_array_equal(a[3], b[3])
        np.testing.assert_array_equal(a[4], b[4])
    np.testing.assert_array_equal(new.P, old.P)
    assert new.rejects == old.rejects


def test_surface_band_is_checked():
    with pytest.raises(ValueError, match="surface_band_m"):
        NavigationEstimator(surface_band_m=-0.1)
    with pytest.raises(ValueError, match="surface_band_m"):
        NavigationEstimator(surface_band_m=float("nan"))
