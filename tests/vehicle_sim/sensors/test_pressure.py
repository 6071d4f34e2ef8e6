"""vehicle_sim.sensors.pressure: the noise drawn from the block stream equals two scalar draws per sample."""

from __future__ import annotations

import numpy as np


def test_sensor_suite_noise_equals_drawing_per_sample_from_the_spawned_streams():
    """Pressure noise drawn from the block stream equals two scalar draws per sample from its Generator."""
    from vehicle_sim.sensors.pressure import PressureSensor, PressureSpec
    from vehicle_sim.sensors.truth import Truth

    spec = PressureSpec(resolution_m=0.0)
    sensor = PressureSensor(spec, np.random.default_rng(3))
    ref = np.random.default_rng(3)
    for k in range(1200):  # beyond one block
        p_ned = np.array([0.0, 0.0, 1.0 + 0.01 * k])
        tr = Truth(0.02 * k, p_ned, np.array([1.0, 0, 0, 0]), np.zeros(6), np.zeros(3))
        s = sensor.sample(tr)
        p = spec.pressure_at(tr.depth_m) + spec.noise_std_pa * float(ref.standard_normal())
        temp = spec.temperature_c + spec.temperature_noise_std_c * float(ref.standard_normal())
        assert (s.abs_pressure_pa, s.temperature_c) == (p, temp)


def _depths():
    rng = np.random.default_rng(5)
    return [0.0, -0.0, -1.0, 1e-300, 0.3, 2.0, 99.9, 1e6, 1e300, np.nan, *rng.uniform(-2.0, 60.0, 300)]


def test_the_compiled_water_sample_is_the_sensor_s_sample_bit_for_bit():
    """water_sample on kernel_state's numbers against PressureSensor.sample_v (its reference), the same draws:
    depths above, at and below the surface, tiny, huge and NaN; with the quantum and without."""
    from vehicle_sim.sensors.pressure import PressureSensor, PressureSpec, water_sample

    for spec in (
        PressureSpec(),
        PressureSpec(resolution_m=0.0),
        PressureSpec(rho_kg_m3=1025.0, noise_std_pa=3.0),
    ):
        plain = PressureSensor(spec, np.random.default_rng(11))
        fused = PressureSensor(spec, np.random.default_rng(11))
        prm, draws = fused.kernel_state()
        out = np.empty(2)
        for d in _depths():
            v = np.zeros(16)
            v[2], v[3] = d, 1.0
            s = plain.sample_v(0.5, v)
            z, k = draws.ahead(2)
            assert water_sample(z, k, d, prm, out)
            draws.skip_to(k + 2)
            assert out.tobytes() == np.array([s.abs_pressure_pa, s.temperature_c]).tobytes(), d


def test_a_quotient_the_sensor_raises_for_is_refused():
    """An infinite depth: sample_v's round() raises; water_sample says False and writes nothing."""
    import pytest

    from vehicle_sim.sensors.pressure import PressureSensor, PressureSpec, water_sample

    sensor = PressureSensor(PressureSpec(), np.random.default_rng(1))
    v = np.zeros(16)
    v[2] = np.inf
    with pytest.raises(OverflowError):
        sensor.sample_v(0.0, v)
    prm, _ = sensor.kernel_state()
    out = np.full(2, 7.0)
    assert not water_sample(np.zeros(2), 0, np.inf, prm, out) and (out == 7.0).all()
    # not the usual sensor: no numbers for a kernel
    assert PressureSensor(PressureSpec(medium="air"), np.random.default_rng(1)).kernel_state()[0] is None
    assert (
        PressureSensor(PressureSpec(position_body_m=(0, 0, 0.1)), np.random.default_rng(1)).kernel_state()[0]
        is None
    )
