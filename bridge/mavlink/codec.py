"""MAVLink 2 codec of the links: encodes messages and parses byte streams, counting what is not a message.

The codec wraps a pymavlink generated dialect (MAVLink 2): ``common`` by default, ``ardupilotmega`` for the
links that speak ArduPilot's messages (the board face and the board link). The HIL link's types (HIL_TYPES)
are framed and parsed by the compiled kernels of bridge.mavlink.hil_frames (byte-identical to pymavlink);
every other type, and every byte the kernels do not take, goes through pymavlink. Parsing is robust: junk
bytes, CRC failures and unknown message ids come back as counted events, never as exceptions. The bytes
travel over the transports of bridge.mavlink.endpoint.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from types import ModuleType

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from bridge.mavlink.hil_frames import FIELD_INDEX, HIL_TYPES, PLAN_INDEX, PLANS, encode_frame, scan_frames

__all__ = ["Frames", "MavCodec", "accept_mask", "mavlink2", "robust_parse", "wire_values"]

_N = PLANS.shape[1] - 4  # wire scalars per row of a Frames matrix
_U64 = (1 << 64) - 1  # x & _U64: an int64 word's bits as the unsigned integer
_MAX_FRAME = 280  # bytes: a MAVLink 2 frame's most (10 header + 255 payload + 2 CRC + 13 signature)


def _arg_plan(cls: type) -> tuple[tuple[int, int, bool], ...]:
    """Per wire field of cls: (constructor index, element count, char[]?)."""
    names = list(cls.fieldnames)
    out = []
    for name, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        k = names.index(name)
        out.append((k, max(1, n), cls.fieldtypes[k] == "char"))
    return tuple(out)


_ARGS = tuple(_arg_plan(c) for c in HIL_TYPES)


def wire_values(p: int, args) -> np.ndarray | None:
    """The wire-order scalars (float64) of PLANS row p from constructor-order ``args`` (trailing extension
    fields may be left out: 0, as pymavlink's constructors default them), or None for what pymavlink's
    packing must judge (a char[] field that is not bytes, an array of the wrong length, a non-number)."""
    out: list = []
    n_args = len(args)
    for k, n, char in _ARGS[p]:
        v = args[k] if k < n_args else (b"" if char else 0 if n == 1 else [0] * n)
        if char:
            if not isinstance(v, bytes | bytearray):
                return None
            out.extend(bytes(v[:n]).ljust(n, b"\0"))  # struct's "10s": truncated or NUL-padded
        elif n > 1:
            if len(v) != n:
                return None
            out.extend(v)
        else:
            out.append(v)
    try:
        return np.array(out, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        return None


def accept_mask(types) -> np.ndarray:
    """The ``accept`` array of scan_frames for the HIL_TYPES classes in ``types``."""
    m = np.zeros(len(HIL_TYPES), np.bool_)
    for c in types:
        m[PLAN_INDEX[c]] = True
    return m


class Frames:
    """Decoded HIL-link frames in arrival order: ``plans[k]`` the PLANS row (hil_frames.HIL_TYPES index) of
    frame k, ``vals[k]`` its wire values (float64; columns by field name: ``field_slice``), ``time_usec[k]``
    its first 64-bit field exactly (time_usec, in the types that start with it); ``info`` the scan's
    (row, seq, sysid, compid, word 0, word 1) per frame (``word1``: HIL_ACTUATOR_CONTROLS' flags, exactly).
    ``vals`` is a fresh array per decode: views of it may be kept."""

    __slots__ = ("info", "plans", "time_usec", "vals")

    def __init__(self, plans: list[int], vals: np.ndarray, info: np.ndarray) -> None:
        self.plans, self.vals, self.info = plans, vals, info
        self.time_usec: list[int] = info.view(np.uint64)[:, 4].tolist()

    @classmethod
    def one(cls, vals: np.ndarray, info: np.ndarray) -> Frames:
        """``Frames(info[:, 0].tolist(), vals, info)`` of a scan that found one frame (a lockstep tick's usual
        read), from one ``tolist`` of ``info`` (its int64 word 0 made unsigned: time_usec exactly): the same
        plans and time_usec for a third of the numpy calls."""
        f = cls.__new__(cls)
        p, _seq, _sysid, _compid, w0, _w1 = info.tolist()[0]
        f.plans, f.vals, f.info, f.time_usec = [p], vals, info, [w0 & _U64]
        return f

    @property
    def word1(self) -> list[int]:
        return self.info.view(np.uint64)[:, 5].tolist()

    @property
    def src(self) -> list[tuple[int, int, int]]:
        """(seq, sysid, compid) per frame."""
        return [tuple(r) for r in self.info[:, 1:4].tolist()]

    def kinds(self) -> list[str]:
        """The message type name per frame."""
        return [HIL_TYPES[p].msgname for p in self.plans]

    def __len__(self) -> int:
        return len(self.plans)


_NO_FRAMES = Frames([], np.zeros((0, _N)), np.zeros((0, 6), np.int64))


def _row_of(p: int, msg) -> tuple[np.ndarray, np.ndarray] | None:
    """(wire values padded to a Frames row, info row) of a pymavlink message of HIL type p (the robust
    path's frames), the words as the scan gives them (payload bytes 0-7 and 8-15, zero-extended)."""
    cls = HIL_TYPES[p]
    args = [getattr(msg, f"_{n}_raw") if t == "char" else getattr(msg, n)
            for n, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)]  # fmt: skip
    vals = wire_values(p, args)
    if vals is None:
        return None
    buf = bytes(msg.get_msgbuf())
    start = 6 if buf[0] == _MAGIC_V1 else 10  # (pymavlink also parses MAVLink 1 frames)
    w0, w1 = _WORDS.unpack(buf[start : start + buf[1]].ljust(16, b"\0")[:16])
    head = (p, msg.get_seq(), msg.get_srcSystem(), msg.get_srcComponent(), w0, w1)
    info = np.array([head], dtype=np.uint64).view(np.int64)
    return np.pad(vals, (0, _N - vals.shape[0])).reshape(1, _N), info


_WORDS = struct.Struct("<QQ")
_MAGIC_V1 = 0xFE


@dataclass
class CodecCounters:
    """What the parser saw: good messages, bytes of junk/CRC-failed frames, unknown message ids."""

    messages: int = 0
    bad_bytes: int = 0
    bad_frames: int = 0
    unknown_messages: int = 0


@dataclass
class MavCodec:
    """Encode messages to MAVLink 2 bytes and parse a byte stream, counting everything that is not a message.

    One codec per connection direction pair: its sequence numbers and parser state belong to one stream.
    Call ``reset_parser()`` when a new client connects so a half frame of the old one is not glued on.
    The sequence number stays the pymavlink sender's (``pack`` does not advance it).
    """

    src_system: int = 1
    src_component: int = 1
    counters: CodecCounters = field(default_factory=CodecCounters)
    dialect: ModuleType = mavlink2  # the pymavlink dialect packed and parsed (HIL_TYPES are common's classes)

    def __post_init__(self) -> None:
        self._tx = self.dialect.MAVLink(None, self.src_system, self.src_component)
        self._hdr = (self._tx.seq, self._tx.srcSystem, self._tx.srcComponent)
        self._buf = np.zeros(_MAX_FRAME, np.uint8)
        self.reset_parser()

    def reset_parser(self) -> None:
        self._rx = self.dialect.MAVLink(None, 255, 0)
        self._rx.robust_parsing = True

    def parser_empty(self) -> bool:
        """True when pymavlink's parser holds no partial frame (decode_frames then scans compiled first)."""
        return self._rx.buf_len() == 0

    @property
    def header(self) -> tuple[int, int, int]:
        """(seq, sysid, compid) of the frames this codec writes (fixed: pymavlink's ``pack`` never advances
        the sender's seq, so neither does the compiled path)."""
        return self._hdr

    def encode(self, msg: mavlink2.MAVLink_message) -> bytes:
        """Pack one message as a MAVLink 2 frame (pymavlink)."""
        return bytes(msg.pack(self._tx))

    def encode_args(self, cls: type, args: tuple | list) -> bytes:
        """``encode(cls(*args))`` without building the message: compiled for HIL_TYPES (byte-identical),
        pymavlink for any other type and for values only pymavlink's packing can judge (it raises)."""
        end = self.encode_into(self._buf, 0, cls, args)
        return self._buf[:end].tobytes()

    def encode_into(self, buf: np.ndarray, pos: int, cls: type, args: tuple | list) -> int:
        """``encode_args`` written at buf[pos] (uint8, room for one frame, _MAX_FRAME); the new end."""
        p = PLAN_INDEX.get(cls)
        if p is not None:
            vals = wire_values(p, args)
            if vals is not None:
                seq, sysid, compid = self.header
                end = encode_frame(buf, pos, PLANS, p, vals, seq, sysid, compid)
                if end >= 0:
                    return end
        raw = self.encode(cls(*args))
        buf[pos : pos + len(raw)] = np.frombuffer(raw, np.uint8)
        return pos + len(raw)

    def decode_frames(self, data: bytes, accept: np.ndarray) -> tuple[Frames, list]:
        """Feed bytes. Returns (the frames of the ``accept`` types as Frames, every other complete CRC-valid
        message of a known id as a pymavlink message). The leading whole frames go through the compiled scan;
        the rest (junk, signed frames, other ids, a partial frame and what follows it) through pymavlink's
        robust parser, its HIL-type messages converted to Frames rows. Junk is counted, never raised."""
        if self._rx.buf_len() == 0:  # pymavlink holds no partial frame: whole frames first, compiled
            k, used, vals, info = scan_frames(np.frombuffer(data, np.uint8), PLANS, accept)
            self.counters.messages += k
            if used == len(data):
                if k == 1:
                    return Frames.one(vals, info), []
                return (Frames(info[:, 0].tolist(), vals, info) if k else _NO_FRAMES), []
            rest = data[used:]
        else:
            vals, info, rest = _NO_FRAMES.vals, _NO_FRAMES.info, data
        plans, rows, infos, others = info[:, 0].tolist(), [vals], [info], []
        for m in self._parse(rest):
            p = PLAN_INDEX.get(type(m))
            r = _row_of(p, m) if p is not None and accept[p] else None
            if r is None:
                others.append(m)
                continue
            plans.append(p)
            rows.append(r[0])
            infos.append(r[1])
        if not plans:
            return _NO_FRAMES, others
        return Frames(plans, np.vstack(rows), np.vstack(infos)), others

    def decode(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        """Feed bytes; return the complete, CRC-valid messages of known ids (pymavlink). Junk is counted,
        never raised."""
        return self._parse(bytes(data))

    def _parse(self, data: bytes) -> list:
        msgs, raised = robust_parse(self._rx, data, self.counters)
        if raised:
            self.reset_parser()
        return msgs


def robust_parse(parser, data: bytes, counters: CodecCounters) -> tuple[list, bool]:
    """pymavlink's robust parse of `data` by `parser` (a dialect's MAVLink with robust_parsing set, or a
    subclass): (the complete CRC-valid messages of known ids, whether the parser raised), the rest counted
    in `counters`: bad frames (each BAD_DATA, and a raise as one) with their bytes, unknown ids, messages.
    pymavlink raises (MAVError, struct.error) on some corrupt headers despite robust_parsing: the whole of
    `data` counts as bad then and the parser's state is not to be trusted (the caller drops or resets it)."""
    out: list = []
    if not data:
        return out, False
    try:
        msgs = parser.parse_buffer(data) or []
    except Exception:
        counters.bad_bytes += len(data)
        counters.bad_frames += 1
        return out, True
    for m in msgs:
        kind = m.get_type()
        if kind == "BAD_DATA":
            counters.bad_frames += 1
            counters.bad_bytes += len(getattr(m, "data", b"") or b"")
        elif kind.startswith("UNKNOWN"):
            counters.unknown_messages += 1
        else:
            counters.messages += 1
            out.append(m)
    return out, False


def field_slice(cls: type, name: str) -> slice:
    """The columns of field ``name`` of HIL type ``cls`` in a Frames row."""
    j, n = FIELD_INDEX[PLAN_INDEX[cls]][name]
    return slice(j, j + n)
