"""vehicle_sim.sensors.suite: the IMU-only tick gives the frames of asking every rate gate."""

from __future__ import annotations

import dataclasses

import numpy as np


def test_sensor_suite_usual_tick_shortcut_gives_the_frames_of_asking_every_gate():
    """The IMU-only shortcut (no slower gate asked before its time) gives the frames of asking every gate
    each tick, also on irregular and coarse ticks."""
    from vehicle_sim.sensors.suite import SensorSuite
    from vehicle_sim.sensors.truth import Truth

    fast, ref = SensorSuite(seed=4), SensorSuite(seed=4)
    gates = ref._g
    rng = np.random.default_rng(0)
    t_us = 0
    for k in range(3000):
        t_us += 4000 if k % 97 else int(rng.integers(1, 60000))  # mostly the IMU tick, now and then not
        tr = Truth(t_us * 1e-6, np.array([0.0, 0.0, 0.1 + 1e-4 * k]), np.array([1.0, 0, 0, 0]), np.zeros(6),
                   np.array([0.0, 0.0, -9.8]))  # fmt: skip
        got = fast.sample(t_us, tr)
        due = [g.due(t_us) for g in gates]  # every gate asked, every tick
        want_imu = ref.imu.sample(tr, due[1]) if due[0] else None
        want = (
            want_imu,
            ref.pressure.sample(tr) if due[2] else None,
            ref.navfix.sample(tr) if due[3] else None,
            ref.gps.sample(tr) if due[4] else None,
        )
        for a, b in zip((got.imu, got.pressure, got.navfix, got.gps), want):
            assert (a is None) == (b is None)
            if a is not None:
                for f in dataclasses.fields(a):
                    np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name))
