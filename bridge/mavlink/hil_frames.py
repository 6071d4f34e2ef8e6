"""Compiled MAVLink 2 framing of the HIL link's messages: whole frames in one numba call, byte-identical to
pymavlink.

Why: at 250 IMU ticks per simulated second the link framed and parsed each message in Python (argument
tuples, struct packing, header objects, a message object per frame: ~30 Python objects per HIL_SENSOR on
each side), a large share of a lockstep run's CPU. Here a message type is a row of ``PLANS``, derived once
from pymavlink's generated metadata (``unpacker.format``, ``ordered_fieldnames``, ``crc_extra``), and a
message is its wire-order scalars as float64 (columns by field name in ``FIELD_INDEX``: arrays and char[]
fields flattened, one value per element / byte), which holds every field of these types exactly (float32s,
integers below 2**53; the scan also hands out the 64-bit fields exactly, see ``scan_frames``).

- ``encode_frame``: one frame of a type from its wire values (header with seq/sysid/compid, the payload
  with MAVLink 2's truncation of trailing zero bytes (one byte stays), X.25 CRC with crc_extra). Values
  pymavlink's struct packing refuses (a float beyond float32, an integer out of its field's range or not
  integral) and 64-bit integers beyond 2**53 return -1: the caller hands the message to pymavlink, which
  frames it or raises as it always did. (The one leniency: an integral float in an integer field is
  framed, where struct would refuse a float; the builders pass ints.)
- ``encode_hil_sensor``: the per-tick HIL_SENSOR straight from the IMU sample's arrays.
- ``encode_controls``: the autopilot's HIL_ACTUATOR_CONTROLS, commands clamped to [-1, 1] (non-finite -> 0,
  16 slots) and framed in one call.
- ``scan_frames``: the leading frames of a byte string that are complete, unsigned (incompat flags 0),
  of an accepted type, no longer than the type's payload and CRC-valid, as a float64 value matrix (a fresh
  array per call, so views of it may be kept); it stops at the first other byte and says where, and the
  caller gives the rest to pymavlink's robust parser (junk, signing, other ids, partial frames).

tests/bridge/mavlink/test_mavlink_fast.py proves each against pymavlink's encoder and parser on random and
edge values (trailing zeros, NaN, inf, -0.0, extension fields, seq wrap, 64-bit integers beyond 2**53, partial
frames, junk, signed frames). Four entry kernels (each adds cold compile time; cache=True makes later
processes load them); ``warm_up`` loads them where HilServer and HilClient are built, before a timed loop.
"""

from __future__ import annotations

import re

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as mavlink2

__all__ = [
    "FIELD_INDEX",
    "HIL_TYPES",
    "PLANS",
    "PLAN_INDEX",
    "encode_controls",
    "encode_frame",
    "encode_hil_sensor",
    "scan_frames",
    "warm_up",
]

#: the message types of the HIL link (simulator <-> autopilot), in PLANS row order
HIL_TYPES: tuple[type, ...] = (
    mavlink2.MAVLink_hil_sensor_message,
    mavlink2.MAVLink_hil_state_quaternion_message,
    mavlink2.MAVLink_odometry_message,
    mavlink2.MAVLink_hil_gps_message,
    mavlink2.MAVLink_scaled_pressure_message,
    mavlink2.MAVLink_named_value_int_message,
    mavlink2.MAVLink_hil_actuator_controls_message,
    mavlink2.MAVLink_heartbeat_message,
)

# scalar codes of a wire field (one per element / char byte): size in bytes, signedness, float
_F32, _F64, _U8, _I8, _U16, _I16, _U32, _I32, _U64, _I64, _CHAR = range(11)
_CODE = {"f": _F32, "d": _F64, "B": _U8, "b": _I8, "H": _U16, "h": _I16, "I": _U32, "i": _I32}
_CODE |= {"Q": _U64, "q": _I64, "s": _CHAR, "c": _CHAR}
_HEAD = 4  # PLANS columns before the codes: msgid, payload size, crc_extra, number of wire scalars
_HDR_LEN = 10
_MAGIC_V2 = 0xFD


def _wire_codes(cls: type) -> list[int]:
    """One code per wire scalar, from pymavlink's struct format (``<QfffI...``, ``16f``, ``10s``)."""
    codes: list[int] = []
    for count, ch in re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format.lstrip("<")):
        codes += [_CODE[ch]] * (int(count) if count else 1)
    return codes


def _fields(cls: type) -> dict[str, tuple[int, int]]:
    """Field name -> (first wire scalar, count) of a type."""
    out, j = {}, 0
    for name, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        out[name] = (j, max(1, n))
        j += max(1, n)
    return out


_N_MAX = max(len(_wire_codes(c)) for c in HIL_TYPES)
#: one row per HIL_TYPES entry: msgid, payload size, crc_extra, n wire scalars, then the scalar codes
PLANS = np.full((len(HIL_TYPES), _HEAD + _N_MAX), -1, dtype=np.int64)
for _i, _c in enumerate(HIL_TYPES):
    _codes = _wire_codes(_c)
    if _c.unpacker.size != sum((4, 8, 1, 1, 2, 2, 4, 4, 8, 8, 1)[k] for k in _codes):
        raise RuntimeError(f"{_c.msgname}: struct format {_c.unpacker.format} not understood")
    PLANS[_i, :_HEAD] = (_c.id, _c.unpacker.size, _c.crc_extra, len(_codes))
    PLANS[_i, _HEAD : _HEAD + len(_codes)] = _codes
#: message class -> PLANS row; msgid -> PLANS row
PLAN_INDEX: dict[type | int, int] = {c: i for i, c in enumerate(HIL_TYPES)} | {
    c.id: i for i, c in enumerate(HIL_TYPES)
}
#: PLANS row -> {field name: (first wire scalar, count)}
FIELD_INDEX: tuple[dict[str, tuple[int, int]], ...] = tuple(_fields(c) for c in HIL_TYPES)
_SIZE = np.array((4, 8, 1, 1, 2, 2, 4, 4, 8, 8, 1), dtype=np.int64)


# ------------------------------------------------------------------------------------------------ helpers
@njit(cache=True)
def _crc(buf, start, end, extra):
    """X.25 / CRC-16-MCRF4XX of buf[start:end] then the crc_extra byte (MAVLink's checksum)."""
    crc = 0xFFFF
    for i in range(start, end + 1):
        b = buf[i] if i < end else extra
        tmp = (b ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


@njit(cache=True)
def _int_range(code):
    """(lo, hi) of an integer code, as float64 (64-bit ones limited to what a float64 holds exactly)."""
    if code == _U8 or code == _CHAR:
        return 0.0, 255.0
    if code == _I8:
        return -128.0, 127.0
    if code == _U16:
        return 0.0, 65535.0
    if code == _I16:
        return -32768.0, 32767.0
    if code == _U32:
        return 0.0, 4294967295.0
    if code == _I32:
        return -2147483648.0, 2147483647.0
    if code == _U64:
        return 0.0, 9007199254740991.0
    return -9007199254740991.0, 9007199254740991.0


@njit(cache=True)
def _frame_into(buf, pos, plans, p, vals, seq, sysid, compid, s4, s8):
    """Write one frame of PLANS row p with wire values vals at buf[pos]; the new end, or -1 when a value
    does not fit its field as struct would have it (buf then holds junk past pos, unsent)."""
    size = plans[p, 1]
    nf = plans[p, 3]
    off = pos + _HDR_LEN
    f4 = s4.view(np.float32)
    f8 = s8.view(np.float64)
    for j in range(nf):
        code = plans[p, _HEAD + j]
        v = vals[j]
        if code == _F32:
            f = np.float32(v)
            if np.isinf(f) and not np.isinf(v):  # struct: "float too large to pack with f format"
                return -1
            f4[0] = f
            bits = np.int64(s4[0])
            n = 4
        elif code == _F64:
            f8[0] = v
            bits = np.int64(s8[0])
            n = 8
        else:
            lo, hi = _int_range(code)
            if not (lo <= v <= hi) or v != np.floor(v):  # NaN fails too
                return -1
            bits = np.int64(v)
            n = _SIZE[code]
        for b in range(n):
            buf[off + b] = (bits >> (8 * b)) & 0xFF
        off += n
    plen = size
    while plen > 1 and buf[pos + _HDR_LEN + plen - 1] == 0:  # MAVLink 2: trailing zeros not sent
        plen -= 1
    msgid = plans[p, 0]
    buf[pos] = _MAGIC_V2
    buf[pos + 1] = plen
    buf[pos + 2] = 0
    buf[pos + 3] = 0
    buf[pos + 4] = seq & 0xFF
    buf[pos + 5] = sysid & 0xFF
    buf[pos + 6] = compid & 0xFF
    buf[pos + 7] = msgid & 0xFF
    buf[pos + 8] = (msgid >> 8) & 0xFF
    buf[pos + 9] = (msgid >> 16) & 0xFF
    end = pos + _HDR_LEN + plen
    crc = _crc(buf, pos + 1, end, plans[p, 2])
    buf[end] = crc & 0xFF
    buf[end + 1] = crc >> 8
    return end + 2


# ------------------------------------------------------------------------------------------------ kernels
@njit(cache=True)
def encode_frame(buf, pos, plans, p, vals, seq, sysid, compid):
    """One frame of PLANS row p (wire values vals, float64) at buf[pos]: the new end, or -1 (module doc).
    buf: uint8, at least pos + 12 + the payload size long."""
    return _frame_into(
        buf, pos, plans, p, vals, seq, sysid, compid, np.empty(1, np.uint32), np.empty(1, np.uint64)
    )


@njit(cache=True)
def encode_hil_sensor(buf, pos, plans, p, seq, sysid, compid, t_us, accel, gyro, mag, pfields, bits):
    """HIL_SENSOR (PLANS row p) at buf[pos]: time_usec, accel, gyro, mag (3 each), pfields = (abs_pressure
    hPa, pressure_alt m, temperature degC), diff_pressure 0, fields_updated bits, id 0. The new end or -1."""
    v = np.zeros(17)
    v[0] = t_us
    for i in range(3):
        v[1 + i] = accel[i]
        v[4 + i] = gyro[i]
        v[7 + i] = mag[i]
    v[10] = pfields[0]
    v[12] = pfields[1]
    v[13] = pfields[2]
    v[14] = bits
    return _frame_into(
        buf, pos, plans, p, v, seq, sysid, compid, np.empty(1, np.uint32), np.empty(1, np.uint64)
    )


@njit(cache=True)
def encode_controls(buf, plans, p, seq, sysid, compid, t_us, commands, mode, flags):
    """HIL_ACTUATOR_CONTROLS (PLANS row p) at buf[0]: the first 16 commands clamped to [-1, 1], a non-finite
    one as 0, the other slots 0. The frame's length, or -1 (a time or flags out of range)."""
    v = np.zeros(19)
    v[0] = t_us
    v[1] = flags
    for i in range(min(16, commands.shape[0])):
        c = commands[i]
        v[2 + i] = (-1.0 if c < -1.0 else 1.0 if c > 1.0 else c) if np.isfinite(c) else 0.0
    v[18] = mode
    return _frame_into(
        buf, 0, plans, p, v, seq, sysid, compid, np.empty(1, np.uint32), np.empty(1, np.uint64)
    )


@njit(cache=True)
def scan_frames(data, plans, accept):
    """The leading frames of data (uint8) that are whole MAVLink 2 frames, unsigned (incompat flags 0), of a
    PLANS row with accept[row], no longer than its payload and CRC-valid. Returns (count, bytes used, vals,
    info): vals[k] the wire values of frame k (float64, the payload zero-extended as MAVLink 2 truncates it),
    info[k] = (row, seq, sysid, compid, payload bytes 0-7 and 8-15 as int64: the exact bits of the 64-bit
    fields these types start with, time_usec and HIL_ACTUATOR_CONTROLS' flags).
    Stops, without consuming it, at the first byte that does not start such a frame."""
    n = data.shape[0]
    starts = np.empty(n // 12 + 1, np.int64)
    rows = np.empty(n // 12 + 1, np.int64)
    k = 0
    i = 0
    np_ = plans.shape[0]
    while i + _HDR_LEN + 2 <= n:
        if data[i] != _MAGIC_V2 or data[i + 2] != 0:
            break
        mlen = data[i + 1]
        end = i + _HDR_LEN + mlen + 2
        if end > n:
            break
        msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        p = -1
        for r in range(np_):
            if plans[r, 0] == msgid:
                p = r
                break
        if p < 0 or not accept[p] or mlen > plans[p, 1]:
            break
        if (data[end - 2] | (data[end - 1] << 8)) != _crc(data, i + 1, end - 2, plans[p, 2]):
            break
        starts[k] = i
        rows[k] = p
        k += 1
        i = end
    used = i
    vals = np.zeros((k, plans.shape[1] - _HEAD))
    info = np.empty((k, 6), np.int64)
    s4 = np.empty(1, np.uint32)
    s8 = np.empty(1, np.uint64)
    f4 = s4.view(np.float32)
    f8 = s8.view(np.float64)
    pay = np.zeros(256, np.uint8)
    for f in range(k):
        i = starts[f]
        p = rows[f]
        mlen = data[i + 1]
        size = plans[p, 1]
        for b in range(max(size, 16)):  # (mlen <= size; the words below read bytes 0-15)
            pay[b] = data[i + _HDR_LEN + b] if b < mlen else 0
        info[f, 0] = p
        info[f, 1] = data[i + 4]
        info[f, 2] = data[i + 5]
        info[f, 3] = data[i + 6]
        for w in range(2):
            word = np.uint64(0)
            for b in range(8):
                word |= np.uint64(pay[8 * w + b]) << np.uint64(8 * b)
            info[f, 4 + w] = np.int64(word)
        off = 0
        for j in range(plans[p, 3]):
            code = plans[p, _HEAD + j]
            m = _SIZE[code]
            u = np.uint64(0)
            for b in range(m):
                u |= np.uint64(pay[off + b]) << np.uint64(8 * b)
            off += m
            if code == _F32:
                s4[0] = np.uint32(u)
                vals[f, j] = f4[0]
            elif code == _F64:
                s8[0] = u
                vals[f, j] = f8[0]
            elif code == _I8 or code == _I16 or code == _I32 or code == _I64:
                shift = np.uint64(64 - 8 * m)
                vals[f, j] = np.int64(u << shift) >> np.int64(shift)
            else:
                vals[f, j] = u
    return k, used, vals, info


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernels once per process, before a timed loop. Idempotent."""
    global _warm
    if _warm:
        return
    buf = np.zeros(512, np.uint8)
    z3 = np.zeros(3)
    end = encode_hil_sensor(buf, 0, PLANS, 0, 0, 1, 1, 4000, z3, z3, z3, z3, 0)
    end = encode_frame(buf, end, PLANS, 4, np.zeros(_N_MAX), 0, 1, 1)
    n = encode_controls(buf[end:], PLANS, PLAN_INDEX[mavlink2.MAVLink_hil_actuator_controls_message], 0, 1, 1,
                        4000, z3, 0, 1)  # fmt: skip
    accept = np.ones(len(HIL_TYPES), np.bool_)
    scan_frames(buf[: end + n], PLANS, accept)
    # and on a read-only buffer, as MavCodec.decode_frames scans a read (np.frombuffer of its bytes): a
    # signature of its own, else loaded at the first read (15-30 ms inside a timed loop)
    scan_frames(np.frombuffer(buf[: end + n].tobytes(), np.uint8), PLANS, accept)
    _warm = True
