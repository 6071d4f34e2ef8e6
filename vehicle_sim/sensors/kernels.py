"""Compiled arithmetic of vehicle_sim.sensors.suite.Imu.sample (numba): bias random walks and the noisy
outputs and
the magnetometer output.

The same operations, in the same order, as the numpy form (so the same numbers: tests/unit/test_sensors.py
and tests/unit/test_fast_paths.py); one call instead of ~10 small-array numpy operations per IMU sample.
Units: m/s^2, rad/s, gauss, body FRD; z are the standard normal draws of the sample in draw order.
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, fastmath=False)
def imu_arith(z, k0, sq, sig, bias, sf, w, std_a, std_g, acc, gyr) -> int:
    """Walk the biases (rows of bias: accel, gyro, mag; in place) by sig[i] * sq * z for the walks that are
    on (sig[i] > 0, in this order; sq = sqrt(dt), 0 for no walk), then acc = sf + b_a + std_a z,
    gyr = w[3:] + b_g + std_g z. The draws are read from z[k0]; returns the index in z of the first unused
    one (the magnetometer's)."""
    ba, bg = bias[0], bias[1]
    k = k0
    if sq > 0.0:
        for i in range(3):
            if sig[i] > 0.0:
                b = bias[i]
                s = sig[i] * sq
                for j in range(3):
                    b[j] += s * z[k + j]
                k += 3
    for j in range(3):
        acc[j] = sf[j] + ba[j] + std_a * z[k + j]
        gyr[j] = w[3 + j] + bg[j] + std_g * z[k + 3 + j]
    return k + 6


@njit(cache=True, fastmath=False)
def mag_out(mag_body, bm, std_m, z, k, out) -> None:
    """out = mag_body + bm + std_m z[k : k + 3] (gauss, body FRD): the magnetometer's noisy output."""
    for j in range(3):
        out[j] = mag_body[j] + bm[j] + std_m * z[k + j]


@njit(cache=True, fastmath=False)
def imu_tick(z, k0, t, with_mag, st, sf, w, mag_body, out) -> int:
    """One whole IMU sample at time t (s): out[0:3] accel, out[3:6] gyro, out[6:9] mag (body FRD).

    st (7, 3), the IMU's state and numbers (rows 0-4 changed in place): rows 0-2 the accel, gyro and mag
    biases, row 3 the last mag output, st[4, 0] the time of the last sample (NaN before the first), row 5 the
    bias walk sigmas (accel, gyro, mag; unit/sqrt(s)), row 6 the white-noise sigmas (accel, gyro, mag).
    dt = t - that time (no walk for dt <= 0 or the first sample), then imu_arith; with_mag: mag = mag_body +
    b_m + std_m z (mag_out), kept in row 3, else row 3 is repeated. The draws are read from z[k0]; returns
    the index of the first unused one."""
    dt = t - st[4, 0]
    sq = math.sqrt(dt) if dt > 0.0 else 0.0  # the first sample: NaN > 0 is False
    st[4, 0] = t
    k = imu_arith(z, k0, sq, st[5], st, sf, w, st[6, 0], st[6, 1], out[0:3], out[3:6])
    if with_mag:
        mag_out(mag_body, st[2], st[6, 2], z, k, out[6:9])
        for j in range(3):
            st[3, j] = out[6 + j]
        return k + 3
    for j in range(3):
        out[6 + j] = st[3, j]
    return k


@njit(cache=True, fastmath=False)
def navfix_arith(z, k, p, nu, std, out) -> None:
    """The noisy vectors of a navigation fix from the draws z[k : k + 12] (position, velocity, rates,
    attitude, 3 each): out[0:3] = p + std[0:3] z (NED m), out[3:6] = nu[:3] + std[3] z (body m/s),
    out[6:9] = nu[3:] + std[4] z (body rad/s), out[9:12] = std[5] z (the attitude error, a body rotation
    vector, rad). The expressions of the numpy form (one product, one sum per element)."""
    for j in range(3):
        out[j] = p[j] + std[j] * z[k + j]
        out[3 + j] = nu[j] + std[3] * z[k + 3 + j]
        out[6 + j] = nu[3 + j] + std[4] * z[k + 6 + j]
        out[9 + j] = std[5] * z[k + 9 + j]


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernels once per process, when the sensors are built. Idempotent."""
    global _warm
    if _warm:
        return
    import numpy as np

    z = np.zeros(3)
    imu_arith(
        np.zeros(15), 0, 0.1, np.ones(3), np.zeros((3, 3)), z, np.zeros(6), 0.0, 0.0, np.empty(3), np.empty(3)
    )
    mag_out(z, z, 0.0, np.zeros(9), 6, np.empty(3))
    st = np.zeros((7, 3))
    st[4, 0] = np.nan
    for with_mag in (True, False):
        imu_tick(np.zeros(18), 0, 0.0, with_mag, st, z, np.zeros(6), z, np.empty(9))
    navfix_arith(np.zeros(12), 0, z, np.zeros(6), np.zeros(6), np.empty(12))
    _warm = True
