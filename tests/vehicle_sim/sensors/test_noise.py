"""vehicle_sim.sensors.noise: NormalStream hands out its Generator's numbers in order across refills."""

from __future__ import annotations

import numpy as np


def test_normal_stream_hands_out_the_generators_numbers_in_order_across_refills():
    from vehicle_sim.sensors.noise import NormalStream

    stream = NormalStream(np.random.default_rng(42), block=7)  # a small block: many refills
    ref = np.random.default_rng(42)
    sizes = [1, 3, 6, 9, 0, 12, 7, 8, 1, 15, 2, 30]
    for k in range(300):
        n = sizes[k % len(sizes)]
        if k % 4 == 0:
            assert stream.one() == float(ref.standard_normal())
        elif k % 4 == 1:
            buf, i = stream.reserve(n)
            np.testing.assert_array_equal(buf[i : i + n].copy(), ref.standard_normal(n))
        else:
            np.testing.assert_array_equal(stream.take(n).copy(), ref.standard_normal(n))
