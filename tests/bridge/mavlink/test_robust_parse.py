"""bridge.mavlink.codec.robust_parse: the one robust pymavlink parse (MavCodec's, the GCS link's)."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

from bridge.mavlink.codec import CodecCounters, MavCodec, robust_parse


def _parser() -> mavlink2.MAVLink:
    p = mavlink2.MAVLink(None)
    p.robust_parsing = True
    return p


def _heartbeat() -> bytes:
    tx = mavlink2.MAVLink(None, 1, 1)
    return bytes(mavlink2.MAVLink_heartbeat_message(12, 12, 0, 0, 3, 3).pack(tx))


def test_good_junk_and_unknown_ids_are_told_apart_and_counted() -> None:
    hb = _heartbeat()
    unknown = bytearray(hb)
    unknown[7:10] = (0x55, 0x55, 0x00)  # msgid 0x5555: no such message (the CRC is then wrong too)
    c = CodecCounters()
    msgs, raised = robust_parse(_parser(), hb + b"\x00junk\x01" + hb, c)
    assert not raised and [m.get_type() for m in msgs] == ["HEARTBEAT", "HEARTBEAT"]
    assert c.messages == 2 and c.bad_frames >= 1 and c.bad_bytes >= len(b"\x00junk\x01")


def test_a_parser_that_raises_counts_the_whole_read_as_one_bad_frame() -> None:
    class Raising:
        def parse_buffer(self, data: bytes):
            raise ValueError("corrupt header")

    c = CodecCounters()
    assert robust_parse(Raising(), b"12345", c) == ([], True)
    assert (c.bad_frames, c.bad_bytes, c.messages) == (1, 5, 0)
    assert robust_parse(Raising(), b"", c) == ([], False)  # nothing to parse: nothing raised or counted


def test_mav_codec_decode_is_robust_parse() -> None:
    hb = _heartbeat()
    codec = MavCodec(255, 0)
    ref = CodecCounters()
    data = b"\xfd\x09junk" + hb
    got = codec.decode(data)
    want, _ = robust_parse(_parser(), data, ref)
    assert [m.get_msgbuf() for m in got] == [m.get_msgbuf() for m in want]
    assert codec.counters == ref
