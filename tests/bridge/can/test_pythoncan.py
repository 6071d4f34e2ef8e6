"""bridge.can.pythoncan: python-can's virtual interface through the generic path, an slcan adapter emulated on
a pty (tests/bridge/can/_slcan_adapter.py) spoken to by python-can's own slcan interface, the spec grammar,
and sends that never block or raise when the adapter fails."""

from __future__ import annotations

import errno
import os
import random
import threading
import time

import can
import pytest
from dronecan.driver.common import CANFrame

from bridge.can import CanBusError, PythonCanBus, open_bus
from bridge.can.pythoncan import TX_QUEUE_LEN, parse_bitrate, parse_spec
from bridge.dronecan.port import RAW_COMMAND, DroneCanPort, RawCommandPublisher
from tests.bridge.can._slcan_adapter import SlcanAdapter


def _name() -> str:
    return f"pc{os.getpid()}-{random.randrange(1 << 30)}"


def _wait(cond, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def test_spec_grammar():
    assert parse_spec("slcan:/dev/ttyACM0@1M") == ("slcan", "/dev/ttyACM0", 1_000_000, {})
    assert parse_spec("virtual:ch0") == ("virtual", "ch0", None, {})
    assert parse_spec("socketcand:can0,host=10.0.0.5,port=29536") == (
        "socketcand",
        "can0",
        None,
        {"host": "10.0.0.5", "port": 29536},
    )
    assert parse_spec("pcan:PCAN_USBBUS1@500k,fd=true")[2:] == (500_000, {"fd": True})
    assert parse_bitrate("1000000") == parse_bitrate("1m") == 1_000_000
    for bad in ["slcan", ":x", "slcan:", "slcan:/dev/x@fast", "slcan:/dev/x@5", "virtual:a,flag"]:
        with pytest.raises(CanBusError) as info:
            open_bus(f"pythoncan:{bad}")
        assert "\n" not in str(info.value)


def test_unknown_interface_and_unopenable_channel_are_one_line():
    with pytest.raises(CanBusError, match=r"unknown python-can interface 'nope'.*slcan"):
        open_bus("pythoncan:nope:x")
    with pytest.raises(CanBusError, match="cannot open pythoncan:slcan:/dev/hil-no-such-tty@1000000") as info:
        open_bus("pythoncan:slcan:/dev/hil-no-such-tty@1M")
    assert "\n" not in str(info.value)


def test_virtual_interface_through_the_generic_path_carries_dronecan():
    ch = _name()
    a, b = open_bus(f"pythoncan:virtual:{ch}"), open_bus(f"pythoncan:virtual:{ch}")
    try:
        assert a.fileno() == -1  # python-can's virtual bus has no descriptor: polled
        pub = RawCommandPublisher(DroneCanPort(a, node_id=10))
        got = []
        rx = DroneCanPort(b)
        rx.subscribe(RAW_COMMAND, lambda tr, now: got.append(list(tr.payload.cmd)))
        raw = pub.publish([0.5, -0.25, 0.0, 1.0])
        assert pub.last_ok
        assert _wait(lambda: (rx.poll(0.0), got)[1] != [])
        assert got == [raw]
        # a reader blocking in receive(timeout) polls the descriptor-less bus and returns on the frame
        d = b.driver()
        threading.Timer(0.05, lambda: a.driver().send(0x55, b"hi", extended=False)).start()
        f = d.receive(30.0)  # returns with the frame (None only at the timeout)
        assert f is not None and f.id == 0x55 and bytes(f.data) == b"hi"
        assert a.health().tx_errors == 0 and a.health().state == "ok"
    finally:
        a.close()
        b.close()


class _StalledSend:
    """A python-can send that hangs (an adapter that stopped taking frames) until released."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.calls = 0

    def __call__(self, msg, timeout=None):
        self.calls += 1
        self.release.wait(5.0)


def test_a_stalled_adapter_never_blocks_the_sender_and_overflow_is_counted():
    bus = PythonCanBus("virtual", _name())
    stalled = _StalledSend()
    bus._bus.send = stalled  # the adapter's send hangs
    try:
        d = bus.driver()
        frame = CANFrame(0x10, bytearray(b"x"), True)
        assert bus.transmit(frame, origin=d)
        assert _wait(lambda: stalled.calls == 1)  # that frame is with the hanging send
        t0 = time.monotonic()
        results = [bus.transmit(frame, origin=d) for _ in range(TX_QUEUE_LEN + 20)]
        took = time.monotonic() - t0
        assert took < 1.0, f"{len(results)} sends took {took:.2f} s: a send waited for the adapter"
        # TX_QUEUE_LEN wait in the queue, the rest are refused at once
        assert results.count(False) == 20 and bus.health().tx_enobufs == 20
        assert "transmit queue full" in bus.health().last_error
    finally:
        stalled.release.set()
        bus.close()


def test_send_failures_in_the_adapter_are_counted_by_kind():
    bus = PythonCanBus("virtual", _name())
    codes = iter([errno.ENOBUFS, None, errno.ENETDOWN])

    def failing(msg, timeout=None):
        raise can.CanOperationError("Failed to transmit", next(codes))

    bus._bus.send = failing
    try:
        for _ in range(3):
            assert bus.transmit(CANFrame(0x10, bytearray(b"x"), True))  # taken by the queue
        assert _wait(lambda: bus.health().tx_errors == 3)
        h = bus.health()
        assert (h.tx_enobufs, h.tx_down, bus.counters["tx_other"]) == (1, 1, 1)
        # queued is not sent: the state stays down until the adapter really takes a frame again; "down"
        # (ENETDOWN) has the adapter reopened (a fresh python-can bus, its own send)
        assert h.state == "down"
        assert _wait(lambda: bus.counters["reopens"] == 1) and not bus.reopening
        assert bus.transmit(CANFrame(0x10, bytearray(b"x"), True))
        assert _wait(lambda: bus.health().state == "ok")
    finally:
        bus.close()


# --- slcan on an emulated adapter -------------------------------------------------------------------------
@pytest.fixture
def adapter():
    side = open_bus(f"virtual:{_name()}")
    a = SlcanAdapter(side)
    yield a
    a.close()
    side.close()


def _slcan(adapter: SlcanAdapter) -> PythonCanBus:
    # sleep_after_open=0: python-can waits 2 s by default for a real adapter's USB enumeration
    return open_bus(f"pythoncan:slcan:{adapter.path}@1M,sleep_after_open=0")


def test_slcan_adapter_is_set_up_and_bridges_both_ways(adapter):
    bus = _slcan(adapter)
    try:
        # python-can writes its set-up commands without waiting for the replies: the adapter may lag
        assert _wait(lambda: adapter.is_open), adapter.commands
        assert adapter.bitrate == 1_000_000 and "S8" in adapter.commands and adapter.commands[-1] == "O"
        assert bus.fileno() >= 0  # a tty: select works
        host = bus.driver()
        far = adapter.bus.driver()
        host.send(0x1401020A, b"\x01\x02\x03\xc0", extended=True)
        host.send(0x123, b"", extended=False)
        frames: list = []
        assert _wait(lambda: frames.extend(far.receive_all()) or len(frames) == 2)
        assert [(f.id, bytes(f.data), f.extended) for f in frames] == [
            (0x1401020A, b"\x01\x02\x03\xc0", True),
            (0x123, b"", False),
        ]
        assert "T1401020A4010203C0" in adapter.commands and "t1230" in adapter.commands
        far.send(0x7FF, b"\xaa\xbb", extended=False)
        far.send(0x10, bytes(range(8)), extended=True)
        got: list = []
        assert _wait(lambda: got.extend(host.receive_all()) or len(got) == 2)
        assert [(f.id, bytes(f.data), f.extended) for f in got] == [
            (0x7FF, b"\xaa\xbb", False),
            (0x10, bytes(range(8)), True),
        ]
        assert bus.health().tx_errors == 0 and bus.counters["malformed"] == 0
    finally:
        bus.close()
    assert _wait(lambda: adapter.commands[-1] == "C") and not adapter.is_open


def test_an_unplugged_slcan_adapter_is_counted_never_raised(adapter):
    bus = _slcan(adapter)
    try:
        port = DroneCanPort(bus, node_id=10)
        pub = RawCommandPublisher(port)
        pub.publish([0.1] * 8)
        assert _wait(lambda: adapter.to_bus >= 3)
        adapter.unplug()
        for k in range(20):  # the control loop goes on publishing and polling
            pub.publish([0.1] * 8)
            port.poll(0.1 * k)
            time.sleep(0.005)
        assert _wait(lambda: bus.health().tx_errors > 0)
        h = bus.health()
        assert h.tx_down > 0 and h.state == "down", h
        assert "send" in h.last_error
    finally:
        bus.close()


def test_an_unplugged_slcan_adapter_is_reopened_when_it_comes_back(tmp_path):
    side = open_bus(f"virtual:{_name()}")
    adapter = SlcanAdapter(side, link=str(tmp_path / "usb-CANable-if00"))  # as /dev/serial/by-id/ names it
    bus = _slcan(adapter)
    try:
        port = DroneCanPort(bus, node_id=10)
        pub = RawCommandPublisher(port)
        far = adapter.bus.driver()

        def run(seconds: float) -> None:  # the control loop: publish and poll at ~100 Hz
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                pub.publish([0.1] * 8)
                port.poll(time.monotonic())
                time.sleep(0.01)

        run(0.2)
        assert _wait(lambda: adapter.to_bus >= 3)
        adapter.unplug()
        run(1.5)  # gone: down, every send refused at once (the failsafe's input), reopen attempts fail
        h = bus.health()
        assert h.state == "down" and bus.reopening and h.tx_down > 10
        tries = bus.counters["reopen_attempts"]
        assert tries >= 1 and bus.counters["reopens"] == 0, bus.counters
        refused = h.tx_errors
        adapter.replug()  # a new pty behind the same name
        assert _wait(lambda: (run(0.05), bus.counters["reopens"] == 1)[1], timeout=10.0), bus.counters
        assert _wait(lambda: (run(0.05), adapter.is_open and adapter.bitrate == 1_000_000)[1])
        far.receive_all()
        run(0.3)
        assert bus.health().state == "ok" and not bus.reopening
        assert len(far.receive_all()) >= 3  # RawCommands reach the bus again
        h = bus.health()
        run(0.3)
        assert bus.health().tx_errors == h.tx_errors  # none refused any more
        assert h.tx_errors >= refused and bus.counters["reopen_attempts"] >= tries
    finally:
        bus.close()
        adapter.close()
        side.close()
