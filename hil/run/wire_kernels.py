"""Compiled wire arithmetic for the in-process runner (numba): what a HIL message's float32 fields and an
esc.RawCommand's int14 do to float64 values, each in one call instead of several numpy conversions
(hil.run.inprocess.feed_frame every IMU tick, hil.run.inprocess.quantize_commands every control step).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from bridge.dronecan.port import RAW_CMD_MAX


@njit(cache=True, fastmath=False)
def f32_round(a, out) -> None:
    """out[i] = float64(float32(a[i])): the same rounding (to nearest, ties to even) as
    np.asarray(a, dtype=np.float32).astype(float)."""
    for i in range(a.shape[0]):
        out[i] = np.float32(a[i])


@njit(cache=True, fastmath=False)
def f32_imu(accel, gyro, mag, out) -> None:
    """One IMU sample through HIL_SENSOR's float32 fields: out (9) = [accel (3), gyro (3), mag (3)], each
    float64(float32(x)) as f32_round does (mag may be any 3-vector when the sample has none)."""
    for i in range(3):
        out[i] = np.float32(accel[i])
        out[3 + i] = np.float32(gyro[i])
        out[6 + i] = np.float32(mag[i])


@njit(cache=True, fastmath=False)
def quantize_raw(c, out) -> None:
    """out[i] = clip(rint(c[i] * 8191), -8191, 8191) / 8191: the numbers of
    np.clip(np.round(c * 8191), -8191, 8191) / 8191 (round half to even; NaN stays NaN, -0.0 stays -0.0)."""
    for i in range(c.shape[0]):
        v = np.rint(c[i] * RAW_CMD_MAX)
        if v > RAW_CMD_MAX:
            v = RAW_CMD_MAX
        elif v < -RAW_CMD_MAX:
            v = -RAW_CMD_MAX
        out[i] = v / RAW_CMD_MAX


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernels once per process, before the run's timing. Idempotent."""
    global _warm
    if not _warm:
        f32_round(np.zeros(3), np.empty(3))
        f32_imu(np.zeros(3), np.zeros(3), np.zeros(3), np.empty(9))
        quantize_raw(np.zeros(3), np.empty(3))
        _warm = True
