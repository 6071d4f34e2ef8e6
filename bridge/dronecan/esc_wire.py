"""The ESC wire rule of uavcan.equipment.esc.RawCommand: normalised commands <-> int14 ``cmd`` values.

A normalised command c in [-1, 1] (the allocator's output, what HIL_ACTUATOR_CONTROLS carries) goes on the
bus as ``raw = round(c * 8191)``, c first clipped to [-1, 1] (so raw is in -8191..8191); an ESC reads
``c = raw / 8191`` clipped to [-1, 1] (the int14 range also holds -8192, which reads as -1). Rounding is half
to even (Python ``round``, numpy ``np.round``), so the publisher, the ESC nodes and the in-process runner,
which all use this module, agree to the bit.

The scalar forms serve the publisher and the ESC nodes (one RawCommand at a time); ``quantize`` (compiled)
serves the in-process runner, which models the wire without sending it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

RAW_CMD_MAX = 8191  # full scale of a normalised command, and the largest int14 cmd value
RAW_CMD_MIN = -8192  # the smallest int14 cmd value
RAW_COMMAND_MAX_LEN = 20  # RawCommand.cmd capacity (DSDL int14[<=20])


def raw_from_command(c: float) -> int:
    """Normalised command -> int14 RawCommand value: round(clip(c, -1, 1) * 8191), half to even."""
    return round((-1.0 if c < -1.0 else 1.0 if c > 1.0 else c) * RAW_CMD_MAX)


def command_from_raw(raw: int) -> float:
    """int14 RawCommand value -> normalised command: raw / 8191 clipped to [-1, 1]."""
    c = raw / RAW_CMD_MAX
    return -1.0 if c < -1.0 else (1.0 if c > 1.0 else c)


def raw_command(cmds: Sequence[float]) -> list[int]:
    """Normalised commands -> the ``cmd`` array of one RawCommand (``raw_from_command`` of each).

    Raises ValueError on a non-finite value or more than RAW_COMMAND_MAX_LEN channels.
    """
    vals = [float(c) for c in cmds]
    if len(vals) > RAW_COMMAND_MAX_LEN:
        raise ValueError(f"RawCommand carries at most {RAW_COMMAND_MAX_LEN} commands, got {len(vals)}")
    if not all(map(math.isfinite, vals)):
        i = next(i for i, c in enumerate(vals) if not math.isfinite(c))
        raise ValueError(f"command {i} is not finite: {vals[i]}")
    return [raw_from_command(c) for c in vals]


@njit(cache=True, fastmath=False)
def quantize_into(c, out) -> None:
    """out[i] = clip(rint(c[i] * 8191), -8191, 8191) / 8191 for a float64 vector c: what an ESC receives."""
    for i in range(c.shape[0]):
        v = np.rint(c[i] * RAW_CMD_MAX)
        if v > RAW_CMD_MAX:
            v = RAW_CMD_MAX
        elif v < -RAW_CMD_MAX:
            v = -RAW_CMD_MAX
        out[i] = v / RAW_CMD_MAX


def quantize(c) -> np.ndarray:
    """What an ESC receives for normalised commands ``c``: round(c * 8191) / 8191 clipped to +-1, as a new
    float64 array (half to even; NaN stays NaN, -0.0 stays -0.0)."""
    c = np.ascontiguousarray(c, dtype=np.float64)
    out = np.empty(c.shape[0])
    quantize_into(c, out)
    return out


_warm = False


def warm_up() -> None:
    """Load (or compile) quantize_into once per process, before a timed loop. Idempotent."""
    global _warm
    if not _warm:
        quantize_into(np.zeros(3), np.empty(3))
        _warm = True
