"""Random float vectors with IEEE edge values mixed in, for the compiled framers' byte-for-byte tests."""

from __future__ import annotations

import math

import numpy as np

EDGES = (0.0, -0.0, math.nan, math.inf, -math.inf, 1e39, -1e39, 5e-324, 3.5e5, -3.5e5)


def edge_vector(rng, n: int, scale: float, edges: bool, pool: tuple = EDGES) -> np.ndarray:
    """n normal values of std `scale`; with `edges`, each replaced by one of `pool` with probability 0.3."""
    v = rng.normal(0, scale, n)
    if edges:
        for j in range(n):
            if rng.random() < 0.3:
                v[j] = pool[rng.integers(len(pool))]
    return v
