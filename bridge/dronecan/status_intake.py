"""esc.Status transfers of a whole read (a bridge.can.driver.PackedFrames) reassembled and decoded in one
compiled call: the autopilot's DroneCanPort receives 8 ESCs' 3-frame Status per 100 ms, ~5 frames per
control period, and the per-frame Python of TransferDecoder.feed plus the per-transfer Python checks of
decode_esc_status_datas were most of its CAN cost.

``status_intake`` follows TransferDecoder.feed's reassembly rules (bridge.dronecan.port: the tail byte's
start bit restarts the transfer of its (CAN id, transfer id), its end bit completes it, a continuation never
seen starting is a bad frame, an empty frame too) in a table of INTAKE_SLOTS transfers, and checks a
completed one as datas_payload / decode_esc_status_datas do (one transfer id, start/end/toggle bits, the
transfer CRC, at least 110 payload bits). What it decodes carries decode_esc_status_datas' field values (the
float16 bit patterns turned into floats by the same ``_f16_float``); every transfer it does not accept is
handed back whole ("refer"), for the plain decoder (TransferDecoder.decode: the fast decoder, then
dronecan) to judge and count, so a damaged transfer ends exactly as it did.
tests/bridge/dronecan/test_status_intake.py proves a port reading through it against the plain
TransferDecoder over random streams of good, damaged, interleaved and split transfers.

Frames that are not classic extended esc.Status message frames of a named node are "routed": the caller
feeds those to its TransferDecoder (a CAN FD Status frame among them: it is reassembled there, apart from
the classic frames of the same sender and transfer id, which no sender mixes). Where the bounds differ from
the decoder's (its 256 transfers under way of every type), the table's are INTAKE_SLOTS Status transfers
under way (a start frame finding every slot taken clears them all, the decoder's flood guard) and
INTAKE_MAX_FRAMES frames per transfer (a longer one, which no ESC sends, is a bad frame and dropped).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from bridge.dronecan.esc_status_fast import ESC_STATUS_BITS, ESC_STATUS_CRC, ESC_STATUS_DTID
from bridge.dronecan.reassembly import (
    TAKE_BAD,
    TAKE_MORE,
    join_transfer,
    message_frame_of,
    take_frame,
    transfer_frames,
)

#: Status transfers under way at once (one per ESC node and transfer id: a bus of 8 ESCs has 8 at most)
INTAKE_SLOTS = 64
#: frames one held transfer may have: 8, over twice a Status's 3
INTAKE_MAX_FRAMES = 8
#: the payload bytes esc.Status needs (110 bits)
_MIN_PAYLOAD = (ESC_STATUS_BITS + 7) // 8
#: an event row: frame index (of its last frame), CAN id, accepted (1) or refer (0), transfer id, the raw
#: fields (error_count, voltage / current / temperature float16 bits, rpm, power_rating_pct, esc_index) and
#: the frame count (a refer's frames in ``ref_len`` / ``ref_data`` at the row's index)
EV_FRAME, EV_ID, EV_OK, EV_TID, EV_EC, EV_VOLT, EV_CUR, EV_TEMP, EV_RPM, EV_PCT, EV_IDX, EV_NF, EV_LEN = (
    range(13)
)
#: counters row: frames (Status frames taken), bad_frames, routed frames, events
C_FRAMES, C_BAD, C_ROUTED, C_EVENTS = range(4)


@njit(cache=True)
def _check(fdata, flens, nf, ev, buf):
    """Check and decode one reassembled Status transfer (frames ``fdata[f, :flens[f]]``, f < nf) into the
    event row ``ev`` as datas_payload + decode_esc_status_datas accept it; False where either would raise."""
    start, total = join_transfer(fdata, flens, nf, ESC_STATUS_CRC, buf)
    if start < 0:
        return False
    if total - start < _MIN_PAYLOAD:
        return False
    p = start
    ev[EV_EC] = buf[p] | (buf[p + 1] << 8) | (buf[p + 2] << 16) | (buf[p + 3] << 24)
    ev[EV_VOLT] = buf[p + 4] | (buf[p + 5] << 8)
    ev[EV_CUR] = buf[p + 6] | (buf[p + 7] << 8)
    ev[EV_TEMP] = buf[p + 8] | (buf[p + 9] << 8)
    b12, b13 = buf[p + 12], buf[p + 13]
    r = buf[p + 10] | (buf[p + 11] << 8) | ((b12 >> 6) << 16)
    ev[EV_RPM] = r - (1 << 18) if r & 0x20000 else r
    ev[EV_PCT] = ((b12 & 0x3F) << 1) | (b13 >> 7)
    ev[EV_IDX] = (b13 >> 2) & 0x1F
    return True


@njit(cache=True)
def status_intake(ids, flags, lens, data, n, act_key, act_nf, act_len, act_data, ev, ref_len, ref_data, out):
    # long: one pass over a read's frames, the reassembly inlined so that a whole read is one compiled call
    """The first ``n`` frames of a read (PackedFrames arrays) through the Status reassembly (the module
    docstring; ``act_*``: the table, kept between reads). Completed transfers go to the rows of ``ev`` in
    completion order (a refer's frames to ``ref_len`` / ``ref_data`` at its row); ``out`` (int64): the routed
    frames' indices from index 4 on, and the counters C_* at 0..3."""
    for c in range(4):
        out[c] = 0
    buf = np.zeros(INTAKE_MAX_FRAMES * 64, dtype=np.int64)
    for i in range(n):
        can_id = ids[i]
        if not message_frame_of(flags[i], can_id, ESC_STATUS_DTID):
            out[4 + out[C_ROUTED]] = i
            out[C_ROUTED] += 1
            continue
        out[C_FRAMES] += 1
        s = take_frame(can_id, data, lens, i, act_key, act_nf, act_len, act_data)
        if s == TAKE_BAD:
            out[C_BAD] += 1
            continue
        if s == TAKE_MORE:
            continue
        f_data, f_len, nf = transfer_frames(s, i, data, lens, act_data, act_len, act_nf)
        tail = np.int64(data[i, lens[i] - 1])
        e = out[C_EVENTS]
        row = ev[e]
        row[EV_FRAME], row[EV_ID], row[EV_TID], row[EV_NF] = i, can_id, tail & 0x1F, nf
        if _check(f_data, f_len, nf, row, buf):
            row[EV_OK] = 1
        else:
            row[EV_OK] = 0
            for f in range(nf):
                ref_len[e, f] = f_len[f]
                for b in range(f_len[f]):
                    ref_data[e, f, b] = f_data[f, b]
        out[C_EVENTS] = e + 1
    return out[C_EVENTS]


class StatusIntake:
    """The reassembly table and output arrays of ``status_intake`` for one reader, its kernel loaded at
    construction for the one argument form it is called with (PackedFrames' arrays: writable int64 / uint8),
    so no signature is compiled in a timed loop."""

    def __init__(self, capacity: int = 64) -> None:
        self.act_key = np.full(INTAKE_SLOTS, -1, dtype=np.int64)
        self.act_nf = np.zeros(INTAKE_SLOTS, dtype=np.int64)
        self.act_len = np.zeros((INTAKE_SLOTS, INTAKE_MAX_FRAMES), dtype=np.int64)
        self.act_data = np.zeros((INTAKE_SLOTS, INTAKE_MAX_FRAMES, 64), dtype=np.uint8)
        self._grow(capacity)
        z = np.zeros(1, dtype=np.int64)
        self.feed(z, z, z, np.zeros((1, 64), dtype=np.uint8), 0)

    def _grow(self, cap: int) -> None:
        self.cap = cap
        self.ev = np.zeros((cap, EV_LEN), dtype=np.int64)
        self.ref_len = np.zeros((cap, INTAKE_MAX_FRAMES), dtype=np.int64)
        self.ref_data = np.zeros((cap, INTAKE_MAX_FRAMES, 64), dtype=np.uint8)
        self.out = np.zeros(4 + cap, dtype=np.int64)

    def feed(self, ids, flags, lens, data, n: int) -> int:
        """The first ``n`` frames of arrays shaped as PackedFrames'; returns the transfers completed."""
        if n > self.cap:
            self._grow(max(n, 2 * self.cap))
        return status_intake(
            ids, flags, lens, data, n, self.act_key, self.act_nf, self.act_len, self.act_data,
            self.ev, self.ref_len, self.ref_data, self.out,
        )  # fmt: skip

    def refer_datas(self, e: int) -> list[bytes]:
        """The frames' data of event row ``e``, a transfer the kernel did not accept."""
        lens = self.ref_len[e, : int(self.ev[e, EV_NF])].tolist()
        rows = self.ref_data[e]
        return [bytes(rows[f, :ln]) for f, ln in enumerate(lens)]

    def held(self) -> list[tuple[int, list[bytes]]]:
        """The transfers under way, in slot order: (their (CAN id, transfer id) key as id * 32 + tid, their
        frames' data so far); a slot past INTAKE_MAX_FRAMES is left out (it is dropped at its end)."""
        out = []
        for s in np.flatnonzero(self.act_key >= 0).tolist():
            nf = int(self.act_nf[s])
            if nf <= INTAKE_MAX_FRAMES:
                lens = self.act_len[s, :nf].tolist()
                out.append(
                    (int(self.act_key[s]), [bytes(self.act_data[s, f, :ln]) for f, ln in enumerate(lens)])
                )
        return out

    def clear(self) -> None:
        self.act_key[:] = -1

    def hold(self, key: int, datas: list[bytes]) -> bool:
        """Put a transfer under way (its key, its frames' data so far) in a free slot; False when none is
        free or it has too many frames."""
        if len(datas) > INTAKE_MAX_FRAMES:
            return False
        free = np.flatnonzero(self.act_key < 0)
        if not len(free):
            return False
        s = int(free[0])
        self.act_key[s], self.act_nf[s] = key, len(datas)
        for f, d in enumerate(datas):
            self.act_len[s, f] = len(d)
            self.act_data[s, f, : len(d)] = np.frombuffer(bytes(d), dtype=np.uint8)
        return True
