"""hil.run.gcs_side.wire_roundtrip: the set-points' float32 wire values, field for field those of the
pymavlink MAVLink 2 pack + parse it stands for (kept here as its oracle)."""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

from autopilot.types import Reference
from hil.run.gcs_side import setpoint_messages, wire_roundtrip


def pymavlink_roundtrip(msgs: list) -> list:
    """The messages as pymavlink packs them into MAVLink 2 bytes and parses them back."""
    enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    enc.WIRE_PROTOCOL_VERSION = "2.0"
    dec = mav.MAVLink(None)
    return [dec.decode(bytearray(m.pack(enc))) for m in msgs]


def _fields(m) -> list:
    return [(n, getattr(m, n)) for n in m.fieldnames]


def test_wire_values_equal_pymavlink_pack_and_parse_field_for_field():
    """Random references (wide magnitudes: float32 rounding, subnormals, zeros and signed zeros, both
    messages) through both: the same types, field names and values to the last bit."""
    rng = np.random.default_rng(3)
    checked = 0
    for k in range(400):
        scale = 10.0 ** rng.integers(-42, 6, size=(3, 6))
        rows = rng.normal(size=(3, 6)) * scale
        rows[rng.random((3, 6)) < 0.1] = 0.0
        rows[rng.random((3, 6)) < 0.05] = -0.0
        rows[0, 3:5] = np.clip(rows[0, 3:5], -1.4, 1.4)  # roll and pitch of a quaternion
        ref = Reference(rows[0], rows[1], rows[2])
        ms = int(rng.integers(0, 2**32))
        want = pymavlink_roundtrip(setpoint_messages(ref, ms))
        got = wire_roundtrip(setpoint_messages(ref, ms))
        assert [type(m) for m in got] == [type(m) for m in want]
        for g, w in zip(got, want):
            for (n, a), (_, b) in zip(_fields(g), _fields(w)):
                a_l, b_l = (a, b) if isinstance(b, list) else ([a], [b])
                assert len(a_l) == len(b_l), n
                for x, y in zip(a_l, b_l):
                    assert type(x) is type(y) and (x == y or (math.isnan(x) and math.isnan(y))), (k, n, x, y)
                    if isinstance(y, float):
                        assert math.copysign(1.0, x) == math.copysign(1.0, y), (k, n)
                    checked += 1
    assert checked > 400 * 20
