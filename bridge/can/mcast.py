"""CAN over UDP multicast, the wire format of the dronecan package's mcast driver and of ArduPilot SITL.

Bus N is group 239.65.82.N, UDP port 57732. One packet carries one CAN frame, little endian:

    uint16 magic 0x2934 | uint16 CRC-16-CCITT over every byte after it | uint16 flags (bit 0 = CAN FD)
    | uint32 id (bit 31 = extended, bits 0..28 the CAN id) | data (0..8 bytes, or a CAN FD length <= 64)

Unlike the stock driver this runs in-process (no I/O subprocess, no 10 ms select loop) and stays on the
machine: it joins the group on 127.0.0.1, sends with IP_MULTICAST_IF 127.0.0.1 and TTL 0, with loopback on,
and SO_REUSEADDR/SO_REUSEPORT so any number of processes share a bus. Loopback hands every packet we send
back to our own receive socket too; those are dropped in the kernel by a classic BPF socket filter on the
receive socket (source 127.0.0.1 and the port of our send socket, ``own_packet_filter``), so a node that
sends 250 frames per s does not pay 250 extra recvfrom calls for them. Where the filter cannot be attached
(not Linux) the same test runs on each received packet. With the filter on, a read takes every queued
packet in one recvmmsg call (bridge.can.recvmmsg) instead of a recvfrom per packet and one more that
finds the socket empty, and checks and unpacks the whole batch in one compiled call (``decode_batch``:
decode_packet's checks, proven against it in tests/bridge/can/test_can_bus.py): no bytes object and no
per-packet Python checks, only the frame handed on.
"""

from __future__ import annotations

import binascii
import ctypes
import errno
import os
import socket
import struct
import time

import numpy as np
from dronecan.driver.common import CANFrame
from numba import njit

from common.crc16 import CRC16_TABLE

from .driver import CAN_MAX_DATA, CANFD_LENGTHS, CanBus, CanBusError, PackedFrames, WireFrame
from .recvmmsg import BATCH, SLOT, DatagramReader

MCAST_ADDRESS_BASE = "239.65.82"
MCAST_PORT = 57732
MCAST_MAGIC = 0x2934
MCAST_FLAG_CANFD = 0x0001
MCAST_HEADER_LEN = 10
MCAST_MAX_PKT_LEN = MCAST_HEADER_LEN + 64
_EXT_BIT = 1 << 31
_LOOPBACK = "127.0.0.1"
_HDR = struct.Struct("<HHHI")
_BODY_HDR = struct.Struct("<HI")
_MAGIC_CRC = struct.Struct("<HH")


class MalformedPacket(ValueError):
    """A UDP packet that is not a valid CAN-over-multicast frame."""


SO_ATTACH_FILTER = getattr(socket, "SO_ATTACH_FILTER", 26)  # Linux <asm-generic/socket.h>
_BPF = struct.Struct("HBBI")  # struct sock_filter: code, jt, jf, k
_SKF_NET_OFF = 0xFFF00000  # SKF_NET_OFF (-0x100000): offsets from the IP header instead of the UDP one


def own_packet_filter(ip: str, port: int) -> list[tuple[int, int, int, int]]:
    """Classic BPF program (code, jt, jf, k) for a UDP socket: drop packets from ``ip``:``port``, take the
    rest whole. A UDP socket's filter sees the packet from its UDP header: offset 0 is the source port,
    the IPv4 source address is 12 bytes into the IP header (SKF_NET_OFF + 12)."""
    (addr,) = struct.unpack("!I", socket.inet_aton(ip))
    return [
        (0x28, 0, 0, 0),  # ldh [0]                 A = UDP source port
        (0x15, 0, 3, port),  # jeq #port, next, accept
        (0x20, 0, 0, _SKF_NET_OFF + 12),  # ld [net + 12]   A = IPv4 source address
        (0x15, 0, 1, addr),  # jeq #addr, drop, accept
        (0x06, 0, 0, 0),  # drop: ret #0
        (0x06, 0, 0, 0xFFFFFFFF),  # accept: ret #-1 (the whole packet)
    ]


def attach_filter(sock: socket.socket, program: list[tuple[int, int, int, int]]) -> bool:
    """SO_ATTACH_FILTER ``program`` to ``sock`` (the kernel copies it); False where it is refused."""
    raw = b"".join(_BPF.pack(*ins) for ins in program)
    buf = ctypes.create_string_buffer(raw, len(raw))
    fprog = struct.pack("HL", len(program), ctypes.addressof(buf))  # struct sock_fprog: len, pointer
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)
    except OSError:
        return False
    return True


def group_of(bus_number: int) -> str:
    """Multicast group of logical bus `bus_number` (0..255)."""
    if not 0 <= bus_number <= 255:
        raise CanBusError(f"mcast bus number {bus_number} outside 0..255")
    return f"{MCAST_ADDRESS_BASE}.{bus_number}"


def packet_of(can_id: int, extended: bool, data, canfd: bool = False) -> bytes:
    """The UDP payload carrying one CAN frame given by its fields (data: its payload bytes)."""
    body = _BODY_HDR.pack(MCAST_FLAG_CANFD if canfd else 0, can_id | (_EXT_BIT if extended else 0)) + data
    return _MAGIC_CRC.pack(MCAST_MAGIC, binascii.crc_hqx(body, 0xFFFF)) + body


def encode_packet(frame: CANFrame) -> bytes:
    """The UDP payload carrying `frame`."""
    return packet_of(int(frame.id), frame.extended, bytes(frame.data), frame.canfd)


def decode_packet(data: bytes, ts_monotonic: float | None = None, ts_real: float | None = None) -> CANFrame:
    """The CAN frame in UDP payload `data`; raises MalformedPacket (bad length, magic, CRC, payload size).
    ts_*: the frame's time stamps (a reader stamps a whole read with one reading; None: now)."""
    n = len(data)
    if n < MCAST_HEADER_LEN:
        raise MalformedPacket(f"packet of {n} bytes is shorter than the 10-byte header")
    if n > MCAST_MAX_PKT_LEN:
        raise MalformedPacket(f"packet of {n} bytes is longer than {MCAST_MAX_PKT_LEN}")
    magic, crc, flags, message_id = _HDR.unpack_from(data)
    if magic != MCAST_MAGIC:
        raise MalformedPacket(f"bad magic {magic:#06x}")
    if crc != binascii.crc_hqx(memoryview(data)[4:], 0xFFFF):
        raise MalformedPacket("CRC mismatch")
    payload = bytearray(data[MCAST_HEADER_LEN:])
    canfd = bool(flags & MCAST_FLAG_CANFD)
    if (n > MCAST_HEADER_LEN + CAN_MAX_DATA) if not canfd else (n - MCAST_HEADER_LEN not in CANFD_LENGTHS):
        raise MalformedPacket(
            f"payload of {len(payload)} bytes invalid for {'FD' if canfd else 'classic'} CAN"
        )
    extended = bool(message_id & _EXT_BIT)
    can_id = message_id & 0x1FFFFFFF
    if not extended and can_id > 0x7FF:
        raise MalformedPacket(f"base-format id {can_id:#x} exceeds 11 bits")
    if ts_monotonic is None:
        ts_monotonic, ts_real = time.monotonic(), time.time()
    return WireFrame(can_id, payload, extended, ts_monotonic, ts_real, canfd)


_CRC_TABLE = CRC16_TABLE
#: valid CAN FD payload lengths as a lookup (index = length, 0..64)
_FD_OK = np.array([n in CANFD_LENGTHS for n in range(65)], dtype=np.bool_)
#: decode_batch's flag bits per frame
BATCH_EXTENDED, BATCH_CANFD = 1, 2


@njit(cache=True)
def decode_batch(slots, msg_words, n, len_stride, len_off, out):
    """Check and unpack the ``n`` datagrams of one recvmmsg batch (datagram i: ``slots[i * SLOT:]``, its
    length ``msg_words[i * len_stride + len_off]``) as decode_packet does: length 10..74 bytes, magic,
    CRC-16-CCITT over every byte after it, a classic payload <= 8 bytes or a valid CAN FD length, a base id
    <= 0x7FF. The valid ones, in order, go to the rows of ``out`` (int64, BATCH x 4): CAN id, flags
    (BATCH_EXTENDED | BATCH_CANFD), offset of the payload in ``slots``, payload bytes; returns how many were
    valid (the others are malformed). Few arguments: each costs the call time to pass."""
    crc_table, fd_ok = _CRC_TABLE, _FD_OK
    k = 0
    for i in range(n):
        ln = np.int64(msg_words[i * len_stride + len_off])
        o = i * SLOT
        if ln < MCAST_HEADER_LEN or ln > MCAST_MAX_PKT_LEN:
            continue
        if (np.int64(slots[o]) | (np.int64(slots[o + 1]) << 8)) != MCAST_MAGIC:
            continue
        crc = np.int64(0xFFFF)
        for j in range(o + 4, o + ln):
            crc = ((crc << 8) & 0xFFFF) ^ np.int64(crc_table[((crc >> 8) ^ np.int64(slots[j])) & 0xFF])
        if crc != (np.int64(slots[o + 2]) | (np.int64(slots[o + 3]) << 8)):
            continue
        fl = np.int64(slots[o + 4]) | (np.int64(slots[o + 5]) << 8)
        mid = (
            np.int64(slots[o + 6])
            | (np.int64(slots[o + 7]) << 8)
            | (np.int64(slots[o + 8]) << 16)
            | (np.int64(slots[o + 9]) << 24)
        )
        size = ln - MCAST_HEADER_LEN
        canfd = (fl & MCAST_FLAG_CANFD) != 0
        if canfd:
            if not fd_ok[size]:
                continue
        elif size > CAN_MAX_DATA:
            continue
        ext = (mid >> 31) & 1
        can_id = mid & 0x1FFFFFFF
        if ext == 0 and can_id > 0x7FF:
            continue
        out[k, 0] = can_id
        out[k, 1] = (BATCH_EXTENDED if ext else 0) | (BATCH_CANFD if canfd else 0)
        out[k, 2] = o + MCAST_HEADER_LEN
        out[k, 3] = size
        k += 1
    return k


@njit(cache=True)
def decode_batch_into(slots, msg_words, n, len_stride, len_off, rows, ids, flags, lens, data, k0):
    """``decode_batch`` of one recvmmsg batch with each valid frame copied to row ``k0 + j`` of the arrays of
    a bridge.can.driver.PackedFrames (id, flags, byte count, payload); ``rows`` is decode_batch's scratch.
    The caller gives room for ``n`` more rows. Returns how many were valid."""
    k = decode_batch(slots, msg_words, n, len_stride, len_off, rows)
    for j in range(k):
        r = k0 + j
        ids[r], flags[r], ln = rows[j, 0], rows[j, 1], rows[j, 3]
        lens[r] = ln
        o = rows[j, 2]
        for b in range(ln):
            data[r, b] = slots[o + b]
    return k


#: bytes per packet slot of encode_batch: the header and a classic frame's 8 data bytes
PACKET_SLOT = MCAST_HEADER_LEN + CAN_MAX_DATA


@njit(cache=True)
def encode_batch(ids, data, lens, n, out):
    """The UDP payloads (packet_of) of ``n`` classic extended CAN frames given by arrays (``ids`` int64,
    ``data`` n x 8 uint8, ``lens`` int64) into ``out`` (uint8, packet i at i * PACKET_SLOT, 10 + lens[i]
    bytes): magic, CRC-16-CCITT over every byte after it, flags 0, id with the extended bit. Returns n, or
    -1 at the first frame a classic extended frame cannot be (id over 29 bits, more than 8 bytes): the
    caller then sends through the checked path, which says why."""
    crc_table = _CRC_TABLE
    for i in range(n):
        can_id, ln = ids[i], lens[i]
        if can_id < 0 or can_id > 0x1FFFFFFF or ln < 0 or ln > CAN_MAX_DATA:
            return -1
        o = i * PACKET_SLOT
        mid = can_id | _EXT_BIT
        out[o], out[o + 1] = MCAST_MAGIC & 0xFF, MCAST_MAGIC >> 8
        out[o + 4], out[o + 5] = 0, 0
        for j in range(4):
            out[o + 6 + j] = (mid >> (8 * j)) & 0xFF
        for j in range(ln):
            out[o + MCAST_HEADER_LEN + j] = data[i, j]
        crc = np.int64(0xFFFF)
        for j in range(o + 4, o + MCAST_HEADER_LEN + ln):
            crc = ((crc << 8) & 0xFFFF) ^ np.int64(crc_table[((crc >> 8) ^ np.int64(out[j])) & 0xFF])
        out[o + 2], out[o + 3] = crc & 0xFF, crc >> 8
    return n


def parse_bus_number(arg: str) -> int:
    """'' -> 0, '7' -> 7 (the N of 'mcast:N')."""
    if arg == "":
        return 0
    try:
        n = int(arg)
    except ValueError:
        raise CanBusError(f"mcast bus number must be an integer 0..255, got {arg!r}") from None
    group_of(n)
    return n


class BusClaim:
    """A bus number this process holds for a stack it runs (tests, `hil bench`, a scenario's HIL run), so
    that two such stacks on one machine never share a bus: two autopilots on one bus command each other's
    ESCs (measured: a scenario's HIL run beside another on the same bus saw 8875 RawCommands for its 4600
    control steps and flew another trajectory, with no lockstep miss to tell).

    The claim is an abstract Unix socket named after the number (Linux: gone with the process, no file
    left behind); `spec` is the bus spec to hand to the stack's processes. Where abstract sockets do not
    exist the number is only random. Close it (or use it as a context manager) when the stack is stopped.
    """

    def __init__(self, number: int, lock: socket.socket | None) -> None:
        self.number = number
        self.spec = f"mcast:{number}"
        self._lock = lock

    def close(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def __enter__(self) -> BusClaim:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


CLAIM_NUMBERS = range(20, 251)  # the buses handed out: 0 is ArduPilot SITL's and a user's default


def claim_bus(numbers: range = CLAIM_NUMBERS) -> BusClaim:
    """A bus number no other claim on this machine holds, tried from a random one on; CanBusError (one
    line) when every number is held."""
    start = int.from_bytes(os.urandom(2), "little")
    for k in range(len(numbers)):
        n = numbers[(start + k) % len(numbers)]
        lock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) if hasattr(socket, "AF_UNIX") else None
        if lock is None:
            return BusClaim(n, None)
        try:
            lock.bind(f"\0hil-stack.mcast.{n}")
        except OSError as ex:
            lock.close()
            if ex.errno == errno.EADDRINUSE:
                continue
            return BusClaim(n, None)  # no abstract sockets here: a random number, as before
        return BusClaim(n, lock)
    raise CanBusError(f"every mcast bus {numbers.start}..{numbers.stop - 1} is claimed by a running stack")


class McastBus(CanBus):
    """Bus N over UDP multicast on loopback (see module docstring)."""

    spec_syntax = "mcast:N"
    wire_takes_fields = True  # _wire_send_data builds the packet from the id and bytes

    @classmethod
    def from_spec(cls, arg: str) -> McastBus:
        """'mcast:N' (N 0..255; 'mcast:' is bus 0)."""
        return cls(parse_bus_number(arg.strip()))

    def __init__(self, bus_number: int = 0) -> None:
        super().__init__(f"mcast:{bus_number}")
        self.bus_number = bus_number
        self.group = group_of(bus_number)
        self._addr = (self.group, MCAST_PORT)
        rx = tx = None
        try:
            rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if hasattr(socket, "SO_REUSEPORT"):
                rx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            rx.bind(self._addr)  # binding to the group keeps other buses' packets (same port) out
            mreq = socket.inet_aton(self.group) + socket.inet_aton(_LOOPBACK)
            rx.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
            rx.setblocking(False)
            tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(_LOOPBACK))
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
            tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            tx.bind((_LOOPBACK, 0))
            tx.connect(self._addr)  # one destination: send() skips the address and route per packet (~4 %)
            tx.setblocking(False)
        except OSError as ex:
            for s in (rx, tx):
                if s is not None:
                    s.close()
            raise CanBusError(
                f"cannot open mcast:{bus_number} ({self.group}:{MCAST_PORT} on lo): {ex}"
            ) from ex
        self._rx, self._tx = rx, tx
        self._own_port = tx.getsockname()[1]
        self.kernel_filter = attach_filter(rx, own_packet_filter(_LOOPBACK, self._own_port))
        # our own packets dropped in the kernel: every datagram read is a peer's, read in batches
        self._reader = (
            DatagramReader(rx.fileno()) if self.kernel_filter and DatagramReader.available() else None
        )
        if self._reader is not None:  # decode_batch's outputs, one slot per datagram of a batch
            self._b_out = np.zeros((BATCH, 4), dtype=np.int64)
            self._b_view = memoryview(self._reader.slots)
            # loads (or compiles, once per machine) decode_batch before any timed loop; reads nothing
            r = self._reader
            decode_batch(r.slots, r.msg_words, 0, r.len_stride, r.len_off, self._b_out)
            warm = PackedFrames(1)
            decode_batch_into(
                r.slots, r.msg_words, 0, r.len_stride, r.len_off, self._b_out,
                warm.ids, warm.flags, warm.lens, warm.data, 0,
            )  # fmt: skip
        self._tx_buf = np.zeros(BATCH * PACKET_SLOT, dtype=np.uint8)  # encode_batch's packets
        self._tx_view = memoryview(self._tx_buf)
        one = np.zeros((1, 8), dtype=np.uint8)  # loads (or compiles) encode_batch; sends nothing
        encode_batch(np.zeros(1, dtype=np.int64), one, np.zeros(1, dtype=np.int64), 0, self._tx_buf)

    def fileno(self) -> int:
        return self._rx.fileno()

    def _wire_send(self, frame: CANFrame) -> None:
        # a full socket buffer (BlockingIOError, EAGAIN) is refused like a full CAN queue: counted as enobufs
        self._tx.send(encode_packet(frame))

    def _wire_send_data(self, can_id: int, extended: bool, data) -> None:
        self._tx.send(packet_of(can_id, extended, data))

    def transmit_packed(self, ids, data, lens, n: int, origin=None) -> int:
        """CanBus.transmit_packed with the packets built from the arrays in one compiled call (encode_batch)
        and each sent from its slot (one datagram per frame, as always): no frame object, no bytes per frame.
        Frames the other local drivers or the origin's IO hooks must see, a batch beyond BATCH frames and
        one encode_batch refuses go the checked way (CanBus.transmit_packed)."""
        if self.closed:
            raise CanBusError(f"bus {self.spec} is closed")
        hooks = origin is not None and origin._io_hooks
        drivers = self._drivers  # another local driver than the origin needs frame objects
        if hooks or n > BATCH or (drivers and (len(drivers) > 1 or drivers[0] is not origin)):
            return super().transmit_packed(ids, data, lens, n, origin)
        buf, view = self._tx_buf, self._tx_view
        with self._lock:
            if encode_batch(ids, data, lens, n, buf) < 0:
                return super().transmit_packed(ids, data, lens, n, origin)
            send, final = self._tx.send, self.sends_are_final
            refused = 0
            o = 0
            for ln in lens[:n].tolist():
                try:
                    send(view[o : o + MCAST_HEADER_LEN + ln])
                except OSError as ex:
                    self.note_send_failure(ex)
                    refused += 1
                else:
                    if final and self.state == "down":  # the interface takes frames again
                        self.state = "ok"
                o += PACKET_SLOT
            self.counters["tx_frames"] += n - refused
        return refused

    def pump_packed(self, driver, out) -> int | None:
        """CanBus.pump_packed on a bus read in recvmmsg batches whose only driver is ``driver``: each batch
        checked, unpacked and copied into ``out`` by one compiled call (decode_batch_into), no frame object;
        malformed packets and socket errors counted as in pump. None otherwise (a reader without the kernel
        filter, or other local drivers that need the frames queued)."""
        r = self._reader
        if r is None or self.closed or len(self._drivers) != 1 or self._drivers[0] is not driver:
            return None
        words, stride, off = r.msg_words, r.len_stride, r.len_off
        k = 0
        with self._lock:
            while True:
                n, err = r.read_batch()
                if err is not None:
                    self._note_recv_error(err)
                if n == 0:
                    break
                out.n = k
                out.reserve(k + n)
                got = decode_batch_into(
                    r.slots, words, n, stride, off, self._b_out, out.ids, out.flags, out.lens, out.data, k
                )
                if got < n:
                    self.counters["malformed"] += n - got
                k += got
                if n < BATCH:
                    break
            out.n = k
            if k:
                self._note_rx_frames(k)
        return k

    def _wire_recv(self) -> list[CANFrame]:
        if self._reader is not None:
            return self._read_batches()
        packets = []
        recv = self._rx.recvfrom
        while True:
            try:
                data, addr = recv(4096)
            except BlockingIOError:
                break
            except OSError as ex:
                self._note_recv_error(ex)
                break
            if addr[1] == self._own_port and addr[0] == _LOOPBACK:  # only where the filter is refused
                continue
            packets.append(data)
        return self._decode_all(packets)

    def _note_recv_error(self, ex: OSError) -> None:
        """Never let a socket error kill the caller's loop: count it (EAGAIN/EINTR/ECONNREFUSED are not
        faults)."""
        if ex.errno not in (errno.EAGAIN, errno.EINTR, errno.ECONNREFUSED):
            self.note_rx_error(ex)

    def _read_batches(self) -> list[CANFrame]:
        """Every queued datagram as CAN frames: recvmmsg batches, each checked and unpacked by one
        decode_batch call, the frames stamped with one clock reading; malformed ones counted, a socket error
        counted (never raised)."""
        r = self._reader
        out: list[CANFrame] = []
        mono = real = 0.0
        rows, view = self._b_out, self._b_view
        words, stride, off = r.msg_words, r.len_stride, r.len_off
        while True:
            n, err = r.read_batch()
            if err is not None:
                self._note_recv_error(err)
            if n == 0:
                return out
            k = decode_batch(r.slots, words, n, stride, off, rows)
            if k < n:
                self.counters["malformed"] += n - k
            if k:
                if not out:
                    mono, real = time.monotonic(), time.time()
                for can_id, fl, o, ln in rows[:k].tolist():
                    out.append(
                        WireFrame(can_id, bytearray(view[o : o + ln]), fl & 1 != 0, mono, real, fl > 1)
                    )
            if n < BATCH:
                return out

    def _decode_all(self, packets: list) -> list[CANFrame]:
        """The CAN frames of one read's packets, stamped with one clock reading; malformed ones counted."""
        if not packets:
            return []
        mono, real = time.monotonic(), time.time()
        out: list[CANFrame] = []
        for data in packets:
            try:
                out.append(decode_packet(data, mono, real))
            except MalformedPacket:
                self.counters["malformed"] += 1
        return out

    def _close_transport(self) -> None:
        self._rx.close()
        self._tx.close()
