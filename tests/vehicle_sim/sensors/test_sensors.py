"""Sensor models: gravity in the IMU, pressure <-> depth, noise levels, rates, GPS at the surface, seeds,
slotted sample records."""

from __future__ import annotations

import dataclasses
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from common.frames import euler_to_quat
from vehicle_sim.sensors.gps import Gps, GpsSpec
from vehicle_sim.sensors.imu import Imu, ImuSpec
from vehicle_sim.sensors.navfix import NavFix, NavFixSpec
from vehicle_sim.sensors.pressure import (
    ATMOSPHERE_PA,
    G_STANDARD,
    RHO_FRESH,
    RHO_SALT,
    PressureSensor,
    PressureSpec,
    depth_from_pressure,
    pressure_from_depth,
)
from vehicle_sim.sensors.suite import RateGate, SensorConfig, SensorSuite
from vehicle_sim.sensors.truth import Truth


def at_rest(t: float = 0.0, depth: float = 1.0, psi: float = 0.0, g: float = G_STANDARD) -> Truth:
    return Truth(
        t, np.array([0.0, 0.0, depth]), euler_to_quat(0.0, 0.0, psi), np.zeros(6), np.array([0.0, 0.0, -g])
    )


def rng(seed: int = 1) -> np.random.Generator:
    return np.random.default_rng(seed)


def test_imu_at_rest_reads_minus_g_on_z_within_noise():
    spec = ImuSpec()
    imu = Imu(spec, rng())
    acc = np.array([imu.sample(at_rest(k / spec.rate_hz)).accel for k in range(500)])
    # every sample within 5 sigma of the noise (bias random walk over 2 s is far smaller)
    assert np.all(np.abs(acc - [0.0, 0.0, -G_STANDARD]) < 5 * spec.accel_noise_std)
    assert abs(acc[:, 2].mean() + G_STANDARD) < 4 * spec.accel_noise_std / np.sqrt(len(acc))


def test_imu_noise_std_matches_spec_within_10_percent():
    spec = replace(ImuSpec(), accel_bias_rw=0.0, gyro_bias_rw=0.0, mag_bias_rw=0.0)
    imu = Imu(spec, rng(2))
    s = [imu.sample(at_rest(k * 0.004)) for k in range(8000)]
    acc = np.array([x.accel for x in s])
    gyro = np.array([x.gyro for x in s])
    mag = np.array([x.mag for x in s])
    for data, want in ((acc, spec.accel_noise_std), (gyro, spec.gyro_noise_std), (mag, spec.mag_noise_std)):
        got = data.std(axis=0)
        assert np.all(np.abs(got / want - 1.0) < 0.10), (got, want)


def test_imu_bias_random_walk_increments_match_spec():
    spec = replace(ImuSpec(), gyro_bias_rw=1e-3)
    imu = Imu(spec, rng(3))
    dt = 0.004
    biases = []
    for k in range(6000):
        imu.sample(at_rest(k * dt))
        biases.append(imu.gyro_bias.copy())
    inc = np.diff(np.array(biases), axis=0)
    got = inc.std(axis=0)
    want = spec.gyro_bias_rw * np.sqrt(dt)
    assert np.all(np.abs(got / want - 1.0) < 0.10), (got, want)


def test_magnetometer_rotates_earth_field_into_body():
    spec = replace(ImuSpec(), mag_noise_std=0.0, accel_noise_std=0.0, gyro_noise_std=0.0)
    bn, be, bd = spec.earth_field_ned_gauss
    m0 = Imu(spec, rng()).sample(at_rest(psi=0.0)).mag
    m90 = Imu(spec, rng()).sample(at_rest(psi=np.pi / 2)).mag
    np.testing.assert_allclose(m0, [bn, be, bd], atol=1e-12)
    # heading east: body x looks east, body y looks south
    np.testing.assert_allclose(m90, [be, -bn, bd], atol=1e-12)


@pytest.mark.parametrize("rho", [RHO_FRESH, RHO_SALT])
def test_pressure_to_depth_inversion_within_2_mm(rho):
    spec = replace(PressureSpec(), rho_kg_m3=rho, noise_std_pa=0.0)
    sensor = PressureSensor(spec, rng())
    for depth in np.linspace(0.0, 30.0, 301) + 0.00037:
        p = sensor.sample(at_rest(depth=depth)).abs_pressure_pa
        d = depth_from_pressure(p, rho, spec.g, spec.atmosphere_pa)
        assert abs(d - depth) <= 0.001 + 1e-9  # quantised to 2 mm: at most half a step off


def test_pressure_with_default_noise_averages_to_depth_within_2_mm():
    spec = PressureSpec()
    sensor = PressureSensor(spec, rng(4))
    ps = [sensor.sample(at_rest(depth=5.0)).abs_pressure_pa for _ in range(400)]
    d = depth_from_pressure(float(np.mean(ps)), spec.rho_kg_m3, spec.g, spec.atmosphere_pa)
    assert abs(d - 5.0) < 0.002


def test_pressure_noise_std_matches_spec_and_output_is_quantised():
    spec = PressureSpec()
    sensor = PressureSensor(spec, rng(5))
    ps = np.array([sensor.sample(at_rest(depth=3.0)).abs_pressure_pa for _ in range(8000)])
    steps = (ps - spec.atmosphere_pa) / spec.step_pa
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    want = np.sqrt(spec.noise_std_pa**2 + spec.step_pa**2 / 12.0)  # noise plus quantisation
    assert abs(ps.std() / want - 1.0) < 0.10


def test_pressure_is_hydrostatic_and_atmospheric_above_water():
    assert pressure_from_depth(10.0, RHO_SALT) == pytest.approx(ATMOSPHERE_PA + RHO_SALT * G_STANDARD * 10.0)
    assert pressure_from_depth(-0.5, RHO_FRESH) == ATMOSPHERE_PA
    spec = replace(PressureSpec(), noise_std_pa=0.0)
    assert PressureSensor(spec, rng()).sample(at_rest(depth=-0.3)).abs_pressure_pa == ATMOSPHERE_PA


def test_navfix_noise_matches_spec():
    spec = NavFixSpec()
    fix = NavFix(spec, rng(6))
    truth = Truth(
        0.0,
        np.array([10.0, -3.0, 4.0]),
        euler_to_quat(0.1, -0.2, 1.0),
        np.array([0.3, 0.0, 0.1, 0.0, 0.0, 0.05]),
        np.array([0.0, 0.0, -G_STANDARD]),
    )
    s = [fix.sample(truth) for _ in range(6000)]
    pos = np.array([x.position_ned for x in s])
    vel = np.array([x.velocity_body for x in s])
    np.testing.assert_allclose(pos.mean(axis=0), truth.p_ned, atol=0.01)
    assert np.all(np.abs(pos.std(axis=0) / np.array(spec.position_noise_std_m) - 1) < 0.10)
    assert np.all(np.abs(vel.std(axis=0) / spec.velocity_noise_std_m_s - 1) < 0.10)
    q = np.array([x.q_wxyz for x in s])
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    assert np.all(np.abs(q.mean(axis=0) - truth.q_wxyz) < 0.01)


def test_gps_only_at_the_surface():
    gps = Gps(GpsSpec(), rng())
    assert gps.sample(at_rest(depth=1.0)) is None
    assert gps.sample(at_rest(depth=0.25)) is None
    fix = gps.sample(at_rest(depth=0.05))
    assert fix is not None and np.all(np.isfinite(fix.position_ned))


def test_rate_gates_give_the_configured_rates_on_the_imu_tick():
    suite = SensorSuite(SensorConfig(), seed=0)
    counts = {"imu": 0, "pressure": 0, "navfix": 0, "gps": 0, "mag": 0}
    period = suite.base_period_us
    assert period == 4000
    for k in range(250 * 2):  # 2 s at 250 Hz, at the surface so GPS is available
        f = suite.sample(k * period, at_rest(k * period * 1e-6, depth=0.0))
        for name in ("imu", "pressure", "navfix", "gps"):
            counts[name] += getattr(f, name) is not None
        counts["mag"] += f.imu is not None and f.imu.mag_fresh
    assert counts == {"imu": 500, "pressure": 100, "navfix": 20, "gps": 10, "mag": 100}


def test_rate_gate_skips_missed_slots_without_burst():
    g = RateGate(100.0)
    assert g.due(0) and not g.due(5000) and g.due(10000)
    assert g.due(55000)  # late: fires once ...
    assert not g.due(56000)  # ... and does not catch up with a burst
    assert g.due(60000)
    with pytest.raises(ValueError):
        RateGate(0.0)
    with pytest.raises(ValueError):
        RateGate(float("nan"))


def test_same_seed_same_noise_other_seed_other_noise():
    def run(seed):
        suite = SensorSuite(seed=seed)
        return np.array([suite.sample(k * 4000, at_rest(k * 0.004)).imu.accel for k in range(50)])

    np.testing.assert_array_equal(run(7), run(7))
    assert not np.array_equal(run(7), run(8))


def test_config_from_vehicle_flat_keys():
    cfg, ignored = SensorConfig.from_dict(
        {
            "imu_rate_hz": 200.0,
            "pressure_noise_pa": 5.0,
            "navfix_pos_noise_m": 0.1,
            "whatever": 1,
            "gps": {"rate_hz": 2.0, "nope": 3},
        },
        rho_kg_m3=RHO_SALT,
    )
    assert cfg.imu.rate_hz == 200.0
    assert cfg.pressure.noise_std_pa == 5.0 and cfg.pressure.rho_kg_m3 == RHO_SALT
    assert cfg.navfix.position_noise_std_m == (0.1, 0.1, 0.1)
    assert cfg.gps.rate_hz == 2.0
    assert sorted(ignored) == ["gps.nope", "whatever"]


def test_rotation_matrix_matches_scipy():
    r = np.random.default_rng(9)
    for _ in range(20):
        phi, theta, psi = r.uniform(-3, 3, 3)
        t = Truth(0.0, np.zeros(3), euler_to_quat(phi, theta, psi), np.zeros(6), np.zeros(3))
        w, x, y, z = t.q_wxyz
        np.testing.assert_allclose(t.r_nb, Rotation.from_quat([x, y, z, w]).as_matrix(), atol=1e-12)


def test_sample_records_are_slotted_dataclasses():
    from vehicle_sim.sensors.imu import ImuSample
    from vehicle_sim.sensors.pressure import PressureSample
    from vehicle_sim.sensors.suite import SensorFrame
    from vehicle_sim.sensors.truth import Truth

    a, q, nu = np.arange(3.0), np.array([1.0, 0, 0, 0]), np.arange(6.0)
    records = [Truth(1.0, a, q, nu, a), ImuSample(1.0, a, a, a, False, True), PressureSample(1.0, 1e5, 15.0),
               SensorFrame(4000)]  # fmt: skip
    for r in records:
        assert not hasattr(r, "__dict__")  # slots: cheap to build once per tick
    assert records[0].q_wxyz is q and records[1].mag_fresh is False and records[3].imu is None
    assert dataclasses.replace(records[3], imu=records[1]).imu is records[1]
