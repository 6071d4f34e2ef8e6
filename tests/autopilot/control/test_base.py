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


def test_elapsed_equals_its_min_max_form():
    """_elapsed written in comparisons gives min(max(t - t_last, floor), 5 h) for every input: inside the
    clamp, below the floor, above 5 h, negative, NaN and infinite times, the first call (t_last None)."""
    import math

    from autopilot.control.pid import PIDController
    from vehicles.model import load_vehicle

    c = PIDController(load_vehicle("bluerov2-heavy"))
    rng = np.random.default_rng(11)
    specials = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-300, -1e-300]
    cases = 0
    for h in (0.02, 0.2, 1e-3):
        c.h = h
        for t_last in [None, 0.0, 3.5, math.nan, math.inf, *rng.normal(0, 10, 20)]:
            c.t_last = t_last
            near = [(t_last or 0.0) + d for d in (h, 5 * h, 6 * h)]
            for t in [*specials, *rng.normal(0, 10, 20), *near]:
                for floor in (0.0, h, math.nan):
                    got = c._elapsed(t, floor=floor)
                    want = floor if t_last is None else min(max(t - t_last, floor), 5 * h)
                    assert type(got) is type(want) and (got == want or (got != got and want != want))
                    cases += 1
    assert cases > 5000
