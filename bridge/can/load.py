"""Bus load: the exact bit length of classic CAN frames on the wire, and what frames per second cost.

A classic data frame is SOF, the arbitration field (11-bit id, RTR; or 11-bit base id, SRR, IDE, 18-bit
extension, RTR), the control field (IDE or r1, r0, 4-bit DLC), the data, the 15-bit CRC; then CRC delimiter,
ACK slot and delimiter, 7 EOF bits and the 3-bit intermission (ISO 11898-1). From SOF to the end of the CRC
the transmitter inserts a complement bit after every 5 equal bits (stuffing). `frame_bits` builds that bit
string, computes the CRC (polynomial 0x4599) and counts the stuff bits, so the figure is the frame's real
length, not a worst-case bound: 47 + 8n + stuff bits for an 11-bit id, 67 + 8n + stuff for a 29-bit one.

CAN FD frames (DroneCAN FD) are not costed here: their data phase runs at another bit rate.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from dronecan.driver.common import CANFrame

CRC15_POLY = 0x4599
#: bits after the CRC: CRC delimiter 1, ACK slot 1, ACK delimiter 1, EOF 7, intermission 3 (never stuffed)
TAIL_BITS = 13


def _bits(value: int, n: int) -> list[int]:
    return [(value >> (n - 1 - i)) & 1 for i in range(n)]


def crc15(bits: Iterable[int]) -> int:
    """The CAN CRC-15 of a bit sequence (ISO 11898-1, polynomial 0x4599, init 0)."""
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= CRC15_POLY
    return crc


def stuff_count(bits: list[int]) -> int:
    """Stuff bits a transmitter inserts into `bits` (after every run of 5 equal bits, the stuff bit counting
    in the next run)."""
    count, run, last = 0, 0, None
    for b in bits:
        if b == last:
            run += 1
        else:
            last, run = b, 1
        if run == 5:
            count += 1
            last, run = 1 - b, 1  # the stuff bit starts the next run
    return count


def frame_bits(frame: CANFrame) -> int:
    """Bits `frame` (classic CAN data frame) takes on the wire, stuffing and intermission included."""
    if frame.canfd:
        raise ValueError("CAN FD frames are not costed (bridge.can.load module docstring)")
    data = bytes(frame.data)
    if len(data) > 8:
        raise ValueError(f"classic CAN payload of {len(data)} bytes exceeds 8")
    if frame.extended:
        cid = int(frame.id)
        head = [0, *_bits(cid >> 18, 11), 1, 1, *_bits(cid & 0x3FFFF, 18), 0, 0, 0]  # SOF..RTR, r1, r0
    else:
        head = [0, *_bits(int(frame.id), 11), 0, 0, 0]  # SOF, id, RTR, IDE, r0
    bits = head + _bits(len(data), 4)
    for byte in data:
        bits += _bits(byte, 8)
    bits += _bits(crc15(bits), 15)
    return len(bits) + stuff_count(bits) + TAIL_BITS


@dataclass(frozen=True)
class Load:
    """What frames per second cost at a bit rate: frames/s, bits/s and the fraction of the bus (0..1)."""

    frames_per_s: float
    bits_per_s: float
    bitrate: int

    @property
    def fraction(self) -> float:
        return self.bits_per_s / self.bitrate


def bus_load(frames: Iterable[CANFrame], seconds: float, bitrate: int = 1_000_000) -> Load:
    """The load of `frames`, all seen within `seconds`, on a bus of `bitrate` bit/s."""
    if seconds <= 0:
        raise ValueError("seconds must be > 0")
    n = bits = 0
    for f in frames:
        n += 1
        bits += frame_bits(f)
    return Load(n / seconds, bits / seconds, int(bitrate))
