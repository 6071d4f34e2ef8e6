"""bridge.can.load: frame lengths from the real bit string (CRC-15, stuffing), within the textbook bounds."""

from __future__ import annotations

import random

import pytest
from dronecan.driver.common import CANFrame

from bridge.can.load import _bits, bus_load, crc15, frame_bits, stuff_count


def test_crc15_leaves_no_remainder_when_appended():
    rng = random.Random(7)
    for _ in range(50):
        bits = [rng.randrange(2) for _ in range(rng.randrange(19, 120))]
        assert crc15(bits + _bits(crc15(bits), 15)) == 0


def test_stuffing_counts_runs_of_five_including_stuff_bits():
    assert stuff_count([0] * 4) == 0
    assert stuff_count([0] * 5) == 1
    assert stuff_count([0] * 34) == 6  # each stuff bit (a 1) restarts the run of zeros
    assert stuff_count([1, 1, 1, 1, 1, 0, 0, 0, 0]) == 2  # the stuff 0 makes the zeros a run of 5


def test_all_zero_standard_frame_is_53_bits():
    # SOF, id, RTR, IDE, r0, DLC = 19 zeros, CRC of zeros = 0: 34 zeros, 6 stuff bits, 13 tail bits
    assert frame_bits(CANFrame(0, bytearray(), False)) == 53


@pytest.mark.parametrize("extended", [False, True])
def test_lengths_lie_within_the_published_bounds(extended):
    rng = random.Random(1)
    base, stuffable = (47, 34) if not extended else (67, 54)
    for _ in range(200):
        n = rng.randrange(9)
        f = CANFrame(rng.randrange(1 << (29 if extended else 11)), bytearray(rng.randbytes(n)), extended)
        bits = frame_bits(f)
        # Davis et al. 2007: at most floor((g + 8n - 1) / 4) stuff bits over the g + 8n stuffable bits
        assert base + 8 * n <= bits <= base + 8 * n + (stuffable + 8 * n - 1) // 4


def test_bus_load_of_a_rate():
    f = CANFrame(0, bytearray(), False)
    load = bus_load([f] * 100, 1.0, 1_000_000)
    assert load.frames_per_s == 100 and load.bits_per_s == 5300 and load.fraction == pytest.approx(0.0053)
