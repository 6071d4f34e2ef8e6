"""bridge.can fault counting: refused frames (ENOBUFS, interface down, other) never raise out of a send, are
counted by kind and move the bus state; SocketCAN error frames (bus-off, error-passive, restarted) and
receive errors likewise. The SocketCAN bus is driven by a fake python-can neighbour (this machine has no
AF_CAN; the vcan VM runs the real one: tests/integration/test_vcan_hil.py)."""

from __future__ import annotations

import errno
import os
import random
import shutil
import subprocess

import can
import pytest
from dronecan.driver.common import CANFrame

from bridge.can import CanBus, CanBusError, SocketCanBus, open_bus, socketcan_available
from bridge.can.driver import CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_RESTARTED, send_error_kind
from bridge.dronecan.port import DroneCanPort, RawCommandPublisher


class _Refusing(CanBus):
    """A backend whose wire refuses frames with `self.refuse` (an errno) while it is set."""

    spec_syntax = "refusing:NAME"

    def __init__(self, name: str = "x") -> None:
        super().__init__(f"refusing:{name}")
        self.refuse: int | None = None
        self.wire: list[CANFrame] = []

    def fileno(self) -> int:
        return -1

    def _wire_send(self, frame: CANFrame) -> None:
        if self.refuse is not None:
            raise OSError(self.refuse, os.strerror(self.refuse))
        self.wire.append(frame)

    def _wire_recv(self) -> list[CANFrame]:
        return []


def test_a_refused_frame_is_counted_and_reaches_nobody():
    bus = _Refusing()
    a, b = bus.driver(), bus.driver()
    frame = CANFrame(0x10, bytearray(b"x"), True)
    bus.refuse = errno.ENOBUFS
    assert bus.transmit(frame, origin=a) is False  # no exception
    assert not b.queue and not bus.wire
    bus.refuse = errno.ENETDOWN
    a.send(0x10, b"x", extended=True)  # through a dronecan driver: no exception either
    h = bus.health()
    assert (h.tx_errors, h.tx_enobufs, h.tx_down, h.tx_frames, h.state) == (2, 1, 1, 0, "down")
    assert "Network is down" in h.last_error
    bus.refuse = None
    assert bus.transmit(frame, origin=a) and len(b.queue) == 1
    assert bus.health().state == "ok"  # the interface takes frames again


def test_publisher_and_node_status_survive_enobufs():
    bus = _Refusing()
    port = DroneCanPort(bus, node_id=10)
    pub = RawCommandPublisher(port)
    bus.refuse = errno.ENOBUFS
    pub.publish([0.2] * 8)
    assert pub.last_ok is False
    port.poll(0.0)  # NodeStatus due: its broadcast is refused too, silently
    port.poll(1.5)
    assert bus.health().tx_enobufs >= 4  # 3 RawCommand frames + NodeStatus
    bus.refuse = None
    pub.publish([0.2] * 8)
    assert pub.last_ok and len(bus.wire) == 3


def test_send_error_kinds_follow_the_errno_through_wrappers():
    try:
        try:
            raise OSError(errno.EIO, "Input/output error")
        except OSError:
            raise can.CanOperationError("Could not write to serial device") from None
    except can.CanOperationError as wrapped:
        assert send_error_kind(wrapped) == "down"  # found on __context__
    assert send_error_kind(can.CanOperationError("x", errno.ENOBUFS)) == "enobufs"
    assert send_error_kind(BlockingIOError(errno.EAGAIN, "full")) == "enobufs"
    assert send_error_kind(ValueError("odd")) == "other"


class _FakePythonCanSocket:
    """What python-can's SocketcanBus gives our SocketCanBus: scripted sends and receives."""

    def __init__(self) -> None:
        self.send_errors: list[can.CanError] = []
        self.rx: list[object] = []
        self.sent: list[can.Message] = []
        self.timeouts: list[float | None] = []

    def send(self, msg, timeout=None):
        self.timeouts.append(timeout)
        if self.send_errors:
            raise self.send_errors.pop(0)
        self.sent.append(msg)

    def recv(self, timeout=None):
        if not self.rx:
            return None
        item = self.rx.pop(0)
        if isinstance(item, Exception):
            raise item
        return item

    def fileno(self):
        return -1

    def shutdown(self):
        pass


@pytest.fixture
def socketcan():
    """A SocketCanBus on a fake python-can socket (no AF_CAN needed)."""
    bus = SocketCanBus.__new__(SocketCanBus)
    CanBus.__init__(bus, "socketcan:fake0")
    bus._can, bus._bus, bus.iface = can, _FakePythonCanSocket(), "fake0"
    yield bus
    bus.close()


def _error_frame(cls: int, data: bytes = bytes(8)) -> can.Message:
    return can.Message(arbitration_id=cls, is_error_frame=True, data=data, is_extended_id=False)


def test_socketcan_enobufs_never_waits_and_is_counted(socketcan):
    fake = socketcan._bus
    fake.send_errors = [can.CanOperationError("Failed to transmit: No buffer space", errno.ENOBUFS)]
    fake.send_errors.append(can.CanOperationError("Transmit buffer full"))  # no errno: the socket was full
    d = socketcan.driver()
    d.send(0x10, b"a", extended=True)
    d.send(0x10, b"b", extended=True)
    d.send(0x10, b"c", extended=True)
    assert fake.timeouts == [0, 0, 0], "a send must not wait for the socket"
    h = socketcan.health()
    assert (h.tx_enobufs, h.tx_frames, len(fake.sent)) == (2, 1, 1)


def test_socketcan_error_frames_move_the_state(socketcan):
    fake = socketcan._bus
    fake.rx = [
        _error_frame(CAN_ERR_CRTL, bytes([0, 0x08, 0, 0, 0, 0, 0, 0])),  # TX warning
        can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=True),
    ]
    frames = socketcan._wire_recv()
    assert len(frames) == 1 and socketcan.state == "error-warning"
    fake.rx = [_error_frame(CAN_ERR_CRTL, bytes([0, 0x20, 0, 0, 0, 0, 0, 0]))]  # TX passive
    socketcan._wire_recv()
    assert socketcan.state == "error-passive"
    fake.rx = [_error_frame(CAN_ERR_BUSOFF)]
    socketcan._wire_recv()
    h = socketcan.health()
    assert (h.state, h.bus_off, h.error_frames) == ("bus-off", 1, 3) and "bus-off" in h.last_error
    fake.rx = [_error_frame(CAN_ERR_RESTARTED)]
    socketcan._wire_recv()
    assert socketcan.state == "ok"
    fake.rx = [can.CanOperationError("Failed to receive: Network is down", errno.ENETDOWN)]
    assert socketcan._wire_recv() == []
    assert socketcan.state == "down" and socketcan.health().rx_errors == 1
    fake.rx = [can.Message(arbitration_id=0x1, data=b"", is_extended_id=True)]
    socketcan.pump()  # frames from the bus again: the interface is back up
    assert socketcan.state == "ok"


def test_mcast_full_socket_buffer_counts_as_enobufs(mcast_bus):
    bus = open_bus(mcast_bus)
    try:

        class _Full:
            def send(self, *_a):
                raise BlockingIOError(errno.EAGAIN, "Resource temporarily unavailable")

            def close(self):
                pass

        real, bus._tx = bus._tx, _Full()
        try:
            assert bus.transmit(CANFrame(0x1, bytearray(), True)) is False
            assert bus.driver().send_frames([(0x1, b""), (0x2, b"x")]) == 2  # a batch: each frame counted
        finally:
            bus._tx = real
        h = bus.health()
        assert h.tx_enobufs == 3 and h.tx_frames == 0
        assert bus.tx_health() == (h.tx_frames, h.tx_errors, h.error_frames, h.state, h.last_error)
    finally:
        bus.close()


# --- the real kernel (vcan VM) -----------------------------------------------------------------------------
def _sh(*argv: str) -> subprocess.CompletedProcess:
    exe = shutil.which(argv[0]) or shutil.which(argv[0], path="/usr/sbin:/sbin")
    if exe is None:
        pytest.skip(f"{argv[0]} (iproute2) not found")
    return subprocess.run([exe, *argv[1:]], capture_output=True, text=True, timeout=60, check=False)


@pytest.mark.vcan
def test_vcan0_down_and_a_dropping_qdisc_are_counted_never_raised():
    ok, reason = socketcan_available("vcan0")
    if not ok:
        if os.environ.get("HIL_VCAN_VM"):
            pytest.fail(f"inside the vcan VM but vcan0 is unusable: {reason}")
        pytest.skip(f"{reason}; run inside the VM: .ci/vcan-stage (see docs/vcan-vm.md)")
    a, b = open_bus("socketcan:vcan0"), open_bus("socketcan:vcan0")
    da, db = a.driver(), b.driver()
    try:
        da.send(0x10, b"up", extended=True)
        assert db.receive(5.0) is not None and a.health().state == "ok"
        assert _sh("ip", "link", "set", "vcan0", "down").returncode == 0
        try:
            da.send(0x10, b"x", extended=True)  # ENETDOWN: counted, no exception
            h = a.health()
            assert (h.tx_down, h.state) == (1, "down") and "Network is down" in h.last_error, h
            b.pump()  # the reader's socket reports ENETDOWN once
            assert b.health().rx_errors == 1 and b.health().state == "down"
        finally:
            assert _sh("ip", "link", "set", "vcan0", "up").returncode == 0
        da.send(0x10, b"back", extended=True)
        assert a.health().state == "ok"
        got = db.receive(5.0)
        assert got is not None and bytes(got.data) == b"back"
        # a root qdisc that keeps nothing: the kernel drops each frame and the send fails with ENOBUFS
        r = _sh("tc", "qdisc", "add", "dev", "vcan0", "root", "pfifo", "limit", "0")
        assert r.returncode == 0, r.stderr
        try:
            for _ in range(3):
                da.send(0x10, b"q", extended=True)
            h = a.health()
            assert h.tx_enobufs == 3 and h.state == "ok", h
            assert "No buffer space" in h.last_error
            assert db.receive(0.2) is None  # nothing reached the bus
        finally:
            _sh("tc", "qdisc", "del", "dev", "vcan0", "root")
        da.send(0x10, b"ok", extended=True)
        assert db.receive(5.0) is not None and a.health().tx_errors == 4
    finally:
        a.close()
        b.close()


class _Scripted(_Refusing):
    """A refusing backend whose refusals come from a script: one errno (or None: taken) per frame sent."""

    def __init__(self, script: list[int | None]) -> None:
        super().__init__("scripted")
        self.script = list(script)

    def _wire_send(self, frame: CANFrame) -> None:
        self.refuse = self.script.pop(0) if self.script else None
        super()._wire_send(frame)


def test_transmit_frames_is_transmit_of_each_frame_faults_included():
    """A batch (CanBus.transmit_frames, what send_transfer and send_frames use) puts on the wire, on the
    other local drivers, in the counters and in the state exactly what a transmit of each frame does, with
    ENOBUFS / down / other refusals in the middle of the batch."""
    rng = random.Random(3)
    codes = [None, None, None, errno.ENOBUFS, errno.ENETDOWN, errno.EPERM]
    for trial in range(60):
        frames = [(rng.randrange(1 << 29), bytes(rng.randrange(256) for _ in range(rng.randint(0, 8))))
                  for _ in range(rng.randint(1, 7))]  # fmt: skip
        script = [rng.choice(codes) for _ in frames]
        runs = []
        for batch in (False, True):
            bus = _Scripted(script)
            a, b, c = bus.driver(), bus.driver(), bus.driver()
            seen: list = []
            a.add_io_hook(lambda d, f, seen=seen: seen.append((d, f.id, bytes(f.data))))
            if batch:
                refused = a.send_frames(frames)
            else:
                refused = sum(not bus.transmit(CANFrame(i, bytearray(d), True), origin=a) for i, d in frames)
                for i, d in frames:
                    a._tx_hook(CANFrame(i, bytearray(d), True))
            runs.append((
                refused, [(f.id, bytes(f.data), f.extended) for f in bus.wire],
                [[(f.id, bytes(f.data)) for f in q.queue] for q in (a, b, c)],
                bus.health(), sorted(seen),
            ))  # fmt: skip
        assert runs[0] == runs[1], trial
    bus = _Refusing()
    d = bus.driver()
    with pytest.raises(CanBusError, match="exceeds 8"):  # checked before anything is sent
        d.send_frames([(0x10, b"ok"), (0x11, bytes(9))])
    with pytest.raises(CanBusError, match="out of range"):
        d.send_frames([(0x800, b"")], extended=False)
    assert bus.wire == [] and bus.health().tx_frames == 0


def test_a_full_driver_queue_drops_the_oldest_and_counts_them():
    from bridge.can.driver import DRIVER_QUEUE_LEN

    bus = _Refusing()
    d = bus.driver()
    d.queue.extend([CANFrame(1, bytearray(), True)] * (DRIVER_QUEUE_LEN - 2))
    fresh = [CANFrame(2, bytearray([k]), True) for k in range(5)]
    d._enqueue_all(fresh)
    assert d.dropped == 3 and len(d.queue) == DRIVER_QUEUE_LEN and list(d.queue)[-5:] == fresh
