"""The compiled IMU step (autopilot.estimation.kernels.imu_step, on the estimator's state array) against a
plain numpy statement of the same equations (Mahony attitude + bias, per-axis Kalman prediction)."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np

from autopilot.estimation import kernels as K
from common.frames import quat_mul, quat_to_rot

G = 9.80665


def imu_step(q, bias, omega, x, p, acc, gyr, mag, has_mag, dt, g, k_p, k_i, k_mag, decl, q_acc, q_bias):
    """K.imu_step on a state array holding these arrays and gains; the arrays updated in place from it."""
    st = np.zeros(K.N_STATE)
    parts = ((K.S_Q, q), (K.S_BIAS, bias), (K.S_OMEGA, omega), (K.S_X, x), (K.S_P, p))
    for at, a in parts:
        st[at : at + a.size] = a.reshape(-1)
    st[K.S_PAR : K.S_PAR + 7] = (g, k_p, k_i, k_mag, decl, q_acc, q_bias)
    K.imu_step(st, acc, gyr, mag, has_mag, dt)
    for at, a in parts:
        a[...] = st[at : at + a.size].reshape(a.shape)


def _reference(q, bias, x, p, acc, gyr, mag, dt, k_p=0.5, k_i=0.02, k_mag=0.3, decl=0.1, qa=0.0025, qb=1e-6):
    r = quat_to_rot(q)
    w_mes = np.zeros(3)
    na = np.linalg.norm(acc)
    if abs(na - G) < 1.5:
        w_mes += k_p * np.cross(-acc / na, r.T @ np.array([0.0, 0.0, 1.0]))
    if mag is not None:
        m_e = r @ mag
        dpsi = (math.atan2(m_e[1], m_e[0]) - decl + math.pi) % (2 * math.pi) - math.pi
        w_mes += r.T @ np.array([0.0, 0.0, -k_mag * dpsi])
    bias = np.clip(bias - k_i * w_mes * dt, -0.1, 0.1)
    omega = gyr - bias
    w = omega + w_mes
    ang = np.linalg.norm(w) * dt
    axis = w / np.linalg.norm(w)
    q = quat_mul(q, np.concatenate(([math.cos(ang / 2)], math.sin(ang / 2) * axis)))
    q = q / np.linalg.norm(q)
    a = quat_to_rot(q) @ acc + np.array([0.0, 0.0, G])
    x = x.copy()
    for i in range(3):
        u = a[i] - x[i, 2]
        x[i, 0] += x[i, 1] * dt + 0.5 * u * dt * dt
        x[i, 1] += u * dt
    f = np.array([[1.0, dt, -0.5 * dt * dt], [0.0, 1.0, -dt], [0.0, 0.0, 1.0]])
    qm = np.array(
        [[qa * dt**3 / 3, qa * dt**2 / 2, 0.0], [qa * dt**2 / 2, qa * dt, 0.0], [0.0, 0.0, qb * dt]]
    )
    return q, bias, omega, x, f @ p @ f.T + qm


def test_imu_step_matches_numpy_reference():
    rng = np.random.default_rng(3)
    for trial in range(40):
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        bias = 0.05 * rng.standard_normal(3)
        x = rng.standard_normal((3, 3))
        a = rng.standard_normal((3, 3, 3))
        p = a @ a.transpose(0, 2, 1) + np.eye(3)
        acc = quat_to_rot(q).T @ np.array([0.0, 0.0, -G]) + 0.3 * rng.standard_normal(3)
        if trial % 5 == 0:
            acc *= 2.0  # outside the 1.5 m/s^2 gate: no accelerometer correction
        gyr = 0.2 * rng.standard_normal(3)
        mag = rng.standard_normal(3) if trial % 2 else None
        dt = 0.004 * (1 + trial % 3)
        want = _reference(q, bias, x, p, acc, gyr, mag, dt)
        got = [q.copy(), bias.copy(), np.zeros(3), x.copy(), p.copy()]
        imu_step(
            *got, acc, gyr, np.zeros(3) if mag is None else mag, mag is not None, dt, G,
            0.5, 0.02, 0.3, 0.1, 0.0025, 1e-6,
        )  # fmt: skip
        for g, w, name in zip(got, want, ("q", "bias", "omega", "x", "P")):
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12, err_msg=f"{name} (trial {trial})")


def test_bias_is_clipped_and_level_rest_keeps_attitude():
    x, p, omega = np.zeros((3, 3)), np.tile(np.eye(3), (3, 1, 1)), np.zeros(3)
    # level and at rest with a zero bias: no correction, no rotation, the bias stays
    q, bias = np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3)
    args = (np.zeros(3), False, 0.004, G, 0.5, 0.02, 0.0, 0.0, 0.0, 0.0)
    imu_step(q, bias, omega, x, p, np.array([0.0, 0.0, -G]), np.zeros(3), *args)
    np.testing.assert_allclose(q, [1.0, 0.0, 0.0, 0.0], atol=1e-15)
    assert np.all(bias == 0.0)
    # tilted accelerometer and a huge k_i: the bias is pushed against its 0.1 rad/s clip
    big = (np.zeros(3), False, 0.004, G, 0.5, 1e6, 0.0, 0.0, 0.0, 0.0)
    imu_step(q, bias, omega, x, p, np.array([3.0, -3.0, -9.0]), np.zeros(3), *big)
    assert np.max(np.abs(bias)) == 0.1


def test_the_frames_wrappers_the_loop_calls_are_warmed():
    """common.frames.warm_up (run by the estimator's) covers the scalar kernels behind quat_to_rot and
    rot_nb (the estimator's attitude start, the GCS telemetry): in a fresh interpreter, as the autopilot's,
    their first call loads no signature (numba's first call of a signature costs ms inside the loop)."""
    code = (
        "import numpy as np\n"
        "from autopilot.estimation.navigation import NavigationEstimator\n"
        "from common import frames\n"
        "NavigationEstimator()\n"
        "n = (len(frames.quat_rot9.signatures), len(frames.euler_rot9.signatures))\n"
        "frames.quat_to_rot(np.array([1.0, 0.0, 0.0, 0.0]))\n"
        "frames.rot_nb(0.1, 0.2, 0.3)\n"
        "print(n, (len(frames.quat_rot9.signatures), len(frames.euler_rot9.signatures)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.split() == ["(1,", "1)", "(1,", "1)"], out.stdout + out.stderr
