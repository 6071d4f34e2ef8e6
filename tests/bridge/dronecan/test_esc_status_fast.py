"""bridge.dronecan.esc_status_fast: float16 conversions and their table, the esc.Status and NodeStatus
payloads, the broadcast hand-back for CAN FD and anonymous nodes, and the esc.Status decoder, against
dronecan."""

from __future__ import annotations

import random

import numpy as np
import pytest

from bridge.dronecan.esc_status_fast import _F16_FLOATS, _f16_float, float_from_f16


def _dronecan_payload(msg) -> bytes:
    from dronecan import transport

    return bytes(transport.bytes_from_bits(msg._pack(tao=True)))


_F16_EDGES = [
    0.0, -0.0, 1.0, -1.0, 0.5, 65504.0, 65519.0, 65520.0, -65520.0, 1e6, -1e6, float("inf"), float("-inf"),
    float("nan"), 6.1e-5, 6.103515625e-05, 2.0**-24, 2.0**-25, 3e-8, 1e-12, 3.4e38, 1e300, 2049.0, 2051.0,
]  # fmt: skip


def _random_float(rng: random.Random) -> float:
    return rng.choice(_F16_EDGES) if rng.random() < 0.2 else rng.uniform(-1, 1) * 10 ** rng.uniform(-9, 5.2)


def _fast_and_dronecan(decode, frames, fields) -> tuple[list | None, list | None]:
    """The payload fields of ``frames`` by the fast ``decode`` and by dronecan's Transfer.from_frames (None
    where one refuses); where both decode, the transfer's header fields must agree too."""
    from dronecan import transport

    ref = transport.Transfer()
    try:
        ref.from_frames(frames)
        want = [getattr(ref.payload, n) for n in fields]
    except Exception:
        want = None
    try:
        tr = decode(frames)
    except ValueError:
        return None, want
    got = [getattr(tr.payload, n) for n in fields]
    header = ("source_node_id", "transfer_id", "transfer_priority", "data_type_id")
    assert [getattr(tr, h) for h in header] == [getattr(ref, h) for h in header]
    return got, want


def test_float16_conversions_bit_identical_to_dronecan():
    import math
    import struct

    from dronecan import transport

    from bridge.dronecan.esc_status_fast import f16_from_float, float_from_f16

    for h in range(1 << 16):  # every float16 pattern back to a float (NaN payloads included)
        a, b = transport.f32_from_f16(h), float_from_f16(h)
        assert struct.pack("<f", a) == struct.pack("<f", b), hex(h)
    rng = random.Random(12)
    import dronecan

    for v in _F16_EDGES + [_random_float(rng) for _ in range(5000)]:
        st = dronecan.uavcan.equipment.esc.Status()
        st.voltage = v  # dronecan's saturated cast + f16_from_f32
        want = int(transport.be_from_le_bits(st._pack(tao=True)[32:48], 16), 2)
        assert f16_from_float(v) == want, v
        assert math.isnan(v) or float_from_f16(want) == st.voltage


def test_esc_status_and_node_status_payloads_byte_identical_to_dronecan():
    import dronecan

    from bridge.dronecan.esc_status_fast import esc_status_payload, node_status_payload

    rng = random.Random(13)
    ints = [0, 1, 5, 31, 32, 127, 128, 131071, 131072, -131072, -131073, 2**32 - 1, 2**32, -1, -(2**40)]
    for k in range(3000):
        pick = lambda lo, hi: rng.choice(ints) if rng.random() < 0.3 else rng.randint(lo, hi)  # noqa: E731
        vals = dict(
            error_count=pick(0, 2**32 - 1),
            voltage=_random_float(rng),
            current=_random_float(rng),
            temperature=_random_float(rng),
            rpm=pick(-(2**17), 2**17 - 1),
            power_rating_pct=pick(0, 127),
            esc_index=pick(0, 31),
        )
        if k % 7 == 0:
            vals["rpm"] = np.int64(vals["rpm"])  # numpy integers are integers too
        st = dronecan.uavcan.equipment.esc.Status(**vals)
        assert esc_status_payload(**vals) == _dronecan_payload(st), vals
        ns_vals = dict(
            uptime_sec=pick(0, 2**32 - 1),
            health=rng.choice([0, 1, 2, 3, 4, -1]),
            mode=rng.choice([0, 1, 2, 3, 7, 8]),
            sub_mode=rng.randint(0, 9),
            vendor_specific_status_code=pick(0, 0xFFFF),
        )
        ns = dronecan.uavcan.protocol.NodeStatus(**ns_vals)
        got = node_status_payload(*ns_vals.values())
        assert got == _dronecan_payload(ns), ns_vals
    with pytest.raises(TypeError):  # not an integer: left to dronecan (which refuses it too)
        esc_status_payload(1, 16.0, 1.0, 300.0, 12.5, 10, 0)


def test_broadcast_payload_leaves_can_fd_nodes_to_dronecan():
    import os

    import dronecan

    from bridge.can import open_bus
    from bridge.dronecan.esc_status_fast import ESC_STATUS_CRC, ESC_STATUS_DTID, broadcast_payload

    bus = open_bus(f"virtual:fd-{os.getpid()}-{random.random()}")
    node = dronecan.node.Node(bus.driver(), node_id=30)
    node._send_canfd = True
    assert broadcast_payload(node, bytes(14), ESC_STATUS_DTID, ESC_STATUS_CRC) is False
    anon = dronecan.node.Node(bus.driver(), node_id=None)
    assert broadcast_payload(anon, bytes(14), ESC_STATUS_DTID, ESC_STATUS_CRC) is False
    bus.close()


def test_esc_status_fast_decoder_agrees_with_dronecan_on_good_and_bad_transfers():
    import math

    import dronecan
    from dronecan import transport

    from bridge.dronecan.esc_status_fast import decode_esc_status_frames

    rng = random.Random(14)
    fields = ("error_count", "voltage", "current", "temperature", "rpm", "power_rating_pct", "esc_index")
    for k in range(400):
        st = dronecan.uavcan.equipment.esc.Status(
            error_count=rng.randrange(2**32), rpm=rng.randint(-(2**17), 2**17 - 1),
            power_rating_pct=rng.randint(0, 127), esc_index=rng.randint(0, 31),
        )  # fmt: skip
        st.voltage, st.current, st.temperature = (_random_float(rng) for _ in range(3))
        frames = transport.Transfer(
            payload=st, source_node_id=1 + k % 127, transfer_id=k, transfer_priority=rng.choice([16, 20, 31])
        ).to_frames()
        assert len(frames) == 3
        bad = [transport.Frame(f.message_id, bytearray(f.bytes)) for f in frames]
        bad[1].bytes[rng.randrange(7)] ^= 1 << rng.randrange(8)  # one payload bit (CRC)
        tail_bad = [transport.Frame(f.message_id, bytearray(f.bytes)) for f in frames]
        tail_bad[2].bytes[-1] ^= 0x20  # toggle
        variants = [frames, bad, tail_bad, [frames[1], frames[0], frames[2]], frames[:-1], frames[1:]]
        for j, fr in enumerate(variants):
            got, want = _fast_and_dronecan(decode_esc_status_frames, fr, fields)
            if want is None or got is None:
                assert got is want is None, (k, j)
            else:
                same = [a == b or (math.isnan(a) and math.isnan(b)) for a, b in zip(got, want)]
                assert all(same), (k, j, got, want)
            assert (want is not None) == (j == 0), (k, j)  # the good transfer decodes, the damaged ones not
    # a single-frame transfer too short for the 110 bits: both refuse
    short = [transport.Frame(frames[0].message_id, bytearray(b"\x01\x02\x03\xc5"))]
    with pytest.raises(ValueError):
        decode_esc_status_frames(short)
    with pytest.raises(Exception):  # noqa: B017 -- dronecan raises its own errors
        transport.Transfer().from_frames(short)


def test_f16_table_is_float_from_f16_for_every_pattern():
    import math

    for h in range(0x10000):
        a, b = _f16_float(h), float_from_f16(h)
        assert a == b or (math.isnan(a) and math.isnan(b)), h
        assert _F16_FLOATS[h] is not None


def test_node_status_fast_decoder_agrees_with_dronecan_on_good_and_bad_transfers():
    """decode_node_status_frames (the port's NodeStatus path) gives dronecan's values or refuses what
    dronecan refuses: random and edge values, broken tail bytes, a payload too short, extra bytes."""
    import dronecan
    from dronecan import transport

    from bridge.dronecan.esc_status_fast import decode_node_status_frames

    rng = random.Random(15)
    ns_t = dronecan.uavcan.protocol.NodeStatus
    fields = ("uptime_sec", "health", "mode", "sub_mode", "vendor_specific_status_code")
    edges = [0, 1, 2**32 - 1, 2**31]
    for k in range(400):
        msg = ns_t(
            uptime_sec=rng.choice(edges) if k % 5 == 0 else rng.randrange(2**32), health=rng.randint(0, 3),
            mode=rng.randint(0, 7), sub_mode=rng.randint(0, 7),
            vendor_specific_status_code=rng.randrange(2**16),
        )  # fmt: skip
        (frame,) = transport.Transfer(
            payload=msg, source_node_id=1 + k % 127, transfer_id=k, transfer_priority=rng.choice([16, 20, 31])
        ).to_frames()
        b = bytes(frame.bytes)
        variants = [
            b, b[:-1] + bytes([b[-1] ^ 0x20]), b[:-1] + bytes([b[-1] ^ 0x80]), b[:-1] + bytes([b[-1] ^ 0x40]),
            b[:3] + b[-1:], b[:-1] + b"\x99" + b[-1:],
        ]  # fmt: skip
        for j, data in enumerate(variants):
            fr = [transport.Frame(frame.message_id, bytearray(data))]
            got, want = _fast_and_dronecan(decode_node_status_frames, fr, fields)
            assert got == want, (k, j, got, want)
            assert (want is not None) == (j in (0, 5)), (k, j)  # good and longer decode; broken ones not


def test_status_kernel_equals_payload_then_message_frames():
    """The kernel bank_publish frames each esc.Status with (_status_frames_into) gives the frames of
    message_frames(esc_status_payload(...)) byte for byte (the payload proven against dronecan above): random
    and edge values (float16 rounding, subnormals, saturation, +-inf, NaN, -0.0), ints saturated alike,
    every transfer id."""
    import numpy as np

    from bridge.dronecan.esc_status_fast import (
        ESC_STATUS_CRC,
        ESC_STATUS_DTID,
        _status_frames_into,
        esc_status_payload,
    )
    from bridge.dronecan.raw_command_fast import message_frames
    from common.crc16 import CRC16_TABLE_I64

    out = np.zeros(19, dtype=np.uint8)

    def frames(ec, voltage, current, temperature, rpm, pct, idx, tid):
        _status_frames_into(
            ec, voltage, current, temperature, rpm, pct, idx, tid & 0x1F, CRC16_TABLE_I64, out
        )
        b = out.tobytes()
        return [b[:8], b[8:16], b[16:]]

    rng = random.Random(21)
    ints = [0, 1, 5, 31, 32, 127, 128, 131071, 131072, -131072, -131073, 2**32 - 1, 2**32, -1, -(2**40)]
    floats = [
        0.0,
        -0.0,
        65504.0,
        65519.99,
        65520.0,
        -65520.0,
        1e-8,
        -6e-8,
        6.1e-5,
        float("inf"),
        float("-inf"),
    ]
    floats += [float("nan"), 2.0**-24, 2.0**-25, 3 * 2.0**-26, 16.0, 300.0, 1e300]
    for k in range(6000):
        pick = lambda lo, hi: rng.choice(ints) if rng.random() < 0.3 else rng.randint(lo, hi)  # noqa: E731
        f = lambda: rng.choice(floats) if rng.random() < 0.2 else _random_float(rng)  # noqa: E731
        vals = (pick(0, 2**32 - 1), f(), f(), f(), pick(-(2**17), 2**17 - 1), pick(0, 127), pick(0, 31))
        tid = k % 37
        node = rng.randint(1, 127)
        _can_id, want = message_frames(
            esc_status_payload(*vals), ESC_STATUS_DTID, ESC_STATUS_CRC, node, tid, 16
        )
        assert frames(*vals, tid) == want, vals
