"""The fast paths of the hot loops give the same results as the reference implementations they stand in for
(the dronecan package's CRC, the numpy PID law and allocation, ...)."""

from __future__ import annotations

import random

from dronecan.dsdl.common import crc16_from_bytes

from bridge.can.mcast import crc16_ccitt


def test_mcast_crc_equals_dronecan_crc16_on_random_bodies():
    rng = random.Random(7)
    for n in [0, 1, 2, 6, 14, 64, 74, *range(3, 80, 7)]:
        for _ in range(20):
            body = bytes(rng.randrange(256) for _ in range(n))
            assert crc16_ccitt(body) == crc16_from_bytes(body)
    assert crc16_ccitt(b"123456789") == 0x29B1  # the check value of CRC-16-CCITT-FALSE
