"""CRC-16-CCITT (poly 0x1021, init 0xFFFF, MSB first, no final xor): the CRC of a CAN-over-multicast
packet (bridge.can.mcast) and of a multi-frame DroneCAN transfer (bridge.dronecan), in two forms:
``crc16_ccitt`` in C through binascii for Python callers, and ``CRC16_TABLE``, the byte table the compiled
framers and decoders index (``crc = ((crc << 8) & 0xFFFF) ^ CRC16_TABLE[((crc >> 8) ^ byte) & 0xFF]``)."""

from __future__ import annotations

import binascii

import numpy as np


def crc16_ccitt(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16-CCITT of ``data`` from ``crc``: the same value as dronecan.dsdl.common.crc16_from_bytes
    (tests/bridge/can/test_can_bus.py proves it), 0.07 us instead of 10 us in Python for a 14-byte body."""
    return binascii.crc_hqx(data, crc)


def _table() -> np.ndarray:
    t = np.zeros(256, dtype=np.uint16)
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else (c << 1)
        t[i] = c & 0xFFFF
    return t


CRC16_TABLE = _table()
CRC16_TABLE_I64 = CRC16_TABLE.astype(np.int64)  # the same, as int64 for the framers' integer arithmetic
