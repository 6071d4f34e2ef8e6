"""bridge.can: bus specs, the mcast wire codec and its CRC against dronecan's, local delivery between drivers,
malformed packets."""

from __future__ import annotations

import errno
import os
import random
import socket
import struct
import time

import dronecan
import pytest
from dronecan.driver.common import CANFrame
from dronecan.dsdl.common import crc16_from_bytes

from bridge import can as can_pkg
from bridge.can import CanBus, CanBusError, decode_packet, encode_packet, open_bus, socketcan_available
from bridge.can.mcast import MCAST_PORT, MalformedPacket, own_packet_filter
from common.crc16 import crc16_ccitt
from tests.vehicle_sim._esc_rigs import bus_name


def _name() -> str:
    return f"t{os.getpid()}-{random.randrange(1 << 30)}"


def test_bad_specs_raise_clear_errors():
    for spec in ["", "mcast", "mcast:x", "mcast:300", "bogus:1", "virtual:"]:
        with pytest.raises(CanBusError):
            open_bus(spec)


def test_unknown_backend_is_one_line_listing_the_known_ones():
    with pytest.raises(CanBusError) as info:
        open_bus("bogus:1")
    msg = str(info.value)
    assert "\n" not in msg and "'bogus:1'" in msg
    assert all(name in msg for name in can_pkg.BACKENDS)


class _LoopBus(CanBus):
    """A toy backend: frames sent come back on the same attachment (a socketpair makes its fileno)."""

    spec_syntax = "loop:NAME"

    def __init__(self, name: str) -> None:
        super().__init__(f"loop:{name}")
        self._r, self._w = socket.socketpair()
        self._r.setblocking(False)
        self._frames: list[CANFrame] = []

    def fileno(self) -> int:
        return self._r.fileno()

    def _wire_send(self, frame: CANFrame) -> None:
        self._frames.append(frame)
        self._w.send(b"x")

    def _wire_recv(self) -> list[CANFrame]:
        try:
            self._r.recv(4096)
        except BlockingIOError:
            pass
        out, self._frames = self._frames, []
        return out

    def _close_transport(self) -> None:
        self._r.close()
        self._w.close()


def test_a_toy_backend_registered_opens_by_spec(monkeypatch):
    monkeypatch.setitem(can_pkg.BACKENDS, "loop", _LoopBus)
    bus = open_bus("loop:a")
    try:
        assert isinstance(bus, _LoopBus) and bus.spec == "loop:a"
        a, b = bus.driver(), bus.driver()
        a.send(0x123, b"\x01", extended=True)
        frames = b.receive_all()  # the local copy, then the one the toy wire looped back
        assert [(f.id, bytes(f.data)) for f in frames] == [(0x123, b"\x01")] * 2
    finally:
        bus.close()
    with pytest.raises(CanBusError, match="loop:NAME"):
        open_bus("nope:1")


def test_socketcan_reports_reason_when_unavailable():
    ok, reason = socketcan_available("hil-no-such-if0")
    assert not ok and reason
    with pytest.raises(CanBusError, match="socketcan:hil-no-such-if0"):
        open_bus("socketcan:hil-no-such-if0")


def test_mcast_codec_matches_stock_driver_layout():
    f = CANFrame(0x1404060A, bytearray(b"\x01\x02\x03\xc0"), True)
    pkt = encode_packet(f)
    magic, crc, flags, mid = struct.unpack("<HHHI", pkt[:10])
    assert magic == 0x2934 and flags == 0 and mid == 0x1404060A | (1 << 31)
    assert crc == crc16_from_bytes(pkt[4:])
    g = decode_packet(pkt)
    assert (g.id, bytes(g.data), g.extended, g.canfd) == (f.id, bytes(f.data), True, False)
    base = decode_packet(encode_packet(CANFrame(0x7FF, bytearray(b"z"), False)))
    assert (base.id, base.extended) == (0x7FF, False)
    fd = decode_packet(encode_packet(CANFrame(0x10, bytearray(range(12)), True, canfd=True)))
    assert fd.canfd and len(fd.data) == 12


@pytest.mark.parametrize("mutate", ["short", "magic", "crc", "long_classic", "fd_len", "base_id"])
def test_mcast_codec_rejects_malformed(mutate):
    good = bytearray(encode_packet(CANFrame(0x123, bytearray(b"abc"), True)))
    if mutate == "short":
        pkt = good[:9]
    elif mutate == "magic":
        pkt = bytearray(good)
        pkt[0] ^= 0xFF
    elif mutate == "crc":
        pkt = bytearray(good)
        pkt[-1] ^= 0x01
    else:
        flags, mid, data = {
            "long_classic": (0, 0x123 | 1 << 31, bytes(9)),
            "fd_len": (1, 0x5, bytes(13)),
            "base_id": (0, 0x800, b""),
        }[mutate]
        body = struct.pack("<HI", flags, mid) + data
        pkt = struct.pack("<HH", 0x2934, crc16_from_bytes(body)) + body
    with pytest.raises(MalformedPacket):
        decode_packet(bytes(pkt))


def test_virtual_bus_local_and_cross_delivery():
    name = _name()
    a, b = open_bus(f"virtual:{name}"), open_bus(f"virtual:{name}")
    other = open_bus(f"virtual:{name}-other")
    try:
        a1, a2, b1, o1 = a.driver(), a.driver(), b.driver(), other.driver()
        a1.send(0x55, b"hi", extended=True)
        assert a1.receive(0) is None  # a node does not hear itself
        assert bytes(a2.receive(0).data) == b"hi"  # local peer on the same bus object
        got = b1.receive(1.0)
        assert got is not None and got.id == 0x55 and bytes(got.data) == b"hi"
        assert o1.receive(0.02) is None  # other bus names are separate
    finally:
        for x in (a, b, other):
            x.close()


def test_send_rejects_bad_frames():
    bus = open_bus(f"virtual:{_name()}")
    try:
        d = bus.driver()
        with pytest.raises(CanBusError):
            d.send(0x123, bytes(9), extended=True)
        with pytest.raises(CanBusError):
            d.send(0x800, b"", extended=False)
        d.close()
        with pytest.raises(CanBusError):
            d.send(0x1, b"", extended=True)
    finally:
        bus.close()


def test_dronecan_nodes_share_a_virtual_bus():
    bus = open_bus(f"virtual:{_name()}")
    try:
        n1 = dronecan.node.Node(bus.driver(), node_id=21)
        n2 = dronecan.node.Node(bus.driver(), node_id=22)
        seen = []
        n2.add_handler(dronecan.uavcan.equipment.esc.RawCommand, lambda e: seen.append(list(e.message.cmd)))
        n1.broadcast(dronecan.uavcan.equipment.esc.RawCommand(cmd=[1, -2, 3]))
        n2.spin(0)
        assert seen == [[1, -2, 3]]
    finally:
        bus.close()


@pytest.mark.can
def test_bus_delivers_between_connections(can_spec):
    a, b = open_bus(can_spec), open_bus(can_spec)
    try:
        da, db, db2 = a.driver(), b.driver(), b.driver()
        da.send(0x1ABCDE, b"\x01\x02", extended=True)
        f = db.receive(2.0)
        assert f is not None and f.id == 0x1ABCDE and f.extended and bytes(f.data) == b"\x01\x02"
        assert bytes(db2.receive(0).data) == b"\x01\x02"  # every local driver of the bus hears it
        assert da.receive(0.05) is None  # own frames are not looped back
        db.send(0x123, b"std", extended=False)
        f = da.receive(2.0)
        assert f is not None and f.id == 0x123 and not f.extended
        assert bytes(db2.receive(0).data) == b"std"
    finally:
        a.close()
        b.close()


@pytest.mark.can
def test_mcast_counts_garbage(mcast_bus):
    a, b = open_bus(mcast_bus), open_bus(mcast_bus)
    try:
        da, db = a.driver(), b.driver()
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        for junk in (b"", b"\x00" * 5, b"\x34\x29" + bytes(12), bytes(100)):
            s.sendto(junk, (b.group, MCAST_PORT))
        s.close()
        da.send(0x77, b"ok", extended=True)
        f = db.receive(2.0)
        assert f is not None and bytes(f.data) == b"ok"
        assert b.counters["malformed"] == 4
        assert b.counters["rx_frames"] == 1
    finally:
        a.close()
        b.close()


@pytest.mark.can
def test_mcast_own_packets_never_reach_the_receive_socket(mcast_bus):
    """The kernel filter: our own looped-back packets are dropped before the socket queue (no recvfrom for
    them), a peer's packets from 127.0.0.1 with another port and a foreign sender's all pass."""
    a, b = open_bus(mcast_bus), open_bus(mcast_bus)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert a.kernel_filter and b.kernel_filter  # Linux: attached
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        frame = encode_packet(CANFrame(0x55, bytearray(b"x"), True))
        for _ in range(3):
            a._tx.sendto(frame, a._addr)
        b._tx.sendto(frame, b._addr)
        s.sendto(frame, (a.group, MCAST_PORT))
        got = []
        deadline = time.monotonic() + 2.0
        while len(got) < 2 and time.monotonic() < deadline:
            try:
                got.append(a._rx.recvfrom(100)[1][1])  # the raw socket: what the kernel queued
            except BlockingIOError:
                time.sleep(0.01)
        time.sleep(0.05)
        with pytest.raises(BlockingIOError):
            a._rx.recvfrom(100)  # nothing more: a's three own packets were never queued
        assert sorted(got) == sorted([b._own_port, s.getsockname()[1]])
    finally:
        s.close()
        a.close()
        b.close()


def test_own_packet_filter_program():
    prog = own_packet_filter("127.0.0.1", 4321)
    assert prog[1] == (0x15, 0, 3, 4321) and prog[3] == (0x15, 0, 1, 0x7F000001)
    assert prog[-2] == (0x06, 0, 0, 0) and prog[-1] == (0x06, 0, 0, 0xFFFFFFFF)


def test_mcast_crc_equals_dronecan_crc16_on_random_bodies():
    rng = random.Random(7)
    for n in [0, 1, 2, 6, 14, 64, 74, *range(3, 80, 7)]:
        for _ in range(20):
            body = bytes(rng.randrange(256) for _ in range(n))
            assert crc16_ccitt(body) == crc16_from_bytes(body)
    assert crc16_ccitt(b"123456789") == 0x29B1  # the check value of CRC-16-CCITT-FALSE


def test_receive_all_returns_what_a_receive_loop_returns():
    name = bus_name("rx")
    tx_bus, rx_bus = open_bus(name), open_bus(name)
    tx, local = tx_bus.driver(), rx_bus.driver()
    a, b = rx_bus.driver(), rx_bus.driver()
    for k in range(40):
        tx.send(0x1000 + k, bytearray([k, k + 1]), extended=True)
        if k % 7 == 0:  # a frame from a driver of the same bus object (queued directly)
            local.send(0x2000 + k, bytearray([k]), extended=True)
    got_a = [(f.id, bytes(f.data)) for f in a.receive_all()]
    got_b = []
    while (f := b.receive(0)) is not None:
        got_b.append((f.id, bytes(f.data)))
    assert got_a == got_b and len(got_a) == 46
    assert a.receive_all() == []
    for x in (tx, local, a, b, tx_bus, rx_bus):
        x.close()


def test_mcast_batch_sends_one_datagram_per_frame_in_the_stock_layout(mcast_bus):
    """send_frames over mcast: one UDP datagram per CAN frame, each the stock driver's packet of that frame
    (encode_packet), in order, read back by another bus as the same frames."""
    from bridge.can.mcast import packet_of

    tx_bus, rx_bus = open_bus(mcast_bus), open_bus(mcast_bus)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        raw.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        raw.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        raw.bind((tx_bus.group, MCAST_PORT))
        raw.setsockopt(
            socket.IPPROTO_IP,
            socket.IP_ADD_MEMBERSHIP,
            socket.inet_aton(tx_bus.group) + socket.inet_aton("127.0.0.1"),
        )
        raw.settimeout(2.0)
        rng = random.Random(5)
        frames = [(rng.randrange(1 << 29), bytes(rng.randrange(256) for _ in range(rng.randint(0, 8))))
                  for _ in range(6)]  # fmt: skip
        assert tx_bus.driver().send_frames(frames) == 0
        got = [raw.recv(4096) for _ in frames]
        want = [encode_packet(CANFrame(i, bytearray(d), True)) for i, d in frames]
        assert got == want == [packet_of(i, True, d) for i, d in frames]
        rx = rx_bus.driver()
        deadline = time.monotonic() + 2.0
        back: list = []
        while len(back) < len(frames) and time.monotonic() < deadline:
            back += [(f.id, bytes(f.data), f.extended) for f in rx.receive_all()]
        assert back == [(i, d, True) for i, d in frames]
    finally:
        raw.close()
        tx_bus.close()
        rx_bus.close()


def test_mcast_batched_read_equals_a_recvfrom_read(mcast_bus):
    """A read through recvmmsg (bridge.can.recvmmsg, where the kernel drops our own packets) returns what the
    recvfrom loop returns: the same frames in order, more than one batch of them, malformed packets counted
    alike, each bus's own packets left out."""
    from bridge.can.recvmmsg import BATCH, DatagramReader

    if not DatagramReader.available():
        pytest.skip("no recvmmsg here: the recvfrom loop is the only path")
    tx_bus, fast, plain = open_bus(mcast_bus), open_bus(mcast_bus), open_bus(mcast_bus)
    assert fast._reader is not None and fast.kernel_filter
    plain._reader = None
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    try:
        rng = random.Random(8)
        good = encode_packet(CANFrame(0x1234, bytearray(b"abc"), True))
        junk = [b"\x00" * 5, b"\x34\x29" + b"\x00" * 98, b"\x35\x29" + good[2:], good[:-1] + b"\x00"]
        tx, own_fast, own_plain = tx_bus.driver(), fast.driver(), plain.driver()
        sent = 0
        for k in range(2 * BATCH + 17):
            if k % 23 == 5:
                raw.sendto(rng.choice(junk), (tx_bus.group, MCAST_PORT))
            elif k % 31 == 7:  # each bus's own frame: the other bus reads it, its sender does not
                for d in (own_fast, own_plain):
                    d.send(0x777, bytearray([k % 256]), extended=True)
                sent += 1
            else:
                tx.send(
                    rng.randrange(1 << 29),
                    bytearray(rng.randrange(256) for _ in range(rng.randint(0, 8))),
                    True,
                )
                sent += 1
        time.sleep(0.2)  # loopback delivery is immediate; a margin for a loaded machine
        got = [[(f.id, bytes(f.data), f.extended, f.canfd) for f in b._wire_recv()] for b in (fast, plain)]
        assert got[0] == got[1] and len(got[0]) == sent > 2 * BATCH
        assert fast.counters["malformed"] == plain.counters["malformed"] > 0
        assert fast._wire_recv() == [] and fast.counters["rx_errors"] == 0
    finally:
        raw.close()
        for b in (tx_bus, fast, plain):
            b.close()


def test_batched_reader_reports_a_socket_error_instead_of_raising():
    from bridge.can.recvmmsg import DatagramReader

    if not DatagramReader.available():
        pytest.skip("no recvmmsg here")
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    reader = DatagramReader(s.fileno())
    assert reader.read() == ([], None)  # empty: no error
    s.sendto(b"one", s.getsockname())
    s.sendto(b"two", s.getsockname())
    time.sleep(0.05)
    assert reader.read() == ([b"one", b"two"], None)
    fd = os.dup(s.fileno())
    s.close()
    os.close(fd)  # the descriptor is gone now
    packets, err = reader.read()
    assert packets == [] and isinstance(err, OSError) and err.errno == errno.EBADF


def test_decode_batch_equals_decode_packet_on_good_and_damaged_packets():
    """The compiled batch decoder (the mcast read path) takes exactly the packets decode_packet takes, with
    the same id, format and payload, and drops the ones it refuses: random frames of every format and
    length, each also damaged (truncated, extended, magic, CRC, flags, id bits, random bytes)."""
    import numpy as np

    from bridge.can import mcast

    rng = random.Random(21)
    slot, batch = mcast.SLOT, mcast.BATCH
    packets = []
    for _ in range(3000):
        canfd = rng.random() < 0.3
        extended = rng.random() < 0.7
        n = rng.choice(sorted(mcast.CANFD_LENGTHS)) if canfd else rng.randint(0, 8)
        can_id = rng.randrange(1 << 29) if extended else rng.randrange(0x800)
        good = bytearray(
            mcast.packet_of(can_id, extended, bytes(rng.randrange(256) for _ in range(n)), canfd)
        )
        packets.append(bytes(good))
        bad = bytearray(good)
        how = rng.randrange(9)
        if how == 0:
            bad = bad[: rng.randrange(len(bad))]
        elif how == 1:
            bad += bytes(rng.randrange(256) for _ in range(rng.randint(1, 60)))
        elif how == 2:
            bad[rng.randrange(2)] ^= 1 << rng.randrange(8)
        elif how == 3:
            bad[rng.randrange(4, len(bad))] ^= 1 << rng.randrange(8)
        else:  # a consistent CRC over changed flags, id or payload bytes: only the frame rules can refuse it
            body = bytearray(bad[4:])
            if how == 4:
                body[0] ^= 1  # CAN FD flag flipped
            elif how == 5:
                body[5] ^= 0x80  # the extended bit
            elif how == 6:
                body[2 + rng.randrange(4)] = rng.randrange(256)  # id bytes
            elif how == 7:
                body += bytes(rng.randint(1, 60))
            else:
                body = bytearray(rng.randrange(256) for _ in range(rng.randint(0, 80)))
            bad = bytearray(struct.pack("<HH", mcast.MCAST_MAGIC, crc16_ccitt(bytes(body)))) + body
        packets.append(bytes(bad[:slot]))
    packets += [b"", b"\x34\x29", b"\x00" * 10]

    def oracle(p):
        try:
            f = decode_packet(p, 0.0, 0.0)
        except MalformedPacket:
            return None
        return (f.id, f.extended, f.canfd, bytes(f.data))

    slots = np.zeros(batch * slot, dtype=np.uint8)
    words = np.zeros(batch * 16, dtype=np.uint32)  # one mmsghdr is 16 words; its msg_len at word 14
    out = np.zeros((batch, 4), dtype=np.int64)
    seen_good = seen_bad = 0
    for b0 in range(0, len(packets), batch):
        chunk = packets[b0 : b0 + batch]
        for i, p in enumerate(chunk):
            slots[i * slot : i * slot + len(p)] = np.frombuffer(p, dtype=np.uint8)
            words[i * 16 + 14] = len(p)
        k = mcast.decode_batch(slots, words, len(chunk), 16, 14, out)
        got = [
            (i, bool(f & mcast.BATCH_EXTENDED), bool(f & mcast.BATCH_CANFD), slots[s : s + n].tobytes())
            for i, f, s, n in out[:k].tolist()
        ]
        want = [w for w in map(oracle, chunk) if w is not None]
        assert got == want
        seen_good += len(want)
        seen_bad += len(chunk) - len(want)
    assert seen_good > 3000 and seen_bad > 1500  # both sides well exercised


def test_encode_batch_packets_equal_packet_of_and_refuse_what_is_not_a_classic_extended_frame():
    """The compiled packet builder of send_packed (mcast) gives packet_of's bytes for random classic extended
    frames of every length, and refuses (-1) an id over 29 bits or a frame over 8 bytes."""
    import numpy as np

    from bridge.can import mcast

    rng = np.random.default_rng(4)
    n = mcast.BATCH
    for _ in range(50):
        ids = rng.integers(0, 1 << 29, n).astype(np.int64)
        ids[0], ids[1] = 0, (1 << 29) - 1
        data = rng.integers(0, 256, (n, 8)).astype(np.uint8)
        lens = rng.integers(0, 9, n).astype(np.int64)
        out = np.zeros(n * mcast.PACKET_SLOT, dtype=np.uint8)
        assert mcast.encode_batch(ids, data, lens, n, out) == n
        for i in range(n):
            o, ln = i * mcast.PACKET_SLOT, int(lens[i])
            want = mcast.packet_of(int(ids[i]), True, data[i, :ln].tobytes())
            assert out[o : o + 10 + ln].tobytes() == want, i
    one = np.zeros((1, 8), dtype=np.uint8)
    for can_id, ln in ((1 << 29, 8), (-1, 8), (5, 9), (5, -1)):
        assert mcast.encode_batch(np.array([can_id]), one, np.array([ln]), 1, np.zeros(18, np.uint8)) == -1


def test_send_packed_puts_send_frames_frames_on_the_wire_and_to_local_drivers(mcast_bus):
    """BusDriver.send_packed over mcast (packets from the arrays) and over its checked path (another local
    driver on the sending bus, which must hear the frames too; an IO hook; a frame too long, refused with
    send_frames' error and nothing sent): a peer bus reads what send_frames of the same frames puts there,
    and the bus counts them alike."""
    import numpy as np

    from bridge.can import mcast

    spec = mcast_bus
    tx_bus, rx_bus = open_bus(spec), open_bus(spec)
    try:
        tx, rx = tx_bus.driver(), rx_bus.driver()
        rng = np.random.default_rng(9)
        ids = rng.integers(0, 1 << 29, 12).astype(np.int64)
        data = rng.integers(0, 256, (12, 8)).astype(np.uint8)
        lens = rng.integers(0, 9, 12).astype(np.int64)
        frames = [(int(ids[j]), data[j, : lens[j]].tobytes()) for j in range(10)]

        def heard(driver, k):
            deadline = time.monotonic() + 2.0
            got = []
            while len(got) < k and time.monotonic() < deadline:
                got += [(f.id, bytes(f.data), f.extended) for f in driver.receive_all()]
            return got

        want = [(i, d, True) for i, d in frames]
        assert tx.send_packed(ids, data, lens, 10) == 0
        assert heard(rx, 10) == want and tx_bus.counters["tx_frames"] == 10
        assert tx.send_frames(frames) == 0 and heard(rx, 10) == want  # the reference: the same on the wire
        local = tx_bus.driver()  # the checked path: the local driver hears them too
        assert tx.send_packed(ids, data, lens, 10) == 0
        assert heard(rx, 10) == want
        assert [(f.id, bytes(f.data), f.extended) for f in local.receive_all()] == want
        local.close()
        seen = []
        tx.add_io_hook(lambda direction, frame: seen.append((direction, frame.id)))
        assert tx.send_packed(ids, data, lens, 3) == 0 and heard(rx, 3) == want[:3]
        assert seen == [("tx", i) for i in ids[:3].tolist()]
        lens[1] = 9
        with pytest.raises(CanBusError):
            tx.send_packed(ids, data.repeat(2, axis=1), lens, 3)
        assert tx_bus.counters["tx_frames"] == 33 and rx_bus.counters["malformed"] == 0
        assert isinstance(tx_bus, mcast.McastBus)
    finally:
        tx_bus.close()
        rx_bus.close()


def test_receive_packed_straight_from_the_socket_equals_receive_all(mcast_bus):
    """BusDriver.receive_packed on an mcast bus whose only driver it is (each recvmmsg batch unpacked into
    the arrays in one compiled call, no frame object) holds the frames receive_all returns on a bus with a
    second driver (the copied path): the same ids, bytes, formats (base, extended, CAN FD) in order, more
    than one batch and past the arrays' first size, malformed packets and rx_frames counted alike."""
    from bridge.can.driver import PackedFrames
    from bridge.can.recvmmsg import BATCH, DatagramReader

    if not DatagramReader.available():
        pytest.skip("no recvmmsg here: the copied path is the only one")
    tx_bus, fast, plain = open_bus(mcast_bus), open_bus(mcast_bus), open_bus(mcast_bus)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    try:
        rng = random.Random(3)
        d_fast, d_plain, _second = fast.driver(), plain.driver(), plain.driver()
        tx = tx_bus.driver()
        pk_fast, pk_plain = PackedFrames(8), PackedFrames(8)
        for n in (0, 1, 5, 2 * BATCH + 9):
            for k in range(n):
                if k % 17 == 3:
                    raw.sendto(b"\x34\x29" + b"\x00" * 20, (tx_bus.group, MCAST_PORT))
                elif k % 13 == 4:
                    tx.send_frame(CANFrame(0x7FF & k, bytearray(b"base"), False))
                elif k % 11 == 2:
                    tx.send_frame(CANFrame(k, bytearray(range(12)), True, canfd=True))
                else:
                    data = bytearray(rng.randrange(256) for _ in range(rng.randint(0, 8)))
                    tx.send(rng.randrange(1 << 29), data, True)
            time.sleep(0.2)  # loopback delivery is immediate; a margin for a loaded machine
            got = []
            for d, pk in ((d_fast, pk_fast), (d_plain, pk_plain)):
                m = d.receive_packed(pk)
                assert m == pk.n
                got.append([(f.id, bytes(f.data), f.extended, f.canfd) for f in map(pk.frame, range(m))])
            assert got[0] == got[1]
            assert len(got[0]) == n - len([k for k in range(n) if k % 17 == 3])
        assert fast.pump_packed(d_fast, PackedFrames()) == 0  # the straight path was the one taken
        assert plain.pump_packed(d_plain, PackedFrames()) is None  # a second driver: the copied path
        assert not d_fast.queue and fast.counters["rx_frames"] == plain.counters["rx_frames"] > 2 * BATCH
        assert fast.counters["malformed"] == plain.counters["malformed"] > 0
    finally:
        raw.close()
        for b in (tx_bus, fast, plain):
            b.close()
