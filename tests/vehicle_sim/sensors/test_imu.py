"""vehicle_sim.sensors.imu: the compiled IMU arithmetic against its numpy form, and the field rotation's
product against numpy's."""

from __future__ import annotations

import numpy as np


def test_compiled_imu_arithmetic_equals_numpy_form():
    from common.frames import euler_to_quat
    from vehicle_sim.sensors.imu import Imu, ImuSpec
    from vehicle_sim.sensors.truth import Truth

    spec = ImuSpec(accel_bias_rw=4e-4, gyro_bias_rw=4e-5, mag_bias_rw=1e-4, accel_bias0_std=0.01)
    fast = Imu(spec, np.random.default_rng(1))
    z_rng = np.random.default_rng(1)  # the same stream, drawn by hand below
    ba = spec.accel_bias0_std * z_rng.standard_normal(3)
    bg = spec.gyro_bias0_std * z_rng.standard_normal(3)
    bm = np.zeros(3)
    t_prev = None
    for k in range(100):
        t = 0.004 * k
        tr = Truth(
            t, np.zeros(3), euler_to_quat(0.1, -0.2, 0.3 * k), np.arange(6) * 0.1, np.array([0, 0.1, -9.8])
        )
        with_mag = k % 5 == 0
        got = fast.sample(tr, with_mag)
        dt = 0.0 if t_prev is None else t - t_prev
        t_prev = t
        walks = [(ba, spec.accel_bias_rw), (bg, spec.gyro_bias_rw), (bm, spec.mag_bias_rw)] if dt > 0 else []
        z = z_rng.standard_normal(3 * len(walks) + (9 if with_mag else 6))
        j = 0
        for b, sig in walks:
            b += sig * np.sqrt(dt) * z[j : j + 3]
            j += 3
        np.testing.assert_array_equal(
            got.accel, tr.specific_force_body + ba + spec.accel_noise_std * z[j : j + 3]
        )
        np.testing.assert_array_equal(got.gyro, tr.nu[3:6] + bg + spec.gyro_noise_std * z[j + 3 : j + 6])
        np.testing.assert_array_equal(fast.mag_bias, bm)
        if with_mag:  # numpy's product, then bias and noise; the samples between repeat it
            mag = tr.r_nb.T @ fast._field_ned + bm + spec.mag_noise_std * z[j + 6 : j + 9]
        np.testing.assert_array_equal(got.mag, mag)
        assert got.mag_fresh is with_mag and got.t_s == t


def test_field_times_rotation_is_numpys_transposed_product_bit_for_bit():
    """Imu.sample takes m_ned.dot(R) (Imu.mag_body) for R.T @ m_ned (the same BLAS call, a third of the
    cost): equal bits, checked on many rotations and vectors (another kernel or order would differ in most of
    them), and Imu.mag_body's own answer."""
    from vehicle_sim.sensors.imu import Imu, ImuSpec
    from vehicle_sim.sensors.truth import Truth

    rng = np.random.default_rng(11)
    for k in range(20000):
        q = rng.standard_normal(4)
        r = Truth(0.0, np.zeros(3), q / np.linalg.norm(q), np.zeros(6), np.zeros(3)).r_nb
        f = np.array([0.134, 0.008, 0.505]) if k % 2 else rng.standard_normal(3)
        assert (f @ r).tobytes() == (r.T @ f).tobytes() == f.dot(r).tobytes()
    imu = Imu(ImuSpec(), np.random.default_rng(0))
    for _ in range(2000):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        r = Truth(0.0, np.zeros(3), q, np.zeros(6), np.zeros(3)).r_nb
        assert imu.mag_body(q).tobytes() == (r.T @ imu._field_ned).tobytes()
