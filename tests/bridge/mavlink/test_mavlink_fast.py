"""bridge.mavlink.hil_frames (the compiled HIL-link frames) and MavCodec are byte-identical to pymavlink: the
encoder of every HIL type, the per-tick HIL_SENSOR, the clamped answer, the scan (values, headers, where it
stops), and MavCodec streams with junk in any chunking. Edge values: trailing zeros, NaN, inf, -0.0,
extension fields left out, seq wrap, 64-bit integers beyond 2**53, partial frames, junk, signed frames."""

from __future__ import annotations

import math
import random
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.mavlink.codec import Frames, MavCodec, accept_mask, field_slice, wire_values
from bridge.mavlink.hil_frames import (
    HIL_TYPES,
    PLAN_INDEX,
    PLANS,
    encode_controls,
    encode_frame,
    encode_hil_sensor,
    scan_frames,
)

_RANGES = {"B": (0, 255), "b": (-128, 127), "H": (0, 65535), "h": (-32768, 32767)}
_RANGES |= {"I": (0, 2**32 - 1), "i": (-(2**31), 2**31 - 1), "Q": (0, 2**64 - 1), "q": (-(2**63), 2**63 - 1)}
_F32_EDGE = [math.nan, -math.nan, math.inf, -math.inf, -0.0, 0.0, 3.4028234663852886e38, 1e-45, -1e-40]
ALL = accept_mask(HIL_TYPES)


def _value(rng: random.Random, fmt: str, zero: bool, small: bool):
    if fmt.endswith("s"):
        n = int(fmt[:-1])
        return b"" if zero else bytes(rng.choice(b"ABCXYZ_09") for _ in range(rng.randint(1, n)))
    if zero:
        return 0.0 if fmt in "fd" else 0
    if fmt == "f":
        if rng.random() < 0.15:
            return rng.choice(_F32_EDGE)
        return struct.unpack("<f", struct.pack("<f", rng.uniform(-1e4, 1e4)))[0]
    if fmt == "d":
        return rng.random()
    lo, hi = _RANGES[fmt]
    if small and fmt in "Qq":  # what the compiled encoder takes (a float64 holds it exactly)
        lo, hi = max(lo, -(2**53) + 1), min(hi, 2**53 - 1)
    return rng.choice((lo, hi, rng.randint(lo, hi), rng.randint(lo, hi)))


def _tokens(cls: type) -> list[tuple[int, str]]:
    out, num = [], ""
    for ch in cls.unpacker.format.lstrip("<"):
        if ch.isdigit():
            num += ch
        else:
            out.append((int(num) if num else 1, ch))
            num = ""
    return out


def _random_args(cls: type, rng: random.Random, zero_p: float, small: bool = True) -> list:
    """Constructor-order values for ``cls``; each field is zero with probability ``zero_p``."""
    by_name = {}
    for (count, ch), name in zip(_tokens(cls), cls.ordered_fieldnames, strict=True):
        if ch == "s":
            by_name[name] = _value(rng, f"{count}s", rng.random() < zero_p, small)
        elif count > 1:
            by_name[name] = [_value(rng, ch, rng.random() < zero_p, small) for _ in range(count)]
        else:
            by_name[name] = _value(rng, ch, rng.random() < zero_p, small)
    return [by_name[n] for n in cls.fieldnames]


def _ref(cls, args, sysid=1, compid=51, seq=0) -> bytes:
    mav = mavlink2.MAVLink(None, sysid, compid)
    mav.seq = seq
    return bytes(cls(*args).pack(mav))


def _compiled(cls, args, sysid=1, compid=51, seq=0) -> bytes | None:
    """The compiled encoder alone (no pymavlink fallback): the frame, or None where it declines."""
    p = PLAN_INDEX[cls]
    vals = wire_values(p, args)
    assert vals is not None
    buf = np.zeros(300, np.uint8)
    end = encode_frame(buf, 0, PLANS, p, vals, seq, sysid, compid)
    return None if end < 0 else buf[:end].tobytes()


def _wire_of(m) -> np.ndarray:
    """The wire values of a pymavlink message (the reference of the scan's rows)."""
    cls = type(m)
    args = [getattr(m, f"_{n}_raw") if t == "char" else getattr(m, n)
            for n, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)]  # fmt: skip
    return wire_values(PLAN_INDEX[cls], args)


@pytest.mark.parametrize("cls", HIL_TYPES, ids=lambda c: c.msgname)
def test_encode_and_scan_match_pymavlink(cls):
    rng = random.Random(cls.id)
    for trial in range(300):
        sysid, compid = rng.randint(0, 255), rng.randint(0, 255)
        seq = (255, 0, rng.randint(0, 255))[trial % 3]  # the wrap: 255 then 0
        zero_p = (0.0, 0.5, 0.9, 1.0)[trial % 4]  # 1.0: all zero, payload truncated to one byte
        args = _random_args(cls, rng, zero_p)
        ref = _ref(cls, args, sysid, compid, seq)
        assert _compiled(cls, args, sysid, compid, seq) == ref, (trial, args)
        if zero_p == 1.0:
            assert ref[1] == 1  # the v2 truncation really happened
        # scan: pymavlink's message as wire values (NaN payloads too: compared as bits), header, time
        rx = mavlink2.MAVLink(None, 255, 0)
        (want,) = rx.parse_buffer(ref)
        k, used, vals, info = scan_frames(np.frombuffer(ref, np.uint8), PLANS, ALL)
        assert (k, used) == (1, len(ref))
        n = PLANS[PLAN_INDEX[cls], 3]
        assert vals[0, :n].tobytes() == _wire_of(want).tobytes() and not vals[0, n:].any()
        assert info[0, :4].tolist() == [PLAN_INDEX[cls], seq, sysid, compid]


_TIMED = [c for c in HIL_TYPES if c.unpacker.format[1] == "Q"]  # time_usec first


@pytest.mark.parametrize("cls", _TIMED, ids=lambda c: c.msgname)
def test_64_bit_fields_exact_beyond_2_53(cls):
    """A time_usec (and HIL_ACTUATOR_CONTROLS' flags) above 2**53: the encoder declines (MavCodec hands it
    to pymavlink), the scan hands out the exact integers."""
    rng = random.Random(7)
    codec = MavCodec(1, 51)
    for big in (2**53, 2**53 + 1, 2**63 + 5, 2**64 - 1):
        args = _random_args(cls, rng, 0.0)
        args[0] = big
        if cls is mavlink2.MAVLink_hil_actuator_controls_message:
            args[3] = big - 2  # flags
        ref = _ref(cls, args)
        assert _compiled(cls, args) is None and codec.encode_args(cls, args) == ref
        frames, others = MavCodec().decode_frames(ref, ALL)
        assert others == [] and frames.time_usec == [big]
        if cls is mavlink2.MAVLink_hil_actuator_controls_message:
            assert frames.word1 == [big - 2]


def test_extension_fields_may_be_left_out():
    args = (123, 1.0, 2.0, 3.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1013.25, 0.0, -2.0, 15.0, 0x1FFF)  # no id
    assert MavCodec(1, 51).encode_args(mavlink2.MAVLink_hil_sensor_message, args) == _ref(
        mavlink2.MAVLink_hil_sensor_message, args
    )
    odo = _random_args(mavlink2.MAVLink_odometry_message, random.Random(3), 0.0)[:-3]  # no extensions
    full = [*odo, 0, 0, 0]
    assert MavCodec(1, 51).encode_args(mavlink2.MAVLink_odometry_message, odo) == _ref(
        mavlink2.MAVLink_odometry_message, full
    )


def test_what_struct_refuses_goes_to_pymavlink_and_raises_as_there():
    codec = MavCodec()
    sensor = [1, 1e39, *([0.0] * 12), 0, 0]  # beyond float32: OverflowError from struct
    with pytest.raises(OverflowError):
        codec.encode_args(mavlink2.MAVLink_hil_sensor_message, sensor)
    leak = (5, b"LEAK", 2**31)  # int32 overflow: struct.error
    with pytest.raises(struct.error):
        codec.encode_args(mavlink2.MAVLink_named_value_int_message, leak)
    with pytest.raises(struct.error):
        codec.encode_args(mavlink2.MAVLink_hil_actuator_controls_message, (-1, [0.0] * 16, 0, 1))
    att = (1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)  # not a HIL type: pymavlink
    assert codec.encode_args(mavlink2.MAVLink_attitude_message, att) == _ref(
        mavlink2.MAVLink_attitude_message, att, 1, 1
    )


def test_hil_sensor_kernel_equals_pymavlink():
    rng = np.random.default_rng(5)
    p = PLAN_INDEX[mavlink2.MAVLink_hil_sensor_message]
    buf = np.zeros(300, np.uint8)
    for trial in range(400):
        a, g, m = (rng.normal(0, 10, 3) for _ in range(3))
        if trial % 5 == 0:
            a[rng.integers(3)] = rng.choice(_F32_EDGE)
        if trial % 7 == 0:  # trailing zeros: the pressure fields and bits
            pf, bits = np.zeros(3), 0
        else:
            pf, bits = rng.normal(1000, 100, 3), int(rng.integers(0, 2**13))
        t = int(rng.integers(1, 2**40))
        seq = trial % 256
        end = encode_hil_sensor(buf, 7, PLANS, p, seq, 1, 51, t, a, g, m, pf, bits)
        args = (t, *a.tolist(), *g.tolist(), *m.tolist(), pf[0], 0.0, pf[1], pf[2], bits, 0)
        assert buf[7:end].tobytes() == _ref(mavlink2.MAVLink_hil_sensor_message, args, 1, 51, seq)


def _clamped(commands) -> list[float]:
    """The answer's rule, plainly: the first 16 clamped to [-1, 1], non-finite -> 0, padded with 0."""
    vals = [0.0] * 16
    for i, c in enumerate(list(commands)[:16]):
        c = float(c)
        vals[i] = (-1.0 if c < -1.0 else 1.0 if c > 1.0 else c) if math.isfinite(c) else 0.0
    return vals


def test_controls_kernel_clamps_and_frames_as_pymavlink():
    rng = np.random.default_rng(9)
    p = PLAN_INDEX[mavlink2.MAVLink_hil_actuator_controls_message]
    buf = np.zeros(300, np.uint8)
    for trial in range(400):
        n = int(rng.integers(0, 20))  # fewer or more than the 16 slots
        c = rng.uniform(-1.5, 1.5, n)
        if n and trial % 3 == 0:
            c[rng.integers(n)] = rng.choice([math.nan, math.inf, -math.inf, -0.0])
        t, flags, mode = int(rng.integers(0, 2**40)), int(rng.integers(0, 4)), int(rng.integers(0, 256))
        end = encode_controls(buf, PLANS, p, trial % 256, 1, 1, t, c, mode, flags)
        args = (t, _clamped(c), mode, flags)
        want = _ref(mavlink2.MAVLink_hil_actuator_controls_message, args, 1, 1, trial % 256)
        assert buf[:end].tobytes() == want


def _signed_frame() -> bytes:
    mav = mavlink2.MAVLink(None, 1, 1)
    mav.signing.secret_key = bytes(range(32))
    mav.signing.link_id = 1
    mav.signing.timestamp = 1000
    mav.signing.sign_outgoing = True
    return bytes(mavlink2.MAVLink_named_value_int_message(5, b"LEAK", 1).pack(mav))


def _too_long() -> bytes:
    """A HEARTBEAT frame with a payload longer than HEARTBEAT's and a valid CRC."""
    body = bytes((10, 0, 0, 0, 1, 1, 0, 0, 0)) + bytes(10)
    crc = mavlink2.x25crc(body[: -0 or None])
    crc.accumulate(bytes((mavlink2.MAVLink_heartbeat_message.crc_extra,)))
    return b"\xfd" + body + struct.pack("<H", crc.crc)


def test_scan_stops_at_what_it_does_not_handle():
    a = _ref(mavlink2.MAVLink_named_value_int_message, (5, b"LEAK", 1))
    other = _ref(mavlink2.MAVLink_attitude_message, (1, 0.1, 0.2, 0.3, 0, 0, 0))
    bad = bytearray(a)
    bad[-1] ^= 0xFF
    signed = _signed_frame()
    assert signed[2] == 1  # incompat flags: signed
    for tail in (other, bytes(bad), b"\x00junk", a[:-3], signed, _too_long()):
        assert scan_frames(np.frombuffer(a + a + tail, np.uint8), PLANS, ALL)[:2] == (2, 2 * len(a)), tail
    # a type not accepted stops it too
    only_ctl = accept_mask([mavlink2.MAVLink_hil_actuator_controls_message])
    assert scan_frames(np.frombuffer(a, np.uint8), PLANS, only_ctl)[:2] == (0, 0)
    assert scan_frames(np.zeros(0, np.uint8), PLANS, ALL)[:2] == (0, 0)


def _stream(rng: random.Random) -> bytes:
    """HIL messages mixed with junk, CRC failures, a signed frame and a non-HIL message."""
    mav = mavlink2.MAVLink(None, 1, 51)
    parts = []
    for k in range(60):
        cls = HIL_TYPES[k % len(HIL_TYPES)]
        parts.append(bytes(cls(*_random_args(cls, rng, 0.3)).pack(mav)))
        if k % 13 == 5:
            parts.append(b"\x01\x02junk\xfd")
        if k % 17 == 3:
            bad = bytearray(parts[-1])
            bad[-2] ^= 0x55
            parts.append(bytes(bad))
        if k % 11 == 7:
            parts.append(bytes(mavlink2.MAVLink_attitude_message(k, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav)))
        if k == 20:
            parts.append(_signed_frame())
    return b"".join(parts)


def _view(plan, vals_row, t, src) -> tuple:
    n = PLANS[plan, 3]
    return HIL_TYPES[plan].msgname, vals_row[:n].tobytes(), t, src


@pytest.mark.parametrize("chunk", [1, 7, 64, 100_000])
@pytest.mark.parametrize("accept", ["all", "controls"])
def test_decode_frames_equals_pymavlink_any_chunking(chunk, accept):
    data = _stream(random.Random(chunk))
    types = HIL_TYPES if accept == "all" else [mavlink2.MAVLink_hil_actuator_controls_message]
    mask = accept_mask(types)
    ref_rx = mavlink2.MAVLink(None, 255, 0)
    ref_rx.robust_parsing = True
    ref_rx.signing.allow_unsigned_callback = lambda *_: True
    want_frames, want_others = [], []  # pymavlink alone, same chunks
    ref = MavCodec()  # its decode is pymavlink's parser, counting
    for i in range(0, len(data), chunk):
        for m in ref.decode(data[i : i + chunk]):
            if type(m) in types:
                t = getattr(m, "time_usec", None)
                src = (m.get_seq(), m.get_srcSystem(), m.get_srcComponent())
                want_frames.append((m.get_type(), _wire_of(m).tobytes(), t, src))
            else:
                want_others.append((m.get_type(), bytes(m.get_msgbuf())))
    codec = MavCodec()
    got_frames, got_others = [], []
    for i in range(0, len(data), chunk):
        frames, others = codec.decode_frames(data[i : i + chunk], mask)
        for k, p in enumerate(frames.plans):
            v = _view(p, frames.vals[k], frames.time_usec[k], frames.src[k])
            got_frames.append(v if "time_usec" in HIL_TYPES[p].fieldnames else (*v[:2], None, v[3]))
        got_others += [(m.get_type(), bytes(m.get_msgbuf())) for m in others]
    assert got_frames == want_frames and got_others == want_others
    assert codec.counters == ref.counters and codec.counters.bad_frames > 0
    assert len(want_frames) > 3 and any(t == "ATTITUDE" for t, _b in want_others)


def test_field_slice_names_the_columns():
    cls = mavlink2.MAVLink_hil_actuator_controls_message
    assert field_slice(cls, "controls") == slice(2, 18) and field_slice(cls, "mode") == slice(18, 19)
    frame = _ref(cls, (5, [0.25] * 16, 3, 1))
    frames, _ = MavCodec().decode_frames(frame, ALL)
    assert frames.vals[0, field_slice(cls, "controls")].tolist() == [0.25] * 16
    assert frames.vals[0, 18] == 3 and frames.word1 == [1] and frames.time_usec == [5]


@pytest.mark.parametrize("words", [(0, 0), (5, 7), (2**53 + 1, 1), (-1, -(2**63)), (-(2**62), 2**63 - 1)])
def test_a_one_frame_scan_gives_the_frames_of_the_general_constructor(words):
    """Frames.one (a read of one frame) equals Frames(info[:, 0].tolist(), vals, info): plans, time_usec
    (the int64 word as the unsigned integer, beyond 2**53 and 2**63 too), word1, src."""
    info = np.array([[3, 250, 1, 51, *words]], dtype=np.int64)
    vals = np.arange(float(PLANS.shape[1] - 4)).reshape(1, -1)
    a, b = Frames.one(vals, info), Frames(info[:, 0].tolist(), vals, info)
    assert (a.plans, a.time_usec, a.word1, a.src, len(a)) == (b.plans, b.time_usec, b.word1, b.src, len(b))
    assert a.vals is vals and a.info is info and a.time_usec == [words[0] % 2**64]
