"""The ESC wire rule of uavcan.equipment.esc.RawCommand: normalised commands <-> int14 ``cmd`` values.

A normalised command c in [-1, 1] (the allocator's output, what HIL_ACTUATOR_CONTROLS carries) goes on the
bus as ``raw = round(c * 8191)``, c first clipped to [-1, 1] (so raw is in -8191..8191); an ESC reads
``c = raw / 8191`` clipped to [-1, 1] (the int14 range also holds -8192, which reads as -1). Rounding is half
to even (Python ``round``, numpy ``np.round``), so the publisher, the ESC nodes and the in-process runner,
which all use this module, agree to the bit.

The scalar forms serve the publisher and the ESC nodes (one RawCommand at a time); the array forms serve the
in-process runner, which models the wire without sending it (NaN stays NaN there, -0.0 stays -0.0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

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


def raw_from_commands(c: np.ndarray) -> np.ndarray:
    """Array form of ``raw_from_command``: clip(round(c * 8191), -8191, 8191) as float64 values."""
    return np.clip(np.round(np.asarray(c, dtype=float) * RAW_CMD_MAX), -RAW_CMD_MAX, RAW_CMD_MAX)


def commands_from_raw(raw: np.ndarray) -> np.ndarray:
    """Array form of ``command_from_raw``: raw / 8191 clipped to [-1, 1]."""
    return np.clip(np.asarray(raw, dtype=float) / RAW_CMD_MAX, -1.0, 1.0)


def quantize(c: np.ndarray) -> np.ndarray:
    """What an ESC receives for normalised commands ``c``: round(c * 8191) / 8191 clipped to +-1, a new array.

    ``commands_from_raw(raw_from_commands(c))`` without its clip, which cannot change a value here.
    """
    return raw_from_commands(c) / RAW_CMD_MAX
