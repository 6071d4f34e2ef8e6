"""common.checks: the compiled finite/unit-range checks and the clip agree with numpy."""

from __future__ import annotations

import math

import numpy as np


def test_command_kernels_agree_with_numpy():
    from common.checks import all_finite, all_in_unit, clip_unit

    rng = np.random.default_rng(11)
    specials = [math.nan, math.inf, -math.inf, 1.0, -1.0, -0.0, 1.0000000000000002, -1.0000000000000002]
    for k in range(400):
        a = rng.uniform(-1.3, 1.3, 1 + k % 9)
        if k % 3 == 0:
            a[k % a.shape[0]] = specials[k % len(specials)]
        assert all_finite(a) == bool(np.isfinite(a).all())
        assert all_in_unit(a) == bool(-1.0 <= a.min() and a.max() <= 1.0)
        b = a.copy()
        clip_unit(b)
        np.testing.assert_array_equal(b, np.clip(a, -1.0, 1.0))
        assert np.array_equal(np.signbit(b), np.signbit(np.clip(a, -1.0, 1.0)))
