"""vehicle_sim.sensors.navfix: the compiled fix vectors against their numpy form and the attitude against
scipy's rotation product."""

from __future__ import annotations

import numpy as np


def test_navfix_vectors_equal_the_numpy_form_and_its_attitude_the_rotation_product():
    """Compiled fix vectors: bit for bit the numpy sums of the same draws; the attitude is q R(std z) (scipy,
    to round-off) with w >= 0; the samples own their arrays."""
    from scipy.spatial.transform import Rotation

    from common.frames import euler_to_quat
    from vehicle_sim.sensors.navfix import NavFix, NavFixSpec, _quat_perturb
    from vehicle_sim.sensors.truth import Truth

    spec = NavFixSpec(position_noise_std_m=(0.05, 0.07, 0.02), attitude_noise_std_rad=0.3)
    fix = NavFix(spec, np.random.default_rng(5))
    ref = np.random.default_rng(5)
    kept = []
    for k in range(300):  # beyond one block of draws
        q = euler_to_quat(0.1 * k, -0.2, 0.3 * k)
        tr = Truth(0.1 * k, np.array([1.0, -2.0, 0.5 * k]), q, np.linspace(-1, 1, 6) * k, np.zeros(3))
        got = fix.sample(tr)
        z = ref.standard_normal(12)
        std = np.asarray(spec.position_noise_std_m)
        np.testing.assert_array_equal(got.position_ned, tr.p_ned + std * z[0:3])
        np.testing.assert_array_equal(got.velocity_body, tr.nu[:3] + spec.velocity_noise_std_m_s * z[3:6])
        np.testing.assert_array_equal(got.rates_body, tr.nu[3:6] + spec.rate_noise_std_rad_s * z[6:9])
        dtheta = spec.attitude_noise_std_rad * z[9:12]
        np.testing.assert_array_equal(got.q_wxyz, _quat_perturb(list(q), list(dtheta)))
        x, y, zq, w = (Rotation.from_quat([*q[1:], q[0]]) * Rotation.from_rotvec(dtheta)).as_quat()
        want = np.array([w, x, y, zq]) * (1.0 if w >= 0 else -1.0)
        np.testing.assert_allclose(got.q_wxyz, want, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(got.position_std, std)
        kept.append(got)
    kept[0].position_std[:] = 0.0  # one sample's array: the next samples' are their own
    np.testing.assert_array_equal(fix.sample(tr).position_std, std)
