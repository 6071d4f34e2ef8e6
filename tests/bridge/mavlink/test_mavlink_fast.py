"""bridge.mavlink.fast_codec is byte-identical to pymavlink: encoder, decoder, the light decoder
(split_lite, MavCodec.decode_lite), and MavCodec streams with junk."""

from __future__ import annotations

import random
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.mavlink.codec import MavCodec
from bridge.mavlink.fast_codec import FAST_TYPES, FastEncoder, LiteMessage, split_fast, split_lite

_RANGES = {"B": (0, 255), "b": (-128, 127), "H": (0, 65535), "h": (-32768, 32767)}
_RANGES |= {"I": (0, 2**32 - 1), "i": (-(2**31), 2**31 - 1), "Q": (0, 2**64 - 1), "q": (-(2**63), 2**63 - 1)}


def _value(rng: random.Random, fmt: str, zero: bool):
    if fmt.endswith("s"):
        n = int(fmt[:-1])
        return b"" if zero else bytes(rng.choice(b"ABCXYZ_09") for _ in range(rng.randint(1, n)))
    if zero:
        return 0.0 if fmt in "fd" else 0
    if fmt in "fd":
        return (
            struct.unpack("<f", struct.pack("<f", rng.uniform(-1e4, 1e4)))[0] if fmt == "f" else rng.random()
        )
    lo, hi = _RANGES[fmt]
    return rng.randint(lo, hi)


def _random_args(cls: type, rng: random.Random, zero_p: float) -> list:
    """Constructor-order values for ``cls``; each field is zero with probability ``zero_p``."""
    wire_fmt = cls.unpacker.format.lstrip("<")
    tokens, num = [], ""
    for ch in wire_fmt:
        if ch.isdigit():
            num += ch
        else:
            tokens.append((int(num) if num else 1, ch))
            num = ""
    by_name = {}
    for j, name in enumerate(cls.ordered_fieldnames):
        count, ch = tokens[j]
        if ch == "s":
            by_name[name] = _value(rng, f"{count}s", rng.random() < zero_p)
        elif count > 1:
            by_name[name] = [_value(rng, ch, rng.random() < zero_p) for _ in range(count)]
        else:
            by_name[name] = _value(rng, ch, rng.random() < zero_p)
    return [by_name[n] for n in cls.fieldnames]


def _fields(m) -> dict:
    return {n: getattr(m, n) for n in m.fieldnames}


@pytest.mark.parametrize("cls", FAST_TYPES, ids=lambda c: c.msgname)
def test_encode_and_decode_match_pymavlink(cls):
    rng = random.Random(cls.id)
    for trial in range(300):
        sysid, compid, seq = rng.randint(0, 255), rng.randint(0, 255), rng.randint(0, 255)
        zero_p = (0.0, 0.5, 0.9, 1.0)[trial % 4]  # 1.0: all zero, payload truncated to one byte
        args = _random_args(cls, rng, zero_p)
        ref_mav = mavlink2.MAVLink(None, sysid, compid)
        ref_mav.seq = seq
        ref = bytes(cls(*args).pack(ref_mav))
        mav = mavlink2.MAVLink(None, sysid, compid)
        mav.seq = seq
        fast = FastEncoder(mav).encode(cls, args)
        assert fast == ref, (trial, args)
        if zero_p == 1.0:
            assert ref[1] == 1  # the v2 truncation really happened
        # decode: the fast decoder gives pymavlink's message, field for field, header and buffers too
        rx = mavlink2.MAVLink(None, 255, 0)
        (want,) = rx.parse_buffer(ref)
        got, used = split_fast(ref)
        assert used == len(ref) and len(got) == 1
        (m,) = got
        assert type(m) is type(want) and m.get_type() == want.get_type()
        assert _fields(m) == _fields(want)
        assert m.get_msgbuf() == want.get_msgbuf() and m.get_crc() == want.get_crc()
        assert m.get_payload() == want.get_payload()
        assert (m.get_seq(), m.get_srcSystem(), m.get_srcComponent()) == (seq, sysid, compid)
        assert (m.get_header().pack(), m.get_signed()) == (want.get_header().pack(), want.get_signed())


def test_trailing_extension_args_may_be_left_out():
    mav = mavlink2.MAVLink(None, 1, 51)
    args = (123, 1.0, 2.0, 3.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1013.25, 0.0, -2.0, 15.0, 0x1FFF)
    ref = bytes(mavlink2.MAVLink_hil_sensor_message(*args).pack(mav))
    assert FastEncoder(mav).encode(mavlink2.MAVLink_hil_sensor_message, args) == ref


def test_split_fast_stops_at_what_it_does_not_handle():
    mav = mavlink2.MAVLink(None, 1, 1)
    a = bytes(mavlink2.MAVLink_named_value_int_message(5, b"LEAK", 1).pack(mav))
    other = bytes(mavlink2.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav))
    bad = bytearray(a)
    bad[-1] ^= 0xFF
    for tail in (other, bytes(bad), b"\x00junk", a[:-3]):
        msgs, used = split_fast(a + a + tail)
        assert len(msgs) == 2 and used == 2 * len(a)


def _stream(rng: random.Random) -> tuple[bytes, int]:
    """A byte stream of HIL messages mixed with junk, a CRC failure and a non-fast message."""
    mav = mavlink2.MAVLink(None, 1, 51)
    parts = []
    for k in range(60):
        cls = FAST_TYPES[k % len(FAST_TYPES)]
        parts.append(bytes(cls(*_random_args(cls, rng, 0.3)).pack(mav)))
        if k % 13 == 5:
            parts.append(b"\x01\x02junk\xfd")
        if k % 17 == 3:
            bad = bytearray(parts[-1])
            bad[-2] ^= 0x55
            parts.append(bytes(bad))
        if k % 11 == 7:
            parts.append(bytes(mavlink2.MAVLink_attitude_message(k, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav)))
    return b"".join(parts), len(parts)


_KNOWN = {c.msgname for c in FAST_TYPES} | {"ATTITUDE"}


@pytest.mark.parametrize("chunk", [1, 7, 64, 100_000])
def test_codec_stream_equals_pymavlink_any_chunking(chunk):
    data, _ = _stream(random.Random(chunk))
    ref_rx = mavlink2.MAVLink(None, 255, 0)
    ref_rx.robust_parsing = True
    want = []  # pymavlink alone, same chunks (MavCodec counts BAD_DATA and UNKNOWN_* instead)
    for i in range(0, len(data), chunk):
        want += [m for m in ref_rx.parse_buffer(data[i : i + chunk]) or [] if m.get_type() in _KNOWN]
    codec = MavCodec()
    got = []
    for i in range(0, len(data), chunk):
        got.extend(codec.decode(data[i : i + chunk]))
    assert [(m.get_type(), _fields(m), bytes(m.get_msgbuf())) for m in got] == [
        (m.get_type(), _fields(m), bytes(m.get_msgbuf())) for m in want
    ]
    assert codec.counters.messages == len(want) and codec.counters.bad_frames > 0


def test_codec_encode_args_matches_encode():
    a, b = MavCodec(1, 51), MavCodec(1, 51)
    args = (7, [0.5] * 16, 0, 1)
    assert a.encode_args(mavlink2.MAVLink_hil_actuator_controls_message, args) == b.encode(
        mavlink2.MAVLink_hil_actuator_controls_message(*args)
    )
    att = (1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)  # not a fast type: pymavlink
    assert a.encode_args(mavlink2.MAVLink_attitude_message, att) == b.encode(
        mavlink2.MAVLink_attitude_message(*att)
    )


TRUTH = frozenset({mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION})


def _view(m) -> tuple:
    return (m.get_type(), _fields(m), m.get_seq(), m.get_srcSystem(), m.get_srcComponent())


@pytest.mark.parametrize("cls", FAST_TYPES, ids=lambda c: c.msgname)
def test_split_lite_gives_split_fast_fields(cls):
    rng = random.Random(cls.id + 1)
    for trial in range(200):
        mav = mavlink2.MAVLink(None, rng.randint(0, 255), rng.randint(0, 255))
        mav.seq = rng.randint(0, 255)
        args = _random_args(cls, rng, (0.0, 0.5, 0.9, 1.0)[trial % 4])
        buf = bytes(cls(*args).pack(mav))
        (want,), used = split_fast(buf)
        got, skipped, used_lite = split_lite(buf)
        assert used_lite == used == len(buf) and skipped == {}
        (m,) = got
        assert isinstance(m, LiteMessage) and m.get_msgId() == cls.id
        assert _view(m) == _view(want), trial
        assert m.to_dict() == want.to_dict()


def test_split_lite_stops_where_split_fast_stops_and_skips_only_valid_frames():
    mav = mavlink2.MAVLink(None, 1, 1)
    a = bytes(mavlink2.MAVLink_named_value_int_message(5, b"LEAK", 1).pack(mav))
    q = bytes(mavlink2.MAVLink_hil_state_quaternion_message(1, [1, 0, 0, 0], *([0] * 14)).pack(mav))
    other = bytes(mavlink2.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav))
    bad_q = bytearray(q)
    bad_q[-1] ^= 0xFF
    for tail in (other, bytes(bad_q), b"\x00junk", q[:-3]):
        data = a + q + a + tail
        msgs, skipped, used = split_lite(data, TRUTH)
        assert [m.get_type() for m in msgs] == ["NAMED_VALUE_INT"] * 2
        assert skipped == {mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: 1}
        assert used == split_fast(data)[1] == 2 * len(a) + len(q)


@pytest.mark.parametrize("chunk", [1, 7, 64, 100_000])
def test_decode_lite_stream_equals_decode_any_chunking(chunk):
    data, _ = _stream(random.Random(chunk + 5))
    ref, lite = MavCodec(), MavCodec()
    want, got, n_skipped = [], [], 0
    for i in range(0, len(data), chunk):
        want.extend(ref.decode(data[i : i + chunk]))
        msgs, skipped = lite.decode_lite(data[i : i + chunk], TRUTH)
        got.extend(msgs)
        n_skipped += sum(skipped.values())
    # the same messages in the same order, truth frames left out where the light path took them whole (a
    # truth frame split across chunks comes through pymavlink, decoded); the same counters
    not_truth = [_view(m) for m in want if m.get_type() != "HIL_STATE_QUATERNION"]
    assert [_view(m) for m in got if m.get_type() != "HIL_STATE_QUATERNION"] == not_truth
    n_truth = sum(m.get_type() == "HIL_STATE_QUATERNION" for m in want)
    assert n_truth > 0 and n_skipped + sum(m.get_type() == "HIL_STATE_QUATERNION" for m in got) == n_truth
    assert (chunk == 100_000) <= (n_skipped >= 1)  # the stream's first truth frame comes before any junk
    assert lite.counters == ref.counters
