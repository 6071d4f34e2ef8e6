"""Bit-level comparisons and oracles shared by the tests that hold a compiled or wire path against its plain
numpy form."""

from __future__ import annotations

import math

import numpy as np

# float64 values at the edges of float32: NaN, infinities, signed zeros, the largest float32 and the first
# value past it, a float32 subnormal underflow, a float64 overflow
SPECIAL_F32 = [math.nan, math.inf, -math.inf, -0.0, 0.0, 3.4028235e38, 3.4028236e38, 1e-46, -1e300]


def same_bytes(a, b) -> bool:
    """Equal shape and bytes (NaN payloads, -0.0 and the dtype included)."""
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.tobytes() == b.tobytes()  # bit for bit (NaN, -0.0 included)


def same_bits(a, b) -> bool:
    """Equal bit for bit as floats (NaN == NaN, and the sign of zeros too)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    same_values = a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
    return same_values and np.array_equal(np.signbit(a), np.signbit(b))


def f32_oracle(a) -> np.ndarray:
    """What a float32 wire field does to float64 values, in numpy."""
    with np.errstate(over="ignore"):
        return np.asarray(a, dtype=np.float32).astype(float)
