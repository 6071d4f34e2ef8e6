"""Compiled float32 wire rounding for the in-process runner (numba): what a HIL message's float32 field does
to a float64 vector, in one call instead of two numpy conversions (hil.runner.feed_frame, every IMU tick).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False)
def f32_round(a, out) -> None:
    """out[i] = float64(float32(a[i])): the same rounding (to nearest, ties to even) as
    np.asarray(a, dtype=np.float32).astype(float)."""
    for i in range(a.shape[0]):
        out[i] = np.float32(a[i])


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernel once per process, before the run's timing. Idempotent."""
    global _warm
    if not _warm:
        f32_round(np.zeros(3), np.empty(3))
        _warm = True
