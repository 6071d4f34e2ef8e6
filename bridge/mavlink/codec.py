"""MAVLink 2 codec of the links: encodes messages and parses byte streams, counting what is not a message.

The codec wraps pymavlink's generated ``common`` dialect (MAVLink 2). Parsing is robust: junk bytes, CRC
failures and unknown message ids come back as counted events, never as exceptions. The bytes travel over the
transports of bridge.mavlink.endpoint.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from bridge.mavlink.fast_codec import FastEncoder, split_fast, split_lite

__all__ = ["MavCodec", "mavlink2"]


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
    """

    src_system: int = 1
    src_component: int = 1
    counters: CodecCounters = field(default_factory=CodecCounters)

    def __post_init__(self) -> None:
        self._tx = mavlink2.MAVLink(None, self.src_system, self.src_component)
        self._fast = FastEncoder(self._tx)
        self.reset_parser()

    def reset_parser(self) -> None:
        self._rx = mavlink2.MAVLink(None, 255, 0)
        self._rx.robust_parsing = True

    def encode(self, msg: mavlink2.MAVLink_message) -> bytes:
        """Pack one message as a MAVLink 2 frame (advances this codec's sequence number)."""
        return bytes(msg.pack(self._tx))

    def encode_args(self, cls: type, args: tuple | list) -> bytes:
        """``encode(cls(*args))`` without building the message: the fast path (bridge.mavlink.fast_codec) for
        the
        HIL link's types, byte-identical; pymavlink for any other type."""
        if FastEncoder.supports(cls):
            return self._fast.encode(cls, args)
        return self.encode(cls(*args))

    def decode_lite(self, data: bytes, skip: frozenset[int] = frozenset()) -> tuple[list, dict[int, int]]:
        """``decode`` for a consumer that only reads fields: the whole leading frames of the fast types come
        as bridge.mavlink.fast_codec.LiteMessages (ids in ``skip`` checked and counted, not decoded: returned
        as
        {msgid: count}); the rest goes through ``decode`` (pymavlink messages, junk counted as there)."""
        data = bytes(data)
        if self._rx.buf_len() != 0:  # pymavlink holds a partial frame: the bytes continue it
            return self.decode(data), {}
        fast, skipped, used = split_lite(data, skip)
        self.counters.messages += len(fast) + sum(skipped.values())
        if used < len(data):
            fast.extend(self.decode(data[used:]))
        return fast, skipped

    def decode(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        """Feed bytes; return the complete, CRC-valid messages of known ids. Junk is counted, never raised."""
        out: list[mavlink2.MAVLink_message] = []
        data = bytes(data)
        if self._rx.buf_len() == 0:  # pymavlink holds no partial frame: whole frames first, fast
            fast, used = split_fast(data)
            self.counters.messages += len(fast)
            out.extend(fast)
            data = data[used:]
            if not data:
                return out
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some corrupt headers despite robust_parsing
            self.counters.bad_bytes += len(data)
            self.counters.bad_frames += 1
            self.reset_parser()
            return out
        for m in msgs:
            kind = m.get_type()
            if kind == "BAD_DATA":
                self.counters.bad_frames += 1
                self.counters.bad_bytes += len(getattr(m, "data", b"") or b"")
            elif kind.startswith("UNKNOWN"):
                self.counters.unknown_messages += 1
            else:
                self.counters.messages += 1
                out.append(m)
        return out
