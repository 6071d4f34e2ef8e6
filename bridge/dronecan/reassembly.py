"""TransferDecoder.feed's multi-frame reassembly and a transfer's framing checks as compiled steps, for the
fast intakes that take a whole read in one compiled call (raw_command_fast's RawCommand intake on the
simulator's ESC bank, status_intake's esc.Status intake on the autopilot): one copy of the rules, each
intake proven against the plain TransferDecoder by its own tests
(tests/bridge/dronecan/test_raw_command_fast.py, test_status_intake.py).

The rules (bridge.dronecan.port, TransferDecoder.feed): a transfer is keyed by (CAN id, transfer id); the
tail byte's start bit (re)starts the transfer of its key, its end bit completes it, a single frame (start and
end) ends any transfer of its key, a continuation of a transfer never seen starting is a bad frame, an empty
frame too. The table: ``act_key`` (-1 = free slot), ``act_nf`` (frames held), ``act_len`` / ``act_data``
(each held frame's length and bytes); its shapes are the bounds (slots; frames per transfer, a longer one is a
bad frame at its end); a start frame finding every slot taken clears them all, the decoder's flood guard.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from common.crc16 import CRC16_TABLE_I64

#: take_frame's answers besides a slot index (>= 0: the transfer held there is complete)
TAKE_MORE, TAKE_SINGLE, TAKE_BAD = -1, -2, -3
_CRC_TABLE = CRC16_TABLE_I64


@njit(cache=True)
def message_frame_of(flag, can_id, dtid):
    """Whether a frame is a classic extended message frame (no service, not anonymous) of type ``dtid``."""
    return flag == 1 and (can_id & 0x80) == 0 and (can_id & 0x7F) != 0 and ((can_id >> 8) & 0xFFFF) == dtid


@njit(cache=True)
def take_frame(can_id, data, lens, i, act_key, act_nf, act_len, act_data):
    """Frame ``i`` of a read (bytes ``data[i, :lens[i]]``, tail byte last) into the reassembly table. Returns
    TAKE_BAD (a bad frame: empty, a continuation never seen starting, the end of a transfer grown longer than
    the table holds), TAKE_MORE (held: its transfer is not complete), TAKE_SINGLE (a single-frame transfer:
    the frame itself) or the slot whose transfer this frame completed (``act_data[s]``, ``act_len[s]``,
    ``act_nf[s]``, valid until the slot is taken again)."""
    ln = lens[i]
    if ln == 0:
        return TAKE_BAD
    tail = np.int64(data[i, ln - 1])
    key = can_id * 32 + (tail & 0x1F)
    slots, most = act_key.shape[0], act_len.shape[1]
    s = -1
    for j in range(slots):
        if act_key[j] == key:
            s = j
            break
    if (tail & 0xC0) == 0xC0:  # single frame: ends any transfer of its key
        if s >= 0:
            act_key[s] = -1
        return TAKE_SINGLE
    if tail & 0x80:  # start: (re)starts the transfer of its key
        if s < 0:
            for j in range(slots):
                if act_key[j] < 0:
                    s = j
                    break
            if s < 0:  # every slot taken: the flood guard
                for j in range(slots):
                    act_key[j] = -1
                s = 0
        act_key[s] = key
        act_nf[s] = 0
    elif s < 0:  # a continuation of a transfer never seen starting
        return TAKE_BAD
    k = act_nf[s]
    if k < most:
        for b in range(ln):
            act_data[s, k, b] = data[i, b]
        act_len[s, k] = ln
        act_nf[s] = k + 1
    else:
        act_nf[s] = most + 1  # grown too long: bad at its end
    if not tail & 0x40:
        return TAKE_MORE
    act_key[s] = -1
    if act_nf[s] > most:
        return TAKE_BAD
    return s


@njit(cache=True)
def transfer_frames(s, i, data, lens, act_data, act_len, act_nf):
    """The frames of the transfer take_frame completed (its answer ``s`` for frame ``i``: TAKE_SINGLE or a
    slot): (bytes per frame, length per frame, frame count), views of the read or of the table."""
    if s == TAKE_SINGLE:
        return data[i : i + 1], lens[i : i + 1], 1
    return act_data[s], act_len[s], act_nf[s]


@njit(cache=True)
def join_transfer(fdata, flens, nf, signature_crc, buf):
    """One reassembled transfer's payload bytes (frames ``fdata[f, :flens[f]]``, f < nf) joined into ``buf``
    (int64) after the checks the plain decoders make: a single frame's tail (start, end, toggle 0), or every
    frame's tail (one transfer id, start on the first, end on the last, the toggle alternating), a payload of
    at least the CRC's two bytes and the transfer CRC seeded with the type's ``signature_crc``. Returns
    (payload start in buf: 0, or 2 after the CRC; total bytes in buf), start -1 where a check fails."""
    if nf == 1:
        ln = flens[0]
        if (fdata[0, ln - 1] & 0xE0) != 0xC0:
            return -1, 0
        total = ln - 1
        for j in range(total):
            buf[j] = fdata[0, j]
        return 0, total
    tid = np.int64(fdata[0, flens[0] - 1]) & 0x1F
    total = 0
    for f in range(nf):
        ln = flens[f]
        want = tid | (0x80 if f == 0 else 0) | (0x40 if f == nf - 1 else 0) | (0x20 if f & 1 else 0)
        if ln == 0 or np.int64(fdata[f, ln - 1]) != want:
            return -1, 0
        for j in range(ln - 1):
            buf[total + j] = fdata[f, j]
        total += ln - 1
    if total < 2:
        return -1, 0
    crc = np.int64(signature_crc)
    for j in range(2, total):
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[((crc >> 8) ^ buf[j]) & 0xFF]
    if crc != (np.int64(buf[0]) | (np.int64(buf[1]) << 8)):
        return -1, 0
    return 2, total
