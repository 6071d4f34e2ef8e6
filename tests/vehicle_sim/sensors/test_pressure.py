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
