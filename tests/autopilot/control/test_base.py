"""autopilot.control.base helpers: vector_norm is np.linalg.norm's number, bit for bit."""

from __future__ import annotations

import numpy as np

from autopilot.control.base import vector_norm


def test_vector_norm_equals_numpy_norm_bit_for_bit():
    """Vectors, strided views, matrices (the Frobenius norm) and wide magnitudes: the same float."""
    rng = np.random.default_rng(5)
    for k in range(500):
        a = rng.normal(size=int(rng.integers(1, 20))) * 10.0 ** rng.integers(-100, 100)
        for x in (a, a[::2], a[:3], a.reshape(1, -1), np.outer(a[:4], a[:3])):
            assert vector_norm(x) == float(np.linalg.norm(x)), k
    assert vector_norm(np.zeros(6)) == 0.0
