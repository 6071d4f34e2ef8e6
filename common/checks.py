"""Compiled checks on small 1-D float vectors (numba), shared by the simulator and the autopilot: finite,
within [-1, 1], clipped to [-1, 1]. One call each instead of several numpy reductions (0.2 us against about
2 us); used per tick on thruster commands (SimulatorCore.set_commands, Plant.set_thruster_commands,
AutopilotCore.step) and on the estimator's, guidance's and controllers' input vectors.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False)
def all_finite(a) -> bool:
    """True when every element of the 1-D float array ``a`` is finite (np.isfinite(a).all())."""
    for i in range(a.shape[0]):
        if not math.isfinite(a[i]):
            return False
    return True


@njit(cache=True, fastmath=False)
def all_in_unit(a) -> bool:
    """True when every element of the 1-D float array ``a`` lies in [-1, 1] (NaN does not): the same answer
    as -1 <= a.min() and a.max() <= 1 for a non-empty array."""
    for i in range(a.shape[0]):
        if not (-1.0 <= a[i] <= 1.0):
            return False
    return True


@njit(cache=True, fastmath=False)
def clip_unit(a) -> None:
    """a clipped to [-1, 1] in place, as np.clip(a, -1, 1, out=a) (NaN stays NaN)."""
    for i in range(a.shape[0]):
        if a[i] < -1.0:
            a[i] = -1.0
        elif a[i] > 1.0:
            a[i] = 1.0


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernels once per process (a plant, simulator core or autopilot core is built),
    the two tests on writable and on read-only vectors too (a decoded wire payload, np.frombuffer's, is
    read-only: the simulator's commands from DroneCAN are). Idempotent."""
    global _warm
    if _warm:
        return
    z = np.zeros(2)
    frozen = np.frombuffer(z.tobytes(), np.float64)
    for test in (all_finite, all_in_unit):
        test(z)
        test(frozen)
    clip_unit(z)
    _warm = True
