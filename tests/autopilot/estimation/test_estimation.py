"""NavigationEstimator: attitude (Mahony) with gyro bias, depth from pressure, nav-fix/IMU fusion, gating, bad
input, health; the compiled update, check and estimate paths against the general ones; and a closed loop with
the Plant and the simulated sensors (bounds stated in each test)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.estimation.navigation import G, NavigationEstimator
from common.frames import euler_to_quat, quat_to_rot, wrap_angle
from tests.autopilot._streams import imu_stream
from tests.bits import same_bits

FIELD_NED = np.array([0.134, 0.008, 0.505])  # gauss, as vehicle_sim.sensors.suite
DECL = math.atan2(FIELD_NED[1], FIELD_NED[0])


def imu_static(phi, theta, psi, rng=None, noise=0.0):
    """Accelerometer, magnetometer of a vehicle at rest with attitude (phi, theta, psi)."""
    r = quat_to_rot(euler_to_quat(phi, theta, psi))
    acc = r.T @ np.array([0.0, 0.0, -G])
    mag = r.T @ FIELD_NED
    if rng is not None:
        acc = acc + noise * rng.standard_normal(3)
    return acc, mag


def test_initial_attitude_from_accel_and_mag():
    est = NavigationEstimator(mag_declination_rad=DECL)
    att = (0.2, -0.1, 2.5)
    acc, mag = imu_static(*att)
    est.update_imu(0.0, acc, np.zeros(3), mag)
    eta, nu = est.estimate()
    np.testing.assert_allclose(wrap_angle(eta[3:] - np.array(att)), 0.0, atol=1e-9)
    assert np.all(nu[3:] == 0.0)


def test_gyro_bias_is_learnt_and_attitude_holds():
    """Static, tilted, 0.01 rad/s gyro bias per axis, noisy sensors at 50 Hz for 150 s. Without bias
    estimation the attitude would drift 1.5 rad; bound: attitude within 0.01 rad, bias within 2 mrad/s."""
    rng = np.random.default_rng(0)
    bias = np.array([0.01, -0.01, 0.01])
    est = NavigationEstimator(mag_declination_rad=DECL)
    att = np.array([0.1, 0.05, -1.0])
    for k in range(7500):
        acc, mag = imu_static(*att, rng=rng, noise=0.02)
        gyro = bias + 1.5e-3 * rng.standard_normal(3)
        est.update_imu(k * 0.02, acc, gyro, mag + 0.002 * rng.standard_normal(3))
    eta, nu = est.estimate()
    assert np.max(np.abs(wrap_angle(eta[3:] - att))) < 0.01
    np.testing.assert_allclose(est.gyro_bias, bias, atol=2e-3)
    assert np.max(np.abs(nu[3:])) < 0.01  # rates = gyro - bias, vehicle at rest


@pytest.mark.parametrize("rho", [997.0, 1025.0])
def test_depth_from_pressure_uses_density(rho):
    est = NavigationEstimator(water_density=rho)
    est.update_pressure(0.0, 101325.0 + rho * G * 3.0)
    assert est.estimate()[0][2] == pytest.approx(3.0, abs=1e-9)
    other = NavigationEstimator(water_density=1025.0 if rho == 997.0 else 997.0)
    other.update_pressure(0.0, 101325.0 + rho * G * 3.0)
    assert abs(other.estimate()[0][2] - 3.0) > 0.05


def test_navfix_fusion_tracks_moving_vehicle():
    """Level vehicle heading east at 0.3 m/s; IMU 100 Hz, fixes 10 Hz with 0.1 m / 0.02 m/s noise, pressure
    50 Hz. Bound after 5 s: position within 0.1 m (about 2 sigma of one fix; the filter averages), velocity
    within 0.05 m/s (2.5 sigma of one fix)."""
    rng = np.random.default_rng(1)
    est = NavigationEstimator(mag_declination_rad=DECL)
    v_ned = np.array([0.0, 0.3, 0.0])
    errs, verrs = [], []
    for k in range(2000):
        t = k * 0.01
        p = np.array([1.0, -2.0, 4.0]) + v_ned * t
        acc, mag = imu_static(0.0, 0.0, math.pi / 2, rng, 0.02)
        est.update_imu(t, acc, 1e-3 * rng.standard_normal(3), mag)
        if k % 2 == 0:
            est.update_pressure(t, 101325.0 + 997.0 * G * p[2] + 20 * rng.standard_normal())
        if k % 10 == 0:
            est.update_navfix(
                t, p + 0.1 * rng.standard_normal(3), [0.3, 0, 0] + 0.02 * rng.standard_normal(3)
            )
        eta, nu = est.estimate()
        if t > 5:
            errs.append(eta[:3] - p)
            verrs.append(nu[:3] - [0.3, 0.0, 0.0])
    assert np.max(np.abs(errs)) < 0.1
    assert np.max(np.abs(verrs)) < 0.05
    assert all(est.health[k] for k in ("imu", "pressure", "navfix"))


def test_outlier_fix_rejected_then_reanchored_after_repeats():
    est = NavigationEstimator()
    acc, mag = imu_static(0, 0, 0)
    t = 0.0
    for k in range(100):
        t = k * 0.01
        est.update_imu(t, acc, np.zeros(3), mag)
        if k % 10 == 0:
            est.update_navfix(t, [5.0, 5.0, 1.0], [0, 0, 0])
    est.update_navfix(t, [25.0, 5.0, 1.0], [0, 0, 0])  # 20 m jump: an acoustic outlier
    assert est.estimate()[0][0] == pytest.approx(5.0, abs=0.05)
    assert est.rejects["navfix"] == 1
    for _ in range(6):  # it persists: the vehicle really is there (or the filter was wrong)
        est.update_navfix(t, [25.0, 5.0, 1.0], [0, 0, 0])
    assert est.estimate()[0][0] > 20.0


def test_bad_input_raises_and_keeps_state():
    est = NavigationEstimator()
    acc, mag = imu_static(0.1, 0, 0)
    est.update_imu(0.0, acc, np.zeros(3), mag)
    est.update_navfix(0.0, [1, 2, 3], [0, 0, 0])
    before = [a.copy() for a in est.estimate()]
    for call in (
        lambda: est.update_imu(0.01, [np.nan, 0, 0], np.zeros(3), mag),
        lambda: est.update_imu(0.01, acc, np.zeros(2), mag),
        lambda: est.update_navfix(0.01, [np.inf, 0, 0], None),
        lambda: est.update_navfix(0.01, [0, 0, 0], None, quat=[0, 0, 0, 0]),
        lambda: est.update_pressure(0.01, -5.0),
        lambda: est.update_pressure(float("nan"), 1e5),
        lambda: est.update_gps(0.01, 95.0, 10.0),
    ):
        with pytest.raises(ValueError):
            call()
    after = est.estimate()
    for a, b in zip(before, after):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="water_density"):
        NavigationEstimator(water_density=0.0)


def test_navfix_attitude_blend():
    """k_quat = 1 adopts the fix's attitude; the default (0) ignores it and keeps the IMU's."""
    acc, mag = imu_static(0.0, 0.0, 0.0)
    q_fix = euler_to_quat(0.0, 0.0, 1.0)
    for k_quat, expect in ((1.0, 1.0), (0.0, 0.0)):
        est = NavigationEstimator(k_quat=k_quat, mag_declination_rad=DECL)
        est.update_imu(0.0, acc, np.zeros(3), mag)
        est.update_navfix(0.0, [0, 0, 0], [0, 0, 0], quat=q_fix)
        assert est.estimate()[0][5] == pytest.approx(expect, abs=1e-9)


def test_health_follows_the_newest_sample():
    est = NavigationEstimator()
    acc, mag = imu_static(0, 0, 0)
    assert not any(est.health.values())
    est.update_imu(0.0, acc, np.zeros(3), mag)
    est.update_navfix(0.0, [0, 0, 0], [0, 0, 0])
    assert est.health["imu"] and est.health["navfix"] and not est.health["pressure"]
    est.update_pressure(2.0, 101325.0)  # 2 s later: IMU and nav fix are stale now
    h = est.health
    assert h["pressure"] and not h["imu"] and not h["navfix"]


def test_gps_fix_sets_horizontal_position():
    from common.geo import DEFAULT_ORIGIN

    est = NavigationEstimator()
    lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(10.0, -4.0, 0.0)
    est.update_gps(0.0, lat, lon, eph_m=0.7)
    eta, _ = est.estimate()
    assert eta[0] == pytest.approx(10.0, abs=1e-6) and eta[1] == pytest.approx(-4.0, abs=1e-6)


def test_closed_loop_with_plant_and_sensors():
    """PID steering by the estimate (not truth) through a 3-leg mission, simulated sensors at their default
    rates (IMU 250 Hz, pressure 50 Hz, nav fix 10 Hz). Bounds (estimate - truth, after 5 s): position 0.15 m
    horizontal, 0.02 m depth; roll/pitch 0.01 rad, yaw 0.03 rad; velocity 0.06 m/s; rates 0.015 rad/s."""
    from autopilot.allocation.thrusters import ThrustAllocator
    from autopilot.control.pid import PIDController
    from autopilot.guidance.mission import MissionGuidance
    from autopilot.guidance.mission_items import MissionItem
    from common.geo import DEFAULT_ORIGIN
    from vehicle_sim.physics.dynamics import Plant
    from vehicle_sim.sensors.suite import SensorSuite
    from vehicle_sim.sensors.truth import Truth
    from vehicles.model import load_vehicle

    veh = load_vehicle("bluerov2-heavy")
    plant = Plant(veh)
    plant.reset(np.zeros(6))
    suite = SensorSuite(seed=3)
    est = NavigationEstimator(mag_declination_rad=DECL)
    ctl, alloc = PIDController(veh), ThrustAllocator(veh)
    guide = MissionGuidance(DEFAULT_ORIGIN, cruise_speed=0.4, max_accel=0.1)

    def wp(seq, n, e, d):
        lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(n, e, 0.0)
        return MissionItem(seq, 6, 16, x=round(lat * 1e7), y=round(lon * 1e7), z=-d, param4=math.nan)

    guide.load([wp(0, 0, 0, 1.0), wp(1, 3, 0, 1.0), wp(2, 3, 3, 1.5)], np.zeros(6))
    dt_us = suite.base_period_us
    every = round(ctl.h * 1e6 / dt_us)
    errs = []
    for k in range(int(45e6 / dt_us)):
        t = k * dt_us * 1e-6
        truth = Truth(t, plant.x[:3].copy(), plant.quaternion(), plant.nu(), plant.specific_force_body())
        fr = suite.sample(k * dt_us, truth)
        if fr.imu:
            est.update_imu(t, fr.imu.accel, fr.imu.gyro, fr.imu.mag if fr.imu.mag_fresh else None)
        if fr.pressure:
            est.update_pressure(t, fr.pressure.abs_pressure_pa)
        if fr.navfix:
            est.update_navfix(t, fr.navfix.position_ned, fr.navfix.velocity_body)
        eta, nu = est.estimate()
        if k % every == 0:
            tau = ctl.update(t, eta, nu, guide.reference(t, eta))
            f, s = alloc.allocate_with_scale(tau)
            ctl.notify_saturation(s)
            plant.set_thruster_commands(alloc.commands(f))
        if t > 5.0:
            e = np.concatenate((eta - plant.eta(), nu - plant.nu()))
            e[3:6] = wrap_angle(e[3:6])
            errs.append(e)
        plant.advance(dt_us * 1e-6)
    err = np.abs(np.array(errs))
    assert guide.current_seq == 2 or guide.finished  # it did fly the legs
    assert err[:, :2].max() < 0.15
    assert err[:, 2].max() < 0.02
    assert err[:, 3:5].max() < 0.01
    assert err[:, 5].max() < 0.03
    assert err[:, 6:9].max() < 0.06
    assert err[:, 9:].max() < 0.015


def test_compiled_estimate_equals_numpy_form():
    from autopilot.estimation.navigation import NavigationEstimator
    from common.frames import quat_to_euler, quat_to_rot

    est = NavigationEstimator()
    rng = np.random.default_rng(8)
    for _ in range(200):
        q = rng.normal(size=4)
        est.q = q / np.linalg.norm(q)
        est.x = rng.normal(size=(3, 3))
        est.omega = rng.normal(size=3)
        eta, nu = est.estimate()
        np.testing.assert_allclose(eta[:3], est.x[:, 0], rtol=0, atol=0)
        np.testing.assert_allclose(eta[3:], quat_to_euler(est.q), rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(nu[:3], quat_to_rot(est.q).T @ est.x[:, 1], rtol=1e-13, atol=1e-15)
        np.testing.assert_array_equal(nu[3:], est.omega)


def test_imu_input_checks_in_one_compiled_call_agree_with_the_step_by_step_checks(monkeypatch):
    """update_imu's fused input check (estimation_kernels.imu_sample_ok) accepts and refuses exactly what
    the one-by-one checks do, with the same error, and leaves the same state."""
    import math

    import autopilot.estimation.navigation as est_mod
    from autopilot.estimation.navigation import IMU_ACCEL_MAX, IMU_GYRO_MAX, NavigationEstimator

    rng = np.random.default_rng(15)
    good = [0.0, 0.3, -9.8]
    bad_values = [math.nan, math.inf, -math.inf, 1.01 * IMU_ACCEL_MAX, -1.01 * IMU_GYRO_MAX, 1e300]
    cases = []
    for k in range(600):
        acc = list(rng.normal(0, 2, 3) + np.array([0, 0, -9.8]))
        gyr = list(rng.normal(0, 0.3, 3))
        mag = list(rng.normal(0, 0.3, 3)) if k % 3 else None
        j = k % 10
        if j == 1:
            acc[k % 3] = bad_values[k % len(bad_values)]
        elif j == 2:
            gyr[k % 3] = bad_values[(k + 1) % len(bad_values)]
        elif j == 3 and mag is not None:
            mag[k % 3] = math.nan
        elif j == 4:
            acc = acc[:2]  # wrong length
        elif j == 5:
            gyr = ["a", 0, 0]  # not numbers
        elif j == 6:
            acc[0], gyr = math.nan, [0.0, 0.0]  # two problems: the first one is named
        elif j == 7:
            acc = np.array(acc, dtype=np.float32)  # other array types
        cases.append((0.004 * k, acc, gyr, mag))
    fast, ref = NavigationEstimator(), NavigationEstimator()
    for t, acc, gyr, mag in cases:
        outcomes = []
        for est, fused in ((fast, True), (ref, False)):
            with monkeypatch.context() as m:
                if not fused:
                    m.setattr(est_mod, "imu_sample_ok", lambda *a: False)  # the step-by-step path only
                try:
                    est.update_imu(t, acc, gyr, mag)
                    outcomes.append("ok")
                except ValueError as e:
                    outcomes.append(str(e))
        assert outcomes[0] == outcomes[1], (t, acc, gyr, mag)
        np.testing.assert_array_equal(fast.q, ref.q)
        np.testing.assert_array_equal(fast.x, ref.x)
    assert fast.attitude_init and fast.update_imu(1.0, good, [0, 0, 0]) is None


def test_update_imu_without_copies_leaves_the_callers_arrays_alone():
    from autopilot.estimation.navigation import NavigationEstimator

    a, b = NavigationEstimator(), NavigationEstimator()
    rng = np.random.default_rng(4)
    for k in range(200):
        acc = np.array([0.0, 0.0, -9.8]) + rng.normal(0, 0.05, 3)
        gyr = rng.normal(0, 0.01, 3)
        mag = np.array([0.13, 0.01, 0.5]) if k % 5 == 0 else None
        kept = (acc.copy(), gyr.copy())
        a.update_imu(0.004 * k, acc, gyr, mag)
        b.update_imu(0.004 * k, list(acc), list(gyr), None if mag is None else list(mag))  # copied path
        np.testing.assert_array_equal(acc, kept[0])
        np.testing.assert_array_equal(gyr, kept[1])
        assert a.omega is not gyr
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)


def _state(est):
    return [est.q, est.gyro_bias, est.omega, est.x, est.P]


def test_update_imu_fast_path_equals_the_general_path():
    """Arrays (the fused compiled call) and lists (the general path, fresh copies) give the same state."""
    from autopilot.estimation.navigation import NavigationEstimator

    fast, slow = NavigationEstimator(k_mag=0.3), NavigationEstimator(k_mag=0.3)
    for t, acc, gyr, mag in imu_stream(600):
        fast.update_imu(t, acc, gyr, mag)
        slow.update_imu(t, list(acc), list(gyr), None if mag is None else list(mag))
        if t > 0.2 and t < 0.21:  # a fix and a depth in between, on both
            for e in (fast, slow):
                e.update_navfix(t, np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.0, 0.0]))
                e.update_pressure(t, 101325.0 + 997.0 * 9.80665 * 3.0)
    for a, b in zip(_state(fast), _state(slow), strict=True):
        assert same_bits(a, b)
    assert fast.t_now == slow.t_now and fast.t_last == slow.t_last


def test_refused_imu_sample_changes_nothing_and_names_the_problem():
    from autopilot.estimation.navigation import NavigationEstimator

    est = NavigationEstimator()
    for t, acc, gyr, mag in imu_stream(50):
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
        assert (a == b) if isinstance(a, dict | float) else same_bits(a, b)


def test_gains_set_after_construction_reach_the_compiled_step():
    """k_p .. declination live in the packed array of the compiled step: a GCS change (app.py sets
    declination) acts on the next sample as a constructor argument would."""
    from autopilot.estimation.navigation import NavigationEstimator

    changed, built = NavigationEstimator(), NavigationEstimator(k_p=0.9, k_mag=0.5, mag_declination_rad=0.2)
    changed.k_p, changed.k_mag, changed.declination = 0.9, 0.5, 0.2
    assert (changed.k_p, changed.k_mag, changed.declination) == (0.9, 0.5, 0.2)
    for t, acc, gyr, mag in imu_stream(300, seed=9):
        changed.update_imu(t, acc, gyr, mag)
        built.update_imu(t, acc, gyr, mag)
    for a, b in zip(_state(changed), _state(built), strict=True):
        assert same_bits(a, b)


def _fixed_estimators():
    from autopilot.estimation.navigation import NavigationEstimator

    ests = [NavigationEstimator(k_quat=0.5), NavigationEstimator(k_quat=0.5)]
    for e in ests:
        for t, acc, gyr, mag in imu_stream(100):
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
        assert same_bits(a, b)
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
        assert (a == b) if isinstance(a, dict) else same_bits(a, b)
