"""vehicle_sim.sensors.navfix: the compiled fix (vectors and attitude) against the Python and numpy forms it
replaced, bit for bit, and the attitude against scipy's rotation product."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.frames import quat_mul4, quat_unit4


def _quat_perturb_py(q_wxyz, dtheta) -> np.ndarray:
    """The Python form of the attitude error (the oracle): q (x) exp(dtheta / 2), q normalised first, w >= 0;
    sin(ang/2)/ang with its series near 0."""
    w, x, y, z = quat_unit4(*(float(v) for v in q_wxyz))
    d0, d1, d2 = (float(v) for v in dtheta)
    ang = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    k = 0.5 - ang * ang / 48.0 + ang**4 / 3840.0 if ang <= 1e-3 else math.sin(ang / 2) / ang
    out = np.array(quat_mul4(w, x, y, z, math.cos(ang / 2), k * d0, k * d1, k * d2))
    return -out if out[0] < 0.0 else out


def test_navfix_vectors_equal_the_numpy_form_and_its_attitude_the_rotation_product():
    """Compiled fix: vectors bit for bit the numpy sums of the same draws, the attitude the Python form's
    bits and q R(std z) (scipy, to round-off) with w >= 0; the samples own their arrays."""
    from scipy.spatial.transform import Rotation

    from common.frames import euler_to_quat
    from vehicle_sim.sensors.navfix import NavFix, NavFixSpec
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
        assert got.q_wxyz.tobytes() == _quat_perturb_py(list(q), list(dtheta)).tobytes()
        x, y, zq, w = (Rotation.from_quat([*q[1:], q[0]]) * Rotation.from_rotvec(dtheta)).as_quat()
        want = np.array([w, x, y, zq]) * (1.0 if w >= 0 else -1.0)
        np.testing.assert_allclose(got.q_wxyz, want, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(got.position_std, std)
        kept.append(got)
    kept[0].position_std[:] = 0.0  # one sample's array: the next samples' are their own
    np.testing.assert_array_equal(fix.sample(tr).position_std, std)


def test_compiled_attitude_error_equals_the_python_form_bit_for_bit():
    """quat_perturb4 (compiled: sqrt, sin, cos and pow of libm as Python's math and **) against the Python
    form on random quaternions (not normalised) and rotation vectors of every size, both branches of
    sin(ang/2)/ang (ang <= 1e-3 and above, and exactly 1e-3), zero, signed zeros, w < 0, and NaN; a zero
    quaternion divides by zero in both."""
    from vehicle_sim.sensors.navfix import quat_perturb4

    rng = np.random.default_rng(11)
    cases = []
    for _ in range(40000):
        q = rng.normal(0.0, 1.0, 4) * rng.choice((1e-3, 1.0, 7.0))
        d = rng.normal(0.0, 1.0, 3) * 10.0 ** rng.uniform(-9, 0.5)  # across the series' border at 1e-3
        cases.append((q, d))
    edges = (
        np.zeros(3), np.array([1e-3, 0.0, 0.0]), np.array([-0.0, 0.0, -0.0]), np.array([math.nan, 0.0, 0.0]),
        np.array([0.0, 1e-3 * (1 + 2**-52), 0.0]), np.array([3.0, -2.0, 1.0]),
    )  # fmt: skip
    for d in edges:
        for q in (np.array([1.0, 0, 0, 0]), np.array([-0.5, 0.5, -0.5, 0.5]), np.array([-0.0, 1.0, 0, 0])):
            cases.append((q, d))
    cases.append((np.array([1.0, math.nan, 0.0, 0.0]), np.array([0.01, 0.0, 0.0])))
    for q, d in cases:
        got = np.array(quat_perturb4(*(float(c) for c in q), *(float(c) for c in d)))
        assert got.tobytes() == _quat_perturb_py(q, d).tobytes(), (q, d)
    with pytest.raises(ZeroDivisionError):
        quat_perturb4(0.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0)
    with pytest.raises(ZeroDivisionError):
        _quat_perturb_py(np.zeros(4), np.array([0.1, 0.0, 0.0]))
