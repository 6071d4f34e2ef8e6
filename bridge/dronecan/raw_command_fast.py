"""Fast DroneCAN message framing: RawCommand precomputed (int14 commands -> classic CAN frames), and a
broadcast of any message with dronecan's own payload encoding and a compact framer.

The dronecan package stays the reference: this module produces the same bytes as
``dronecan.transport.Transfer(payload=RawCommand(cmd=...), ...).to_frames()``
(tests/bridge/dronecan/test_raw_command_fast.py
compares them over random commands, lengths, node ids, priorities and transfer ids) in ~10 us instead of
~250 us, because RawCommand is one tail-optimised array of int14 and needs no general DSDL machinery:

- payload: each value as 14 bits (two's complement) in DSDL v0 order -- its low 8 bits, then its high 6 --
  concatenated MSB first and zero-padded to whole bytes (no length prefix: tail array optimisation);
- more than 7 payload bytes: a multi-frame transfer with the transfer CRC (CRC-16-CCITT seeded with the data
  type's signature CRC) in front, little endian, 7 bytes per frame;
- tail byte per frame: start (0x80), end (0x40), toggle (0x20, starting cleared) and the transfer id (5 bits);
- CAN id (29 bit): priority << 24 | data type id << 8 | source node id.

The publisher's path, ``CommandFramer.pack``, does it all in one compiled call from the normalised commands
(the int14 rule of bridge.dronecan.esc_wire, the payload, the transfer CRC, the frames with their tail
bytes and CAN ids) into preallocated arrays that BusDriver.send_packed sends as they are: the same bytes as
``raw_command_frames(raw_command(cmds), ...)``, which stays the plain form it is proven against
(tests/bridge/dronecan/test_raw_command_fast.py).

The ESC bank's read, ``RawCommandIntake``, is the other direction in one compiled call per read: a read's
frames in arrays (bridge.can.driver.PackedFrames) reassembled with TransferDecoder.feed's rules and decoded
with decode_raw_command_datas' checks and values (tests/bridge/dronecan/test_raw_command_fast.py proves it
against a TransferDecoder fed frame by frame); what its checks refuse goes to that decoder (dronecan).

The plan is checked against dronecan's own DSDL metadata at import (``dsdl_layout`` of the type equal to
``RAW_COMMAND_LAYOUT``); data type id and signature CRC come from it. Anything the plan does not cover goes
to dronecan: CAN FD transfers, nodes with transfer hooks, and every RawCommand if the DSDL differs
(``RAW_COMMAND_PLAN_OK`` False).
"""

from __future__ import annotations

import binascii
import functools
from collections.abc import Sequence

import dronecan
import numpy as np
from dronecan.dsdl import ArrayType, PrimitiveType
from dronecan.node import DEFAULT_TRANSFER_PRIORITY
from numba import njit

from bridge.can.driver import WireFrame
from bridge.dronecan.esc_wire import RAW_CMD_MAX, RAW_COMMAND_MAX_LEN, raw_command
from bridge.dronecan.node_access import classic_transfer_id, message_payload
from bridge.dronecan.reassembly import (
    TAKE_BAD,
    TAKE_MORE,
    join_transfer,
    message_frame_of,
    take_frame,
    transfer_frames,
)
from common.crc16 import CRC16_TABLE_I64

RAW_COMMAND = dronecan.uavcan.equipment.esc.RawCommand
RAW_COMMAND_DTID = RAW_COMMAND.default_dtid  # 1030
MSG_KIND = RAW_COMMAND.kind  # dronecan's CompoundType.KIND_MESSAGE (TransferDecoder's key kind)
_SIGNATURE_CRC = RAW_COMMAND.base_crc  # the transfer CRC's seed (dronecan: data_type_crc)

_KINDS = {
    PrimitiveType.KIND_BOOLEAN: "bool",
    PrimitiveType.KIND_UNSIGNED_INT: "uint",
    PrimitiveType.KIND_SIGNED_INT: "int",
    PrimitiveType.KIND_FLOAT: "float",
}
_CASTS = {PrimitiveType.CAST_MODE_SATURATED: "saturated", PrimitiveType.CAST_MODE_TRUNCATED: "truncated"}


def _type_layout(t) -> tuple:
    if isinstance(t, PrimitiveType):
        return (_KINDS.get(t.kind, t.kind), t.bitlen, _CASTS.get(t.cast_mode, t.cast_mode))
    if isinstance(t, ArrayType):
        mode = "dynamic" if t.mode == ArrayType.MODE_DYNAMIC else "static"
        return ("array", mode, t.max_size, _type_layout(t.value_type))
    return (type(t).__name__,)  # a nested compound: no fast codec handles one


def dsdl_layout(dtype) -> tuple:
    """A DSDL message type's fields as dronecan's parser describes them: ((name, kind, bits, cast) ...), an
    array as (name, "array", mode, max size, element). The fast codecs compare their plans with it."""
    return tuple((f.name, *_type_layout(f.type)) for f in dtype.fields)


#: what raw_command_payload and decode_raw_command_frames implement
RAW_COMMAND_LAYOUT = (("cmd", "array", "dynamic", 20, ("int", 14, "saturated")),)
RAW_COMMAND_PLAN_OK = dsdl_layout(RAW_COMMAND) == RAW_COMMAND_LAYOUT


def raw_command_payload(raw: Sequence[int]) -> bytes:
    """The DSDL payload of RawCommand(cmd=raw); raw: int14 values (-8192..8191, wrapped like dronecan)."""
    acc = 0
    for v in raw:
        u = int(v) & 0x3FFF
        acc = (acc << 14) | ((u & 0xFF) << 6) | (u >> 8)
    nbits = 14 * len(raw)
    pad = -nbits % 8
    return (acc << pad).to_bytes((nbits + pad) // 8, "big")


def message_frames(
    payload: bytes, dtid: int, signature_crc: int, source_node_id: int, transfer_id: int, priority: int
) -> tuple[int, list[bytes]]:
    """(can_id, [frame data, ...]) of a message broadcast (classic CAN) of the DSDL ``payload`` bytes of data
    type ``dtid`` from ``source_node_id`` (1..127); signature_crc: the type's base CRC (transfer CRC seed)."""
    can_id = ((priority & 0x1F) << 24) | (dtid << 8) | (source_node_id & 0x7F)
    tid = transfer_id & 0x1F
    if len(payload) <= 7:
        return can_id, [payload + bytes((0xC0 | tid,))]
    crc = binascii.crc_hqx(payload, signature_crc)
    rest = bytes((crc & 0xFF, crc >> 8)) + payload
    frames = []
    toggle = 0
    while True:
        chunk, rest = rest[:7], rest[7:]
        tail = (0x80 if not frames else 0) | (0x40 if not rest else 0) | toggle | tid
        frames.append(chunk + bytes((tail,)))
        toggle ^= 0x20
        if not rest:
            return can_id, frames


def raw_command_frames(
    raw: Sequence[int], source_node_id: int, transfer_id: int, priority: int
) -> tuple[int, list[bytes]]:
    """(can_id, [frame data, ...]) of one RawCommand broadcast from ``source_node_id`` (1..127)."""
    payload = raw_command_payload(raw)
    return message_frames(payload, RAW_COMMAND_DTID, _SIGNATURE_CRC, source_node_id, transfer_id, priority)


_CRC_TABLE = CRC16_TABLE_I64  # the transfer CRC's table
#: RawCommand payload bytes at most (20 int14 values), with the 2-byte transfer CRC: at most 6 frames of 8
_MAX_FRAMES = -(-(-(-14 * RAW_COMMAND_MAX_LEN // 8) + 2) // 7)


@njit(cache=True)
def _command_frames_into(cmds, signature_crc, raw, payload, out, lens):
    """Normalised ``cmds`` -> raw (int14: rint(clip(c, -1, 1) * 8191), half to even), the RawCommand payload
    and the bytes of its classic frames before their tail bytes: frame i is ``out[i, :lens[i]]`` and then
    its tail; returns the frame count, or -1 (nothing valid written) if a command is not finite. One call:
    RawCommandPublisher.publish's whole framing but the transfer id, which is taken only after it succeeds."""
    n = cmds.shape[0]
    for i in range(n):
        c = cmds[i]
        if not np.isfinite(c):
            return -1
        if c < -1.0:
            c = -1.0
        elif c > 1.0:
            c = 1.0
        raw[i] = np.int64(np.rint(c * RAW_CMD_MAX))
    nbytes = (14 * n + 7) // 8
    for j in range(nbytes):
        payload[j] = 0
    bit = 0  # each value as 14 bits, MSB first: its low 8 bits, then its high 6 (DSDL v0)
    for i in range(n):
        u = raw[i] & 0x3FFF
        v = ((u & 0xFF) << 6) | (u >> 8)
        for b in range(13, -1, -1):
            if (v >> b) & 1:
                payload[bit >> 3] |= 0x80 >> (bit & 7)
            bit += 1
    if nbytes <= 7:
        for j in range(nbytes):
            out[0, j] = payload[j]
        lens[0] = nbytes
        return 1
    crc = signature_crc
    for j in range(nbytes):
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[((crc >> 8) ^ payload[j]) & 0xFF]
    total = nbytes + 2  # the CRC (little endian) in front of the payload
    nf = (total + 6) // 7
    for f in range(nf):
        lo = f * 7
        hi = min(lo + 7, total)
        for j in range(lo, hi):
            out[f, j - lo] = crc & 0xFF if j == 0 else (crc >> 8 if j == 1 else payload[j - 2])
        lens[f] = hi - lo
    return nf


@njit(cache=True)
def _command_packed(cmds, signature_crc, can_id, tid, raw, payload, ids, data, lens):
    """RawCommandPublisher.publish's whole framing in one call: ``_command_frames_into`` and then each
    frame's tail byte (start on the first, end on the last, the toggle cleared on the first and
    alternating, the 5-bit transfer id ``tid``) after its bytes and the CAN id ``can_id`` in its row: frame
    i is ``data[i, :lens[i]]`` of id ``ids[i]``, what BusDriver.send_packed sends. Returns the frame count,
    or -1 (no frame valid) if a command is not finite."""
    nf = _command_frames_into(cmds, signature_crc, raw, payload, data, lens)
    for f in range(nf):
        tail = tid & 0x1F
        if f == 0:
            tail |= 0x80
        if f == nf - 1:
            tail |= 0x40
        if f & 1:
            tail |= 0x20
        data[f, lens[f]] = tail
        lens[f] += 1
        ids[f] = can_id
    return nf


class CommandFramer:
    """RawCommand frames straight from normalised commands, one compiled call per transfer into arrays kept
    by the instance (one per publisher: reused): after ``pack``, frame i is ``data[i, :lens[i]]`` with CAN
    id ``ids[i]`` (BusDriver.send_packed's arrays) and ``raw`` holds the int14 values."""

    def __init__(self) -> None:
        self.raw = np.zeros(RAW_COMMAND_MAX_LEN, dtype=np.int64)
        self._payload = np.zeros(RAW_COMMAND_MAX_LEN * 2, dtype=np.int64)
        self.ids = np.zeros(_MAX_FRAMES, dtype=np.int64)
        self.data = np.zeros((_MAX_FRAMES, 8), dtype=np.uint8)
        self.lens = np.zeros(_MAX_FRAMES, dtype=np.int64)
        self.pack([0.0], 0)  # loads (or compiles, once per machine) the kernel before any timed loop

    def pack(self, cmds, transfer_id: int, source_node_id: int = 1, priority: int = 16) -> int:
        """Frame one RawCommand of normalised ``cmds`` broadcast from ``source_node_id`` with
        ``transfer_id`` into the arrays; returns the frame count. The frames are
        ``raw_command_frames(raw_command(cmds), ...)`` and ``raw[:len(cmds)]`` is ``raw_command(cmds)``,
        byte for byte; the same ValueError as raw_command for a non-finite value or more than 20 commands
        (then the arrays hold nothing valid)."""
        try:
            c = np.asarray(cmds, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            c = None
        nf = -1
        if c is not None and c.ndim == 1 and c.shape[0] <= RAW_COMMAND_MAX_LEN:
            if not c.flags.c_contiguous:  # a strided view: one kernel signature (C arrays) for every caller
                c = c.copy()
            can_id = ((priority & 0x1F) << 24) | (RAW_COMMAND_DTID << 8) | (source_node_id & 0x7F)
            nf = _command_packed(
                c,
                _SIGNATURE_CRC,
                can_id,
                transfer_id,
                self.raw,
                self._payload,
                self.ids,
                self.data,
                self.lens,
            )
        if nf < 0:
            raw_command(
                cmds
            )  # raises the plain path's one-line error (a value not finite, too many, no number)
            raise ValueError(f"RawCommand commands must be a flat sequence of finite numbers, got {cmds!r}")
        return nf


#: RawCommand transfers the intake reassembles at once (one per sender and transfer id: a bus carries one or
#: two; a start frame finding every slot taken clears them all, the decoder's flood guard)
INTAKE_SLOTS = 64
#: frames of one RawCommand transfer the intake holds: 32, over 5x the longest RawCommand (6 frames); a longer
#: transfer (no DroneCAN sender makes one) is counted in bad_frames and dropped
INTAKE_MAX_FRAMES = 32
#: int14 values a held transfer can carry ((32 * 7 - 2) * 8 // 14 = 126)
_INTAKE_MAX_VALUES = 128


@njit(cache=True)
def _finish(fdata, flens, nf, signature_crc, cmd_row, buf):
    """Check and decode one reassembled RawCommand transfer (frames ``fdata[f, :flens[f]]``, f < nf, tail
    bytes last) as decode_raw_command_datas does; the int14 values go to ``cmd_row``. Returns their count,
    or -1 where decode_raw_command_datas would raise (the caller hands the transfer to the plain decoder)."""
    start, total = join_transfer(fdata, flens, nf, signature_crc, buf)
    if start < 0:
        return -1
    nbits = 8 * (total - start)
    n = nbits // 14
    if nbits - 14 * n >= 8:
        return -1
    for k in range(n):
        v = np.int64(0)
        for b in range(14 * k, 14 * k + 14):  # MSB first
            v = (v << 1) | ((np.int64(buf[start + (b >> 3)]) >> (7 - (b & 7))) & 1)
        u = ((v & 0x3F) << 8) | (v >> 6)  # stored as low 8 bits then high 6
        cmd_row[k] = u - 0x4000 if u & 0x2000 else u
    return n


@njit(cache=True)
def _intake(ids, flags, lens, data, n, signature_crc, act_key, act_nf, act_len, act_data, out, buf):
    # long: one pass over a read's frames, the reassembly inlined so that a whole read is one compiled call
    """One read's frames (PackedFrames arrays, the first ``n``) through the RawCommand reassembly of
    TransferDecoder.feed (its rules, in a table of INTAKE_SLOTS transfers: ``act_*``) and the checks of
    decode_raw_command_datas. ``out`` (RawCommandIntake's arrays): ``route[:cnt[5]]`` the indices of the
    frames that are not classic RawCommands (the caller feeds those to its TransferDecoder), the decoded
    commands, the transfers the decoder must judge, the completion order and the counters (frames,
    decoded, bad_frames, commands, refused, other frames)."""
    route, cmds, cmd_n, order, ref_id, ref_nf, ref_len, ref_data, cnt = out
    for c in range(6):
        cnt[c] = 0
    n_done = 0
    for i in range(n):
        can_id = ids[i]
        if not message_frame_of(flags[i], can_id, RAW_COMMAND_DTID):
            route[cnt[5]] = i
            cnt[5] += 1
            continue
        cnt[0] += 1
        s = take_frame(can_id, data, lens, i, act_key, act_nf, act_len, act_data)
        if s == TAKE_BAD:
            cnt[2] += 1
            continue
        if s == TAKE_MORE:
            continue
        f_data, f_len, nf = transfer_frames(s, i, data, lens, act_data, act_len, act_nf)
        m = _finish(f_data, f_len, nf, signature_crc, cmds[cnt[3]], buf)
        if m >= 0:
            cmd_n[cnt[3]] = m
            order[n_done] = cnt[3]
            cnt[3] += 1
            cnt[1] += 1
        else:
            r = cnt[4]
            ref_id[r], ref_nf[r] = can_id, nf
            for f in range(nf):
                ref_len[r, f] = f_len[f]
                for b in range(f_len[f]):
                    ref_data[r, f, b] = f_data[f, b]
            order[n_done] = -1 - r
            cnt[4] += 1
        n_done += 1
    return n_done


class RawCommandIntake:
    """RawCommand transfers of a read (a bridge.can.driver.PackedFrames) reassembled and decoded in one
    compiled call, with TransferDecoder.feed's reassembly rules and decode_raw_command_datas' checks and
    values (tests/bridge/dronecan/test_raw_command_fast.py proves it against a TransferDecoder over random
    streams of good, damaged, interleaved and split transfers). After ``feed``: ``events()`` in completion
    order, ``others()`` the frames that are not classic RawCommands, ``counts`` what TransferDecoder would
    have counted for the RawCommand frames (frames, decoded, bad_frames)."""

    def __init__(self) -> None:
        self._act_key = np.full(INTAKE_SLOTS, -1, dtype=np.int64)
        self._act_nf = np.zeros(INTAKE_SLOTS, dtype=np.int64)
        self._act_len = np.zeros((INTAKE_SLOTS, INTAKE_MAX_FRAMES), dtype=np.int64)
        self._act_data = np.zeros((INTAKE_SLOTS, INTAKE_MAX_FRAMES, 64), dtype=np.uint8)
        self._buf = np.zeros(INTAKE_MAX_FRAMES * 64, dtype=np.int64)
        self._cnt = np.zeros(6, dtype=np.int64)
        self._cap = 0
        self._grow(64)
        from_ = np.zeros(1, dtype=np.int64)
        _intake(
            from_,
            from_,
            from_,
            np.zeros((1, 64), dtype=np.uint8),
            0,
            _SIGNATURE_CRC,
            self._act_key,
            self._act_nf,
            self._act_len,
            self._act_data,
            self._out,
            self._buf,
        )  # fmt: skip  (loads or compiles the kernel before any timed loop)
        self._n = 0
        self._done = 0

    def _grow(self, cap: int) -> None:
        self._cap = cap
        self._route = np.zeros(cap, dtype=np.int64)
        self._cmds = np.zeros((cap, _INTAKE_MAX_VALUES), dtype=np.int64)
        self._cmd_n = np.zeros(cap, dtype=np.int64)
        self._order = np.zeros(cap, dtype=np.int64)
        self._ref_id = np.zeros(cap, dtype=np.int64)
        self._ref_nf = np.zeros(cap, dtype=np.int64)
        self._ref_len = np.zeros((cap, INTAKE_MAX_FRAMES), dtype=np.int64)
        self._ref_data = np.zeros((cap, INTAKE_MAX_FRAMES, 64), dtype=np.uint8)
        self._out = (
            self._route, self._cmds, self._cmd_n, self._order, self._ref_id, self._ref_nf,
            self._ref_len, self._ref_data, self._cnt,
        )  # fmt: skip

    def feed(self, pk) -> int:
        """Run one read's frames (PackedFrames ``pk``) through; returns the transfers completed."""
        n = pk.n
        if n > self._cap:
            self._grow(max(n, 2 * self._cap))
        self._n = n
        self._done = _intake(
            pk.ids, pk.flags, pk.lens, pk.data, n, _SIGNATURE_CRC,
            self._act_key, self._act_nf, self._act_len, self._act_data, self._out, self._buf,
        )  # fmt: skip
        return self._done

    @property
    def counts(self) -> tuple[int, int, int]:
        """(frames, decoded, bad_frames) of the RawCommand frames of the last feed."""
        c = self._cnt
        return int(c[0]), int(c[1]), int(c[2])

    def events(self):
        """The last feed's completed transfers in order: (list of int14, None) decoded, or (None, (can_id,
        [frame data ...])) a transfer the plain decoder must judge (decode_raw_command_datas refuses it)."""
        cmds, cmd_n = self._cmds, self._cmd_n
        for e in self._order[: self._done].tolist():
            if e >= 0:
                yield cmds[e, : cmd_n[e]].tolist(), None
            else:
                r = -1 - e
                lens = self._ref_len[r, : self._ref_nf[r]].tolist()
                rows = self._ref_data[r]
                yield None, (int(self._ref_id[r]), [bytes(rows[f, :ln]) for f, ln in enumerate(lens)])

    def read(self, pk, decoder) -> tuple[list[list[int]], list]:
        """One read's frames (PackedFrames ``pk``) decoded as ``decoder`` (a bridge.dronecan.port
        TransferDecoder that wants RawCommand) would decode them fed one by one, and counted in its counters
        likewise: (the RawCommands' int14 lists in arrival order, the decoder's transfers of the other
        frames in order: a RawCommand in CAN FD frames, which dronecan decodes, is among these). A
        RawCommand the fast checks refuse is judged by ``decoder.decode`` (dronecan)."""
        self.feed(pk)
        frames, decoded, bad = self.counts
        c = decoder.counters
        c["frames"] += frames
        c["decoded"] += decoded
        c["bad_frames"] += bad
        cmds = []
        if self._done:
            key = (MSG_KIND, RAW_COMMAND_DTID)
            for cmd, refused in self.events():
                if refused is not None:
                    can_id, datas = refused
                    tr = decoder.decode([WireFrame(can_id, bytearray(d), True, 0.0, 0.0) for d in datas], key)
                    cmd = None if tr is None else list(tr.payload.cmd)
                if cmd is not None:
                    cmds.append(cmd)
        others = []
        if self._cnt[5]:
            feed = decoder.feed
            for i in self.others():
                tr = feed(pk.frame(i))
                if tr is not None:
                    others.append(tr)
        return cmds, others

    def others(self) -> list[int]:
        """Indices of the last feed's frames that are not classic RawCommand frames."""
        k = self._cnt[5]
        return self._route[:k].tolist() if k else []


def broadcast(node, msg, priority: int | None = None) -> None:
    """What ``node.broadcast(msg, priority)`` of a dronecan Node sends, without its per-call Transfer object
    (data type signature, bit-string framing and a Python CRC: ~60 % of its cost): the payload is still
    dronecan's own DSDL encoding (node_access.message_payload), the transfer id comes from the node's own
    counter. CAN FD nodes, nodes with transfer hooks and anonymous nodes go through node.broadcast."""
    t = dronecan.get_dronecan_data_type(msg)
    tid = classic_transfer_id(node, t.default_dtid)
    if tid is None:
        node.broadcast(msg, priority=priority)
        return
    can_id, frames = message_frames(
        message_payload(msg),
        t.default_dtid,
        t.base_crc,
        node.node_id,
        tid,
        priority or DEFAULT_TRANSFER_PRIORITY,
    )
    send = node.can_driver.send
    for data in frames:
        send(can_id, bytearray(data), extended=True)


class FastTransfer:
    """A received message transfer decoded by a fast decoder, read as its consumers read a dronecan Transfer:
    payload, data_type_id (the subclass's), source_node_id, transfer_id, transfer_priority, message_id and
    the first frame's timestamps."""

    __slots__ = (
        "message_id", "payload", "source_node_id", "transfer_id", "transfer_priority",
        "ts_monotonic", "ts_real",
    )  # fmt: skip
    service_not_message = False
    request_not_response = False
    data_type_id = -1

    def __init__(self, message_id: int, datas, ts_monotonic, ts_real, payload) -> None:
        self.message_id = message_id
        self.source_node_id = message_id & 0x7F
        self.transfer_priority = (message_id >> 24) & 0x1F
        self.transfer_id = datas[0][-1] & 0x1F
        self.ts_monotonic, self.ts_real = ts_monotonic, ts_real
        self.payload = payload


class RawCommandTransfer(FastTransfer):
    """A received RawCommand: payload.cmd (list of int14)."""

    __slots__ = ()
    data_type_id = RAW_COMMAND_DTID


class _Cmd:
    __slots__ = ("cmd",)

    def __init__(self, cmd: list[int]) -> None:
        self.cmd = cmd


@functools.lru_cache(maxsize=1024)
def _tails(n: int, tid: int) -> list[int]:
    """The tail bytes of an n-frame transfer with transfer id ``tid``: start on the first, end on the last,
    the toggle bit cleared on the first and alternating (DroneCAN v0). Callers must not change the list."""
    return [(0x80 if i == 0 else 0) | (0x40 if i == n - 1 else 0) | (0x20 * (i & 1)) | tid for i in range(n)]


def datas_payload(datas, signature_crc: int) -> bytes:
    """The payload bytes of one reassembled classic-CAN transfer given by its frames' data (each ending in its
    tail byte), with Transfer.from_frames' checks: one transfer id, start/end/toggle bits of every tail byte
    and, for a multi-frame transfer, the transfer CRC (CRC-16-CCITT seeded with the data type's
    ``signature_crc``, little endian in front). ValueError on the first check that fails."""
    if not datas:
        raise ValueError("no frames")
    last = len(datas) - 1
    if last == 0:
        d = datas[0]
        if not d or (d[-1] & 0xE0) != 0xC0:
            raise ValueError(f"bad tail byte on a single-frame transfer: {bytes(d[-1:])!r}")
        return bytes(d[:-1])
    tails = [d[-1] for d in datas]
    if tails != _tails(last + 1, tails[0] & 0x1F):
        want = _tails(last + 1, tails[0] & 0x1F)
        i = next(i for i, (a, b) in enumerate(zip(tails, want)) if a != b)
        raise ValueError(f"bad tail byte {tails[i]:#04x} on frame {i}")
    data = b"".join([d[:-1] for d in datas])
    crc = data[0] | (data[1] << 8)
    data = data[2:]
    if binascii.crc_hqx(data, signature_crc) != crc:
        raise ValueError("transfer CRC mismatch")
    return data


def transfer_payload(frames, signature_crc: int) -> bytes:
    """``datas_payload`` of reassembled dronecan transport.Frames (classic CAN)."""
    return datas_payload([f.bytes for f in frames], signature_crc)


def decode_raw_command_datas(message_id: int, datas, ts_monotonic=None, ts_real=None) -> RawCommandTransfer:
    """The RawCommand of one reassembled classic-CAN transfer given by its frames' data (what
    Transfer.from_frames accepts and decodes, with the same checks: tail bytes, toggle, transfer CRC, int14
    payload). ValueError otherwise, also for a RawCommand DSDL the plan does not match: the caller then
    decodes with dronecan."""
    if not RAW_COMMAND_PLAN_OK:
        raise ValueError("a RawCommand form the fast decoder leaves to dronecan")
    data = datas_payload(datas, _SIGNATURE_CRC)
    nbits = 8 * len(data)
    n = nbits // 14
    if nbits - 14 * n >= 8:  # dronecan's tail-array decoder needs 14 bits for any 8 left
        raise ValueError(f"{len(data)}-byte payload is not a whole number of int14")
    acc = int.from_bytes(data, "big") >> (nbits - 14 * n) if n else 0
    cmd = [0] * n
    for k in range(n - 1, -1, -1):
        chunk = acc & 0x3FFF
        acc >>= 14
        u = ((chunk & 0x3F) << 8) | (chunk >> 6)  # stored as low 8 bits then high 6
        cmd[k] = u - 0x4000 if u & 0x2000 else u
    return RawCommandTransfer(message_id, datas, ts_monotonic, ts_real, _Cmd(cmd))


def decode_raw_command_frames(frames) -> RawCommandTransfer:
    """``decode_raw_command_datas`` of reassembled dronecan transport.Frames; ValueError for CAN FD frames
    too (no tail array optimisation there: dronecan decodes them)."""
    if not frames or any(f.canfd for f in frames):
        raise ValueError("a RawCommand form the fast decoder leaves to dronecan")
    f0 = frames[0]
    return decode_raw_command_datas(f0.message_id, [f.bytes for f in frames], f0.ts_monotonic, f0.ts_real)
