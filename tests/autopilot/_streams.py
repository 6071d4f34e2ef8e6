"""A reproducible IMU sample stream (gravity, small rates, a magnetometer sample every fifth) for the
estimator and core tests."""

from __future__ import annotations

import numpy as np


def imu_stream(n: int, seed: int = 4):
    rng = np.random.default_rng(seed)
    for k in range(n):
        acc = np.array([0.0, 0.0, -9.80665]) + rng.normal(0, 0.3, 3)
        gyr = rng.normal(0, 0.05, 3)
        mag = np.array([0.2, 0.02, 0.45]) + rng.normal(0, 0.01, 3) if k % 5 == 0 else None
        yield 0.004 * (k + 1), acc, gyr, mag
