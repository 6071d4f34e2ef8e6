"""Fast DroneCAN codecs of the two messages an ESC sends: uavcan.equipment.esc.Status (1034) and
uavcan.protocol.NodeStatus (341), payload bytes built and read with integer arithmetic and ``struct``.

dronecan stays the reference: ``esc_status_payload`` / ``node_status_payload`` give the bytes of
``msg._pack(tao=True)`` (zero-padded to whole bytes) and ``decode_esc_status_datas`` /
``decode_node_status_datas`` (``*_frames`` for dronecan transport.Frames) the values
``transport.Transfer.from_frames`` decodes, with the same checks
(tests/bridge/dronecan/test_esc_status_fast.py compares them over random and edge-case values).
dronecan's object model costs ~25 us per float16 field set and ~0.2 ms per Status decoded; these take a
few microseconds. ``bank_publish`` runs a whole simulated ESC bank's publish (every ESC's schedule, the due
Status and NodeStatus framed) in one compiled call over the bank's arrays. The rules followed (DSDL v0, as
dronecan implements them):

- fields in declaration order, each an n-bit unsigned pattern (two's complement for signed ints) written
  least significant byte first, every byte MSB first, the top (n mod 8) bits last; the fields are
  concatenated MSB first and the message zero-padded to whole bytes;
- saturated casts: integers clamp to their range, float16 clamps to +-65504 (so +-inf become +-65504, NaN
  stays NaN), then libuavcan's float32 -> float16 conversion (dronecan.transport.f16_from_f32) on the value
  rounded to float32; float16 -> float32 as dronecan.transport.f32_from_f16;
- esc.Status: uint32 error_count, float16 voltage, current, temperature, int18 rpm, uint7 power_rating_pct,
  uint5 esc_index (110 bits, 14 bytes, a 3-frame transfer); NodeStatus: uint32 uptime_sec, uint2 health,
  uint3 mode, uint3 sub_mode, uint16 vendor_specific_status_code (7 bytes, one frame).

Integer fields take ints (``operator.index``: bool and numpy integers too); anything else raises TypeError,
and the caller then goes through dronecan (which refuses it as well, or knows better).

The layouts above are checked against dronecan's own DSDL metadata at import (``dsdl_layout`` equal to
``ESC_STATUS_LAYOUT`` / ``NODE_STATUS_LAYOUT``); ids and signature CRCs come from it. A type whose DSDL
differs goes to dronecan whole: ``broadcast_payload`` refuses it and ``decode_esc_status_frames`` raises.
"""

from __future__ import annotations

import math
import operator
import struct

import dronecan
import numpy as np
from numba import njit

from bridge.dronecan.node_access import classic_transfer_id
from bridge.dronecan.raw_command_fast import (
    FastTransfer,
    datas_payload,
    dsdl_layout,
    message_frames,
)

ESC_STATUS = dronecan.uavcan.equipment.esc.Status
NODE_STATUS = dronecan.uavcan.protocol.NodeStatus
ESC_STATUS_DTID = ESC_STATUS.default_dtid  # 1034
ESC_STATUS_CRC = ESC_STATUS.base_crc
NODE_STATUS_DTID = NODE_STATUS.default_dtid  # 341
NODE_STATUS_CRC = NODE_STATUS.base_crc
ESC_STATUS_BITS = ESC_STATUS.get_max_bitlen()  # 110

#: what esc_status_payload / node_status_payload and decode_esc_status_frames implement
ESC_STATUS_LAYOUT = (
    ("error_count", "uint", 32, "saturated"),
    ("voltage", "float", 16, "saturated"),
    ("current", "float", 16, "saturated"),
    ("temperature", "float", 16, "saturated"),
    ("rpm", "int", 18, "saturated"),
    ("power_rating_pct", "uint", 7, "saturated"),
    ("esc_index", "uint", 5, "saturated"),
)
NODE_STATUS_LAYOUT = (
    ("uptime_sec", "uint", 32, "saturated"),
    ("health", "uint", 2, "saturated"),
    ("mode", "uint", 3, "saturated"),
    ("sub_mode", "uint", 3, "saturated"),
    ("vendor_specific_status_code", "uint", 16, "saturated"),
)
#: data type ids whose DSDL matches the codec here (the others are dronecan's alone)
PLAN_OK = {
    ESC_STATUS_DTID: dsdl_layout(ESC_STATUS) == ESC_STATUS_LAYOUT,
    NODE_STATUS_DTID: dsdl_layout(NODE_STATUS) == NODE_STATUS_LAYOUT,
}
F16_MAX = 65504.0  # largest finite float16: the saturated cast's bound

_F32 = struct.Struct("<f")
_U32 = struct.Struct("<I")
_MAGIC_F16 = 2.0**-112  # libuavcan's magic (15 << 23 as float32 bits)
_MAGIC_F32 = 2.0**112  # (254 - 15) << 23 as float32 bits
_WAS_INF_NAN = 2.0**16  # (127 + 16) << 23 as float32 bits
_index = operator.index


def _sat(v: int, lo: int, hi: int) -> int:
    return lo if v < lo else hi if v > hi else v


def f16_from_float(x: float) -> int:
    """float16 bits of ``x`` after dronecan's saturated cast: libuavcan's conversion of the float32 nearest
    to min(max(x, -65504), 65504) (NaN kept; dronecan.transport.f16_from_f32, bit for bit)."""
    x = float(x)
    if x > F16_MAX:
        x = F16_MAX
    elif x < -F16_MAX:
        x = -F16_MAX
    u = _U32.unpack(_F32.pack(x))[0]
    sign = u & 0x80000000
    u ^= sign
    if u >= 0x7F800000:  # NaN (inf cannot reach here after the cast)
        out = 0x7FFF if u > 0x7F800000 else 0x7C00
    else:
        f = _F32.unpack(_U32.pack(u & 0xFFFFF000))[0] * _MAGIC_F16
        u = _U32.unpack(_F32.pack(f))[0] + 0x1000
        if u > 0x0F800000:
            u = 0x0F800000
        out = (u >> 13) & 0xFFFF
    return out | (sign >> 16)


def float_from_f16(h: int) -> float:
    """The float (a float32 value) of float16 bits ``h`` (dronecan.transport.f32_from_f16, bit for bit)."""
    f = _F32.unpack(_U32.pack((h & 0x7FFF) << 13))[0] * _MAGIC_F32
    u = _U32.unpack(_F32.pack(f))[0]
    if f >= _WAS_INF_NAN:
        u |= 0xFF << 23
    return _F32.unpack(_U32.pack(u | ((h & 0x8000) << 16)))[0]


_F16_FLOATS: list[float | None] = [None] * 0x10000  # float_from_f16 per bit pattern, filled as met


def _f16_float(h: int) -> float:
    """float_from_f16(h), memoised per bit pattern (an ESC repeats its voltage and temperature patterns)."""
    v = _F16_FLOATS[h]
    if v is None:
        v = _F16_FLOATS[h] = float_from_f16(h)
    return v


def _le16(v: int) -> int:
    return ((v & 0xFF) << 8) | (v >> 8)


def _le32(v: int) -> int:
    return ((v & 0xFF) << 24) | (((v >> 8) & 0xFF) << 16) | (((v >> 16) & 0xFF) << 8) | (v >> 24)


#: esc.Status as bytes: error_count, voltage, current, temperature (the first 80 bits are whole little-endian
#: fields), then the 4 bytes of rpm (low byte, next byte, top 2 bits), power_rating_pct and esc_index
_STATUS = struct.Struct("<IHHHBBBB")


def esc_status_payload(
    error_count: int,
    voltage: float,
    current: float,
    temperature: float,
    rpm: int,
    power_rating_pct: int,
    esc_index: int,
) -> bytes:
    """The 14 payload bytes of esc.Status (V, A, K as float16; rpm int18; percent uint7; index uint5)."""
    ec = _sat(_index(error_count), 0, 0xFFFFFFFF)
    r = _sat(_index(rpm), -(1 << 17), (1 << 17) - 1) & 0x3FFFF
    pct = _sat(_index(power_rating_pct), 0, 127)
    idx = _sat(_index(esc_index), 0, 31)
    return _STATUS.pack(
        ec,
        f16_from_float(voltage),
        f16_from_float(current),
        f16_from_float(temperature),
        r & 0xFF,
        (r >> 8) & 0xFF,
        ((r >> 16) << 6) | (pct >> 1),
        ((pct & 1) << 7) | (idx << 2),  # + 2 bits of padding
    )


@njit(cache=True)
def _f16_bits(x):
    """f16_from_float in compiled form, step for step (float32 roundings by np.float32, bits by view)."""
    if x > F16_MAX:
        x = F16_MAX
    elif x < -F16_MAX:
        x = -F16_MAX
    u = np.int64(np.array([np.float32(x)]).view(np.uint32)[0])
    sign = u & 0x80000000
    u ^= sign
    if u >= 0x7F800000:
        out = 0x7FFF if u > 0x7F800000 else 0x7C00
    else:
        f = np.float64(np.array([np.uint32(u & 0xFFFFF000)]).view(np.float32)[0]) * _MAGIC_F16
        u = np.int64(np.array([np.float32(f)]).view(np.uint32)[0]) + 0x1000
        if u > 0x0F800000:
            u = 0x0F800000
        out = (u >> 13) & 0xFFFF
    return out | (sign >> 16)


@njit(cache=True)
def _status_frames_into(ec, voltage, current, temperature, rpm, pct, idx, tail0, crc_table, out):
    """esc.Status's 14 payload bytes (esc_status_payload) and its three classic frames (message_frames: the
    transfer CRC seeded with the type's signature CRC in front, 7 + 7 + 2 bytes, each with its tail byte;
    ``tail0``: the transfer id, the toggle and start/end bits are added here) into ``out`` (19 bytes)."""
    ec = 0 if ec < 0 else (0xFFFFFFFF if ec > 0xFFFFFFFF else ec)
    r = -(1 << 17) if rpm < -(1 << 17) else ((1 << 17) - 1 if rpm > (1 << 17) - 1 else rpm)
    r &= 0x3FFFF
    pct = 0 if pct < 0 else (127 if pct > 127 else pct)
    idx = 0 if idx < 0 else (31 if idx > 31 else idx)
    p = np.empty(14, dtype=np.int64)
    p[0], p[1], p[2], p[3] = ec & 0xFF, (ec >> 8) & 0xFF, (ec >> 16) & 0xFF, (ec >> 24) & 0xFF
    h = _f16_bits(voltage)
    p[4], p[5] = h & 0xFF, h >> 8
    h = _f16_bits(current)
    p[6], p[7] = h & 0xFF, h >> 8
    h = _f16_bits(temperature)
    p[8], p[9] = h & 0xFF, h >> 8
    p[10], p[11] = r & 0xFF, (r >> 8) & 0xFF
    p[12] = ((r >> 16) << 6) | (pct >> 1)
    p[13] = ((pct & 1) << 7) | (idx << 2)
    crc = np.int64(ESC_STATUS_CRC)
    for j in range(14):
        crc = ((crc << 8) & 0xFFFF) ^ crc_table[((crc >> 8) ^ p[j]) & 0xFF]
    out[0], out[1] = crc & 0xFF, crc >> 8
    for j in range(5):
        out[2 + j] = p[j]
    out[7] = 0x80 | tail0
    for j in range(7):
        out[8 + j] = p[5 + j]
    out[15] = 0x20 | tail0
    out[16], out[17] = p[12], p[13]
    out[18] = 0x40 | tail0


#: bank_publish's per-ESC rows: fault codes, the integer and float figures, the schedule columns
FAULT_NONE, FAULT_SILENT, FAULT_ERROR = 0, 1, 2
IV_ERRORS, IV_RPM, IV_PCT, IV_INDEX, IV_NODE, IV_TID_STATUS, IV_TID_NODE, IV_FAULT, IV_LEN = range(9)
FV_VOLTAGE, FV_CURRENT, FV_TEMP, FV_NEXT_STATUS, FV_NEXT_NODE, FV_LEN = range(6)
#: bank_publish's scalars (float64): now, status period, NodeStatus period, t0 of the uptime, stagger (1/0);
#: out: the earliest next due time, Status sent, NodeStatus sent
SC_NOW, SC_PERIOD, SC_NODE_PERIOD, SC_T0, SC_STAGGER, SC_NEXT_DUE, SC_SENT, SC_NODE_SENT, SC_LEN = range(9)
#: frames one ESC can put out per publish: a 3-frame esc.Status and a 1-frame NodeStatus
FRAMES_PER_ESC = 4
_PRIORITY = dronecan.node.DEFAULT_TRANSFER_PRIORITY & 0x1F


@njit(cache=True)
def bank_publish(sc, iv, fv, crc_table, scratch, frame_ids, frame_data, frame_len, transfers):
    """The simulated ESC bank's publish at ``sc[SC_NOW]``, ESC by ESC in order (vehicle_sim.faces.esc_nodes):
    a schedule not yet set (NaN) starts at now + k/n of its period (stagger) or now; a silent ESC sends
    nothing and its schedules run on; a due esc.Status (an "error" ESC's error_count up by one first) and
    then a due NodeStatus (uptime in whole s since t0, health ERROR / WARNING after errors / OK, mode
    OPERATIONAL) are framed with the ESC's transfer ids (taken and advanced), each schedule moved one period
    on (to now + one period after a clock jump). The classic frames (priority DEFAULT_TRANSFER_PRIORITY) go
    to frame_ids / frame_data / frame_len in order, each transfer's (ESC position, 0 Status / 1 NodeStatus,
    its first frame, its frame count) to a row of ``transfers``; returns the transfer count. sc gets the
    earliest next due time and the sent counts. The frames are dronecan's Node.broadcast's of the same
    messages (tests/vehicle_sim/faces/test_esc_nodes.py, against the bank's rules written plainly)."""
    # long: the whole schedule and both message framings of every ESC in one compiled call
    now, period, node_period = sc[SC_NOW], sc[SC_PERIOD], sc[SC_NODE_PERIOD]
    n = iv.shape[0]
    nt = 0
    nf = 0
    sent = 0
    node_sent = 0
    for k in range(n):
        if math.isnan(fv[k, FV_NEXT_STATUS]):
            phase = k / n if sc[SC_STAGGER] != 0.0 else 0.0
            fv[k, FV_NEXT_STATUS] = now + period * phase
            fv[k, FV_NEXT_NODE] = now + node_period * phase
        if iv[k, IV_FAULT] == FAULT_SILENT:
            while fv[k, FV_NEXT_STATUS] <= now:
                fv[k, FV_NEXT_STATUS] += period
            while fv[k, FV_NEXT_NODE] <= now:
                fv[k, FV_NEXT_NODE] += node_period
            continue
        if now >= fv[k, FV_NEXT_STATUS]:
            if iv[k, IV_FAULT] == FAULT_ERROR:
                iv[k, IV_ERRORS] = min(iv[k, IV_ERRORS] + 1, 0xFFFFFFFF)
            tid = iv[k, IV_TID_STATUS]
            iv[k, IV_TID_STATUS] = (tid + 1) & 0x1F
            _status_frames_into(
                iv[k, IV_ERRORS],
                fv[k, FV_VOLTAGE],
                fv[k, FV_CURRENT],
                fv[k, FV_TEMP],
                iv[k, IV_RPM],
                iv[k, IV_PCT],
                iv[k, IV_INDEX],
                tid & 0x1F,
                crc_table,
                scratch,
            )
            can_id = (_PRIORITY << 24) | (ESC_STATUS_DTID << 8) | iv[k, IV_NODE]
            for j in range(3):
                frame_ids[nf + j] = can_id
            for j in range(16):
                frame_data[nf + j // 8, j % 8] = scratch[j]
            for j in range(3):
                frame_data[nf + 2, j] = scratch[16 + j]
            frame_len[nf], frame_len[nf + 1], frame_len[nf + 2] = 8, 8, 3
            transfers[nt, 0], transfers[nt, 1], transfers[nt, 2], transfers[nt, 3] = k, 0, nf, 3
            nf += 3
            nt += 1
            sent += 1
            fv[k, FV_NEXT_STATUS] += period
            if fv[k, FV_NEXT_STATUS] <= now:
                fv[k, FV_NEXT_STATUS] = now + period
        if now >= fv[k, FV_NEXT_NODE]:
            up = np.int64(now - sc[SC_T0]) if now - sc[SC_T0] > 0.0 else np.int64(0)
            up = min(up, 0xFFFFFFFF)
            if iv[k, IV_FAULT] == FAULT_ERROR:
                health = 2
            elif iv[k, IV_ERRORS] != 0:
                health = 1
            else:
                health = 0
            tid = iv[k, IV_TID_NODE]
            iv[k, IV_TID_NODE] = (tid + 1) & 0x1F
            frame_ids[nf] = (_PRIORITY << 24) | (NODE_STATUS_DTID << 8) | iv[k, IV_NODE]
            frame_len[nf] = 8
            frame_data[nf, 0], frame_data[nf, 1] = up & 0xFF, (up >> 8) & 0xFF
            frame_data[nf, 2], frame_data[nf, 3] = (up >> 16) & 0xFF, (up >> 24) & 0xFF
            frame_data[nf, 4] = health << 6  # mode OPERATIONAL (0), sub_mode 0
            frame_data[nf, 5], frame_data[nf, 6] = 0, 0  # vendor specific status code 0
            frame_data[nf, 7] = 0xC0 | (tid & 0x1F)
            transfers[nt, 0], transfers[nt, 1], transfers[nt, 2], transfers[nt, 3] = k, 1, nf, 1
            nf += 1
            nt += 1
            node_sent += 1
            fv[k, FV_NEXT_NODE] += node_period
            if fv[k, FV_NEXT_NODE] <= now:
                fv[k, FV_NEXT_NODE] = now + node_period
    due = math.inf
    for k in range(n):
        due = min(due, fv[k, FV_NEXT_STATUS], fv[k, FV_NEXT_NODE])
    sc[SC_NEXT_DUE] = due
    sc[SC_SENT] = sent
    sc[SC_NODE_SENT] = node_sent
    return nt


def node_status_payload(uptime_sec: int, health: int, mode: int, sub_mode: int = 0, vendor: int = 0) -> bytes:
    """The 7 payload bytes of NodeStatus (uptime s uint32, health uint2, mode uint3, sub_mode uint3, vendor
    specific status code uint16)."""
    acc = _le32(_sat(_index(uptime_sec), 0, 0xFFFFFFFF))
    acc = (acc << 2) | _sat(_index(health), 0, 3)
    acc = (acc << 3) | _sat(_index(mode), 0, 7)
    acc = (acc << 3) | _sat(_index(sub_mode), 0, 7)
    acc = (acc << 16) | _le16(_sat(_index(vendor), 0, 0xFFFF))
    return acc.to_bytes(7, "big")


def broadcast_payload(
    node, payload: bytes, dtid: int, signature_crc: int, priority: int | None = None
) -> bool:
    """Send the DSDL ``payload`` of a message of type ``dtid`` from a dronecan Node as node.broadcast would
    (the node's own transfer-id counter, classic CAN frames). False, nothing sent, for nodes this does not
    handle (CAN FD, transfer hooks, anonymous, a type whose DSDL the codec does not match): the caller then
    uses node.broadcast."""
    if not PLAN_OK.get(dtid, True):
        return False
    tid = classic_transfer_id(node, dtid)
    if tid is None:
        return False
    prio = priority or dronecan.node.DEFAULT_TRANSFER_PRIORITY
    can_id, frames = message_frames(payload, dtid, signature_crc, node.node_id, tid, prio)
    driver = node.can_driver
    send_transfer = getattr(driver, "send_transfer", None)  # bridge.can drivers: the frames in one call
    if send_transfer is not None:
        send_transfer(can_id, frames, True)
        return True
    for data in frames:
        driver.send(can_id, bytearray(data), extended=True)
    return True


# --------------------------------------------------------------------------------------------- decoding
class EscStatusPayload:
    """The fields of a decoded esc.Status, named as dronecan's (temperature in K)."""

    __slots__ = (
        "current", "error_count", "esc_index", "power_rating_pct", "rpm", "temperature", "voltage",
    )  # fmt: skip

    def __init__(self, error_count, voltage, current, temperature, rpm, power_rating_pct, esc_index) -> None:
        self.error_count, self.voltage, self.current = error_count, voltage, current
        self.temperature, self.rpm = temperature, rpm
        self.power_rating_pct, self.esc_index = power_rating_pct, esc_index


class EscStatusTransfer(FastTransfer):
    """A received esc.Status: payload (EscStatusPayload)."""

    __slots__ = ()
    data_type_id = ESC_STATUS_DTID


def decode_esc_status_datas(message_id: int, datas, ts_monotonic=None, ts_real=None) -> EscStatusTransfer:
    """The esc.Status of one reassembled classic-CAN transfer given by its frames' data, with
    Transfer.from_frames' checks (tail bytes, toggle, transfer CRC, at least 110 payload bits; extra bytes
    ignored). ValueError otherwise, also for a DSDL the codec does not match (then dronecan decodes)."""
    if not PLAN_OK[ESC_STATUS_DTID]:
        raise ValueError("a DSDL the codec does not match: decode with dronecan")
    data = datas_payload(datas, ESC_STATUS_CRC)
    if 8 * len(data) < ESC_STATUS_BITS:
        raise ValueError(f"{len(data)}-byte payload is too short for esc.Status")
    ec, volt, cur, temp, b10, b11, b12, b13 = _STATUS.unpack_from(data)
    r = b10 | (b11 << 8) | ((b12 >> 6) << 16)  # as sent: low byte, next byte, top 2 bits
    rpm = r - (1 << 18) if r & 0x20000 else r
    pct = ((b12 & 0x3F) << 1) | (b13 >> 7)
    return esc_status_transfer(
        message_id,
        datas[0][-1] & 0x1F,
        ec,
        volt,
        cur,
        temp,
        rpm,
        pct,
        (b13 >> 2) & 0x1F,
        ts_monotonic,
        ts_real,
    )


def esc_status_transfer(
    message_id: int, tid: int, ec, volt, cur, temp, rpm, pct, idx, ts_monotonic=None, ts_real=None
) -> EscStatusTransfer:
    """The EscStatusTransfer of a checked esc.Status from its raw fields (the float16 ones as bit patterns),
    as decode_esc_status_datas and bridge.dronecan.status_intake's accepted transfers give them."""
    payload = EscStatusPayload(ec, _f16_float(volt), _f16_float(cur), _f16_float(temp), rpm, pct, idx)
    # FastTransfer reads the transfer id off its first frame's tail byte: a one-byte stand-in carries it
    return EscStatusTransfer(message_id, ((tid,),), ts_monotonic, ts_real, payload)


def decode_esc_status_frames(frames) -> EscStatusTransfer:
    """``decode_esc_status_datas`` of reassembled dronecan transport.Frames; ValueError for CAN FD frames
    too (the caller then uses dronecan)."""
    if not frames or any(f.canfd for f in frames):
        raise ValueError("CAN FD transfer: decode with dronecan")
    f0 = frames[0]
    return decode_esc_status_datas(f0.message_id, [f.bytes for f in frames], f0.ts_monotonic, f0.ts_real)


class NodeStatusPayload:
    """The fields of a decoded NodeStatus, named as dronecan's."""

    __slots__ = ("health", "mode", "sub_mode", "uptime_sec", "vendor_specific_status_code")

    def __init__(self, uptime_sec, health, mode, sub_mode, vendor) -> None:
        self.uptime_sec, self.health, self.mode, self.sub_mode = uptime_sec, health, mode, sub_mode
        self.vendor_specific_status_code = vendor


class NodeStatusTransfer(FastTransfer):
    """A received NodeStatus: payload (NodeStatusPayload)."""

    __slots__ = ()
    data_type_id = NODE_STATUS_DTID


def decode_node_status_datas(message_id: int, datas, ts_monotonic=None, ts_real=None) -> NodeStatusTransfer:
    """The NodeStatus of one reassembled classic-CAN transfer given by its frames' data (7 payload bytes: one
    frame; a longer transfer's extra bytes ignored, as dronecan does), with Transfer.from_frames' checks.
    ValueError otherwise (a DSDL the codec does not match too: the caller then uses dronecan)."""
    if not PLAN_OK[NODE_STATUS_DTID]:
        raise ValueError("a DSDL the codec does not match: decode with dronecan")
    data = datas_payload(datas, NODE_STATUS_CRC)
    if len(data) < 7:
        raise ValueError(f"{len(data)}-byte payload is too short for NodeStatus")
    b4 = data[4]
    payload = NodeStatusPayload(
        data[0] | (data[1] << 8) | (data[2] << 16) | (data[3] << 24),
        b4 >> 6,
        (b4 >> 3) & 7,
        b4 & 7,
        data[5] | (data[6] << 8),
    )
    return NodeStatusTransfer(message_id, datas, ts_monotonic, ts_real, payload)


def decode_node_status_frames(frames) -> NodeStatusTransfer:
    """``decode_node_status_datas`` of reassembled dronecan transport.Frames (ValueError for CAN FD)."""
    if not frames or any(f.canfd for f in frames):
        raise ValueError("CAN FD transfer: decode with dronecan")
    f0 = frames[0]
    return decode_node_status_datas(f0.message_id, [f.bytes for f in frames], f0.ts_monotonic, f0.ts_real)


__all__ = [
    "ESC_STATUS_CRC",
    "ESC_STATUS_DTID",
    "NODE_STATUS_CRC",
    "NODE_STATUS_DTID",
    "EscStatusTransfer",
    "NodeStatusTransfer",
    "broadcast_payload",
    "decode_esc_status_datas",
    "decode_esc_status_frames",
    "decode_node_status_datas",
    "decode_node_status_frames",
    "esc_status_payload",
    "f16_from_float",
    "float_from_f16",
    "node_status_payload",
]
