"""vehicle_sim.sensors.truth: Truth.r_nb is the quaternion rotation formula."""

from __future__ import annotations

import numpy as np


def test_truth_r_nb_equals_the_quaternion_formula():
    from common.frames import euler_to_quat
    from vehicle_sim.sensors.truth import Truth

    for k in range(50):
        q = euler_to_quat(0.1 * k, -0.05 * k, 0.3 * k) * (1.0 + 1e-3 * k)  # not normalised either
        w, x, y, z = (float(v) for v in q)
        ref = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])  # fmt: skip
        tr = Truth(0.0, np.zeros(3), q, np.zeros(6), np.zeros(3))
        np.testing.assert_array_equal(tr.r_nb, ref)
        np.testing.assert_array_equal(Truth(0.0, np.zeros(3), list(q), np.zeros(6), np.zeros(3)).r_nb, ref)
