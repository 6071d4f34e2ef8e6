"""Smoke test of a real SocketCAN vcan0 with python-can: two sockets on one interface see each other's frames.

Runs where vcan0 exists (inside the vcan VM: `hil vcan-vm -- .venv/bin/python -m pytest -m vcan`); skips
elsewhere. Frames from another local socket arrive with is_rx=False on some kernels, so that is not checked.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

can = pytest.importorskip("can")

IFACE = "vcan0"

pytestmark = [
    pytest.mark.integration,
    pytest.mark.can,
    pytest.mark.vcan,
    pytest.mark.skipif(
        not Path(f"/sys/class/net/{IFACE}").exists() and not os.environ.get("HIL_VCAN_VM"),
        reason=f"no {IFACE} here: run inside the VM with "
        "`python -m hil.devtools.vcan_vm -- python -m pytest -m vcan`",
    ),
]


@pytest.fixture
def two_buses():
    a = can.Bus(interface="socketcan", channel=IFACE, receive_own_messages=False)
    b = can.Bus(interface="socketcan", channel=IFACE, receive_own_messages=False)
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()


def _recv_matching(bus, arbitration_id: int, timeout: float = 5.0):
    """First frame with this id (other traffic on vcan0 is ignored), or None."""
    import time

    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=left)
        if msg is not None and msg.arbitration_id == arbitration_id:
            return msg
    return None


def test_vcan0_is_up():
    flags = int(Path(f"/sys/class/net/{IFACE}/flags").read_text(), 16)
    assert flags & 0x1, f"{IFACE} is not up (flags {flags:#x})"


@pytest.mark.parametrize(
    ("arbitration_id", "extended", "data"),
    [(0x123, False, b"\x01\x02\x03"), (0x1400_7F0A, True, bytes(range(8))), (0x7FF, False, b"")],
)
def test_frame_crosses_between_sockets(two_buses, arbitration_id, extended, data):
    a, b = two_buses
    a.send(can.Message(arbitration_id=arbitration_id, is_extended_id=extended, data=data))
    got = _recv_matching(b, arbitration_id)
    assert got is not None, f"frame {arbitration_id:#x} sent on socket A never reached socket B"
    assert got.is_extended_id == extended
    assert bytes(got.data) == data
    assert got.dlc == len(data)
    # the sender does not get its own frame back when receive_own_messages is off
    assert _recv_matching(a, arbitration_id, timeout=0.3) is None


def test_receive_filter_drops_other_ids(two_buses):
    a, b = two_buses
    b.set_filters([{"can_id": 0x321, "can_mask": 0x7FF, "extended": False}])
    a.send(can.Message(arbitration_id=0x111, is_extended_id=False, data=b"x"))
    a.send(can.Message(arbitration_id=0x321, is_extended_id=False, data=b"y"))
    first = b.recv(timeout=5.0)
    assert first is not None and first.arbitration_id == 0x321 and bytes(first.data) == b"y"
