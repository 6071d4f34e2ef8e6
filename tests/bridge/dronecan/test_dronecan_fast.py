"""The fast DroneCAN codecs' plans against dronecan's own DSDL metadata, and what they hand back to dronecan.

Their byte-for-byte equivalence with dronecan is proven in test_raw_command_fast.py and
test_esc_status_fast.py.
"""

from __future__ import annotations

import os
import random

import dronecan
import pytest
from dronecan import transport

from bridge.can import open_bus
from bridge.dronecan import esc_status_fast, esc_wire, raw_command_fast
from bridge.dronecan.port import TransferDecoder

RAW_COMMAND = dronecan.uavcan.equipment.esc.RawCommand


def test_the_plans_are_what_dronecan_parses_from_the_dsdl():
    assert raw_command_fast.dsdl_layout(RAW_COMMAND) == raw_command_fast.RAW_COMMAND_LAYOUT
    assert raw_command_fast.RAW_COMMAND_PLAN_OK
    assert esc_status_fast.dsdl_layout(esc_status_fast.ESC_STATUS) == esc_status_fast.ESC_STATUS_LAYOUT
    assert esc_status_fast.dsdl_layout(esc_status_fast.NODE_STATUS) == esc_status_fast.NODE_STATUS_LAYOUT
    assert all(esc_status_fast.PLAN_OK.values())


def test_the_esc_wire_constants_are_the_dsdl_ones():
    (field,) = RAW_COMMAND.fields
    bits = field.type.value_type.bitlen
    assert esc_wire.RAW_CMD_MAX == (1 << (bits - 1)) - 1 and esc_wire.RAW_CMD_MIN == -(1 << (bits - 1))
    assert esc_wire.RAW_COMMAND_MAX_LEN == field.type.max_size


def _raw_frames(cmd, canfd=False):
    return transport.Transfer(
        payload=RAW_COMMAND(cmd=cmd), source_node_id=7, transfer_id=3, transfer_priority=20, canfd=canfd
    ).to_frames()


def _decoded(decoder: TransferDecoder, frames):
    out = None
    for f in frames:
        # the decoder reads dronecan CANFrames as a driver delivers them
        got = decoder.feed(dronecan.driver.common.CANFrame(f.message_id, f.bytes, True, canfd=f.canfd))
        out = got if got is not None else out
    return out


def test_a_can_fd_raw_command_is_decoded_by_dronecan():
    cmd = [random.Random(1).randint(-8192, 8191) for _ in range(9)]
    fd = _raw_frames(cmd, canfd=True)
    with pytest.raises(ValueError):
        raw_command_fast.decode_raw_command_frames(fd)
    dec = TransferDecoder(wanted={(dronecan.dsdl.CompoundType.KIND_MESSAGE, RAW_COMMAND.default_dtid)})
    tr = _decoded(dec, fd)
    assert tr is not None and [int(v) for v in tr.payload.cmd] == cmd


def test_a_dsdl_the_plan_does_not_match_goes_to_dronecan(monkeypatch):
    monkeypatch.setattr(raw_command_fast, "RAW_COMMAND_PLAN_OK", False)
    monkeypatch.setitem(esc_status_fast.PLAN_OK, esc_status_fast.ESC_STATUS_DTID, False)
    frames = _raw_frames([1, -2, 3])
    with pytest.raises(ValueError):
        raw_command_fast.decode_raw_command_frames(frames)
    bus = open_bus(f"virtual:plan-{os.getpid()}-{random.random()}")
    try:
        node = dronecan.node.Node(bus.driver(), node_id=30)
        payload = bytes(14)
        dtid, crc = esc_status_fast.ESC_STATUS_DTID, esc_status_fast.ESC_STATUS_CRC
        assert esc_status_fast.broadcast_payload(node, payload, dtid, crc) is False
    finally:
        bus.close()
