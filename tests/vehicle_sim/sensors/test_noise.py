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


def test_ahead_and_skip_to_hand_out_what_reserve_would_and_fits_counts_the_samples_before_a_refill():
    """A kernel's view: ``ahead(n)`` then ``skip_to`` reads the numbers ``reserve(n)`` hands out, refilling
    where it refills; ``fits(n)`` samples of n draws go without a refill after the one ``ahead`` may do."""
    from vehicle_sim.sensors.noise import NormalStream

    a = NormalStream(np.random.default_rng(5), block=20)
    b = NormalStream(np.random.default_rng(5), block=20)
    for n in (3, 9, 9, 15, 2, 21, 9, 9, 9, 1, 30, 4):
        room = a.fits(n)
        buf, i = a.ahead(n)
        got = [buf[i + j * n : i + (j + 1) * n].copy() for j in range(room)]
        a.skip_to(i + room * n)
        first = None
        for j in range(room):  # the same samples one reserve at a time: no refill after the first
            rb, ri = b.reserve(n)
            first = rb if first is None else first
            assert rb is first
            np.testing.assert_array_equal(rb[ri : ri + n], got[j])
        assert a._buf.shape[0] - a._i < n  # the next sample of n refills (fits counted all that fit)
        assert b._buf.shape[0] - b._i == a._buf.shape[0] - a._i
