"""common.crc16: the byte table the compiled framers and decoders index gives binascii's CRC-16-CCITT."""

from __future__ import annotations

import random

from common.crc16 import CRC16_TABLE, crc16_ccitt


def _by_table(data: bytes, crc: int) -> int:
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ int(CRC16_TABLE[((crc >> 8) ^ b) & 0xFF])
    return crc


def test_table_crc_equals_crc16_ccitt_from_any_start():
    rng = random.Random(16)
    for _ in range(500):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 70)))
        start = rng.choice((0xFFFF, 0, rng.randrange(0x10000)))
        assert _by_table(data, start) == crc16_ccitt(data, start)
    assert crc16_ccitt(b"123456789") == 0x29B1  # the check value of CRC-16-CCITT-FALSE
