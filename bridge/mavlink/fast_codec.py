"""Fast MAVLink 2 encode/decode for the HIL link's hot messages, byte-identical to pymavlink.

pymavlink builds a message object, a header object and several bytearrays per frame; at a few hundred frames
per simulated second that is a large share of a lockstep run's CPU. Here each message type gets a plan
derived once from pymavlink's own generated metadata (``ordered_fieldnames``, ``array_lengths``,
``orders``, ``lengths``, ``unpacker``, ``crc_extra``) and pymavlink's own CRC (``x25crc`` /
CRC-16/MCRF4XX with crc_extra):

- ``FastEncoder.encode(cls, args)``: constructor-order field values -> one MAVLink 2 frame (unsigned,
  trailing payload zeros truncated as pymavlink does, the sequence number of the pymavlink MAVLink object
  it is given, which pymavlink's ``pack`` does not advance either).
- ``split_fast(data)``: leading complete, unsigned, CRC-valid v2 frames of the types in FAST_TYPES decoded
  into real pymavlink message objects (same fields, header, ``_msgbuf``, ``_payload``, ``_crc``); it stops
  at the first byte it does not handle and returns the offset, and the caller gives the rest to pymavlink
  (junk, CRC failures, signing, other ids, partial frames: all counted by pymavlink's robust parser).

tests/bridge/mavlink/test_mavlink_fast.py proves both against pymavlink's encoder and decoder for every type
here.
"""

from __future__ import annotations

import operator
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["FAST_TYPES", "FastEncoder", "LiteMessage", "split_fast", "split_lite"]

_MAGIC_V2 = 0xFD
_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid lo16, hi8
_HDR_LEN = 10
_CRC = struct.Struct("<H")

#: the message types of the HIL link (simulator <-> autopilot), the only ones with a fast path
FAST_TYPES: tuple[type, ...] = (
    mavlink2.MAVLink_hil_sensor_message,
    mavlink2.MAVLink_hil_state_quaternion_message,
    mavlink2.MAVLink_odometry_message,
    mavlink2.MAVLink_hil_gps_message,
    mavlink2.MAVLink_scaled_pressure_message,
    mavlink2.MAVLink_named_value_int_message,
    mavlink2.MAVLink_hil_actuator_controls_message,
    mavlink2.MAVLink_heartbeat_message,
)


_MCRF4XX = getattr(mavlink2, "mcrf4xx", None)  # what pymavlink's x25crc calls when fastcrc is installed


def _crc16(buf: bytes, crc_extra: int) -> int:
    """pymavlink's CRC of a frame (bytes after the magic up to the CRC), with crc_extra."""
    if _MCRF4XX is not None:
        return _MCRF4XX(buf + bytes((crc_extra,)))
    c = mavlink2.x25crc(buf)
    c.accumulate(bytes((crc_extra,)))
    return c.crc


@dataclass(frozen=True)
class _Plan:
    cls: type
    msgid: int
    crc_extra: int
    unpacker: struct.Struct
    wire: tuple[tuple[int, bool], ...]  # per wire field: (constructor index, expand as array?)
    fields: tuple[tuple[int, int, bool], ...]  # per constructor field: (flat index, array length, bytes?)
    flat: bool  # no arrays: constructor field i is flat value fields[i][0]
    n_args: int  # constructor fields
    wire_of_args: operator.itemgetter | None  # flat messages: constructor values -> wire order
    args_of_wire: operator.itemgetter | None  # flat messages: unpacked values -> constructor order
    text_fields: tuple[int, ...]  # constructor indices of char[] fields (NUL-stripped on decode)
    crc_extra_byte: bytes  # crc_extra as the byte the frame CRC ends with


def _plan(cls: type) -> _Plan:
    names = list(cls.fieldnames)
    wire = []
    for j, name in enumerate(cls.ordered_fieldnames):
        k = names.index(name)
        wire.append((k, cls.array_lengths[j] > 0 and cls.fieldtypes[k] != "char"))
    # decode: pymavlink's own reordering (MAVLink.decode), precomputed
    sample = cls.unpacker.unpack(bytes(cls.unpacker.size))
    len_map, order_map = cls.lengths, cls.orders
    fields = []
    for i in range(len(order_map)):
        order = order_map[i]
        tip = sum(len_map[:order])
        is_bytes = isinstance(sample[tip], bytes)
        length = len_map[order] if len_map[order] != 1 and not is_bytes else 0
        fields.append((tip, length, is_bytes))
    flat = sum(len_map) == len(len_map) and not any(expand for _k, expand in wire)
    return _Plan(
        cls,
        cls.id,
        cls.crc_extra,
        cls.unpacker,
        tuple(wire),
        tuple(fields),
        flat,
        len(names),
        operator.itemgetter(*(k for k, _e in wire)) if flat and len(wire) > 1 else None,
        operator.itemgetter(*(tip for tip, _l, _b in fields)) if flat and len(fields) > 1 else None,
        tuple(i for i, (_t, _l, is_bytes) in enumerate(fields) if is_bytes),
        bytes((cls.crc_extra,)),
    )


_PLANS: dict[int, _Plan] = {}
_BY_CLASS: dict[type, _Plan] = {}
for _c in FAST_TYPES:
    _p = _plan(_c)
    _PLANS[_p.msgid] = _p
    _BY_CLASS[_c] = _p


class FastEncoder:
    """Frames messages of FAST_TYPES for one pymavlink MAVLink sender (its sysid, compid and seq)."""

    def __init__(self, mav: mavlink2.MAVLink) -> None:
        self.mav = mav

    @staticmethod
    def supports(cls: type) -> bool:
        return cls in _BY_CLASS

    def encode(self, cls: type, args: tuple | list) -> bytes:
        """One MAVLink 2 frame of ``cls(*args)``, byte-identical to ``cls(*args).pack(mav)``.

        args: constructor-order values (trailing extension fields may be left out: they default to 0,
        as in pymavlink's constructors)."""
        p = _BY_CLASS[cls]
        n = len(args)
        if p.wire_of_args is not None:
            if n < p.n_args:
                args = tuple(args) + (0,) * (p.n_args - n)
            payload = p.unpacker.pack(*p.wire_of_args(args))
        else:
            flat: list = []
            for k, expand in p.wire:
                v = args[k] if k < n else 0
                if expand:
                    flat.extend(v)
                else:
                    flat.append(v)
            payload = p.unpacker.pack(*flat)
        plen = len(payload.rstrip(b"\0")) or 1  # MAVLink 2: trailing zeros are not sent (one byte stays)
        mav = self.mav
        msgid = p.msgid
        head = _HEADER.pack(
            _MAGIC_V2, plen, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, msgid & 0xFFFF, msgid >> 16
        )
        body = head + payload[:plen]
        if _MCRF4XX is not None:  # = _crc16(body[1:], crc_extra) in one C call
            return body + _CRC.pack(_MCRF4XX(body[1:] + p.crc_extra_byte))
        return body + _CRC.pack(_crc16(body[1:], p.crc_extra))


def split_fast(data: bytes) -> tuple[list, int]:
    """Decode the leading frames of ``data`` that the fast path handles. Returns (messages, bytes used).

    Stops (without consuming) at anything else: a byte that is not a v2 magic, a signed or incompatible
    frame, an id outside FAST_TYPES, a payload longer than the type's, a partial frame, a CRC failure."""
    out: list = []
    i = 0
    for i, end, mlen, crc, p in _checked_frames(data):
        payload = data[i + _HDR_LEN : end - 2]
        t = p.unpacker.unpack(payload + bytes(p.unpacker.size - mlen))
        if p.args_of_wire is not None:
            args = list(p.args_of_wire(t))
        else:
            args = [list(t[tip : tip + length]) if length else t[tip] for tip, length, _b in p.fields]
        for j in p.text_fields:
            args[j] = args[j].rstrip(b"\x00")
        m = p.cls(*args)
        m._signed = False
        m._msgbuf = bytearray(data[i:end])
        m._payload = bytearray(data[i + 6 : end - 2])  # as pymavlink: msgbuf[6:-2]
        m._crc = crc
        m._header = mavlink2.MAVLink_header(
            p.msgid, 0, data[i + 3], mlen, data[i + 4], data[i + 5], data[i + 6]
        )
        out.append(m)
        i = end
    return out, i


def _checked_frames(data: bytes):
    """The leading frames of ``data`` the fast paths handle, as (start, end, payload length, CRC, plan),
    stopping (the rest unconsumed) at the first that is not: not a v2 magic, signed or incompatible, an id
    outside FAST_TYPES, a payload longer than the type's, a partial frame, a CRC failure."""
    i, n = 0, len(data)
    plans = _PLANS
    while i + _HDR_LEN + 2 <= n:
        if data[i] != _MAGIC_V2 or data[i + 2] != 0:
            return
        mlen = data[i + 1]
        end = i + _HDR_LEN + mlen + 2
        if end > n:
            return
        p = plans.get(data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16))
        if p is None or mlen > p.unpacker.size:
            return
        crc = data[end - 2] | (data[end - 1] << 8)
        if crc != _crc16(data[i + 1 : end - 2], p.crc_extra):
            return
        yield i, end, mlen, crc, p
        i = end


# --------------------------------------------------------------------------------------------- light decode
class LiteMessage:
    """A decoded HIL-link message without pymavlink's object model: the fields as attributes (the values
    ``split_fast``'s pymavlink message has), ``get_type()``, the header getters. For a consumer that reads
    fields only (autopilot.io.hil_client); anything that re-packs, logs or forwards messages uses
    split_fast."""

    __slots__ = ("_seq", "_src_component", "_src_system")
    msgname = ""
    msg_id = -1  # (not pymavlink's ``id``: HIL_GPS has a field of that name)
    fieldnames: tuple[str, ...] = ()

    def get_type(self) -> str:
        return self.msgname

    def get_msgId(self) -> int:
        return self.msg_id

    def get_srcSystem(self) -> int:
        return self._src_system

    def get_srcComponent(self) -> int:
        return self._src_component

    def get_seq(self) -> int:
        return self._seq

    def to_dict(self) -> dict:
        return {"mavpackettype": self.msgname, **{k: getattr(self, k) for k in self.fieldnames}}

    def __repr__(self) -> str:
        return f"{self.msgname} {{{', '.join(f'{k} : {getattr(self, k)}' for k in self.fieldnames)}}}"


def _lite_class(cls: type) -> type:
    """A LiteMessage subclass for pymavlink class ``cls``: slots named as its fields and a constructor
    __init__(seq, sysid, compid, *fields) compiled once (a loop of setattr calls costs more than decoding)."""
    names = tuple(cls.fieldnames)
    if not all(n.isidentifier() for n in names):
        raise ValueError(f"{cls.__name__}: field names are not identifiers")
    src = (
        f"def __init__(self, _seq, _sys, _comp, {', '.join(names)}):\n"
        "    self._seq, self._src_system, self._src_component = _seq, _sys, _comp\n"
        + "".join(f"    self.{n} = {n}\n" for n in names)
    )
    ns: dict = {}
    exec(src, ns)  # the source is built from pymavlink's generated field names only
    return type(
        "Lite" + cls.__name__.removeprefix("MAVLink_"),
        (LiteMessage,),
        {
            "__slots__": names,
            "__init__": ns["__init__"],
            "msgname": cls.msgname,
            "msg_id": cls.id,
            "fieldnames": names,
        },
    )


_LITE: dict[int, type] = {msgid: _lite_class(p.cls) for msgid, p in _PLANS.items()}


def split_lite(data: bytes, skip: frozenset[int] = frozenset()) -> tuple[list, dict[int, int], int]:
    """``split_fast`` with LiteMessages: (messages, {msgid: frames counted but not decoded}, bytes used).

    The same frames are taken and the same checks made (v2 magic, unsigned, a FAST_TYPES id, payload
    length, whole frame, CRC); it stops where split_fast stops. Frames whose id is in ``skip`` are checked
    and counted, not decoded (the autopilot's HIL_STATE_QUATERNION: truth it must not use)."""
    out: list = []
    skipped: dict[int, int] = {}
    i = 0
    lite = _LITE
    for i, end, mlen, _crc, p in _checked_frames(data):
        msgid = p.msgid
        if msgid in skip:
            skipped[msgid] = skipped.get(msgid, 0) + 1
            i = end
            continue
        payload = data[i + _HDR_LEN : end - 2]
        t = p.unpacker.unpack(payload + bytes(p.unpacker.size - mlen))
        if p.args_of_wire is not None:
            args = p.args_of_wire(t)
            if p.text_fields:
                args = list(args)
        else:
            args = [list(t[tip : tip + length]) if length else t[tip] for tip, length, _b in p.fields]
        for j in p.text_fields:  # as pymavlink's constructors keep char[] fields: text up to the first NUL
            args[j] = args[j].split(b"\x00", 1)[0].decode("ascii", errors="replace")
        out.append(lite[msgid](data[i + 4], data[i + 5], data[i + 6], *args))
        i = end
    return out, skipped, i
