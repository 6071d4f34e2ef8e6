"""Seeded generators of hostile input for the fuzz tests: MAVLink (v1 and v2) and DroneCAN-over-mcast frames.

Every generator draws from one ``random.Random(seed)``, so a failing run is reproduced by its seed (the tests
print it and take ``HIL_FUZZ_SEED`` from the environment). Nothing here opens a socket.

MAVLink packets come in four families: random bytes; valid packets of random messages of the ardupilotmega
dialect with random field values (NaN, +-inf, extremes, zeros), mostly addressed to system 1; mutations of
valid packets (bit flips, truncation, bad CRC, wrong length byte, huge message id, bogus signature flag,
glued or split packets); and MAVLink v1 packets.
"""

from __future__ import annotations

import math
import random
import struct

from pymavlink.dialects.v10 import ardupilotmega as M1
from pymavlink.dialects.v20 import ardupilotmega as M2

from bridge.can.mcast import encode_packet

SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 1.0, -1.0, 1e-45, 3.0e9)
INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1),
    "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
    "uint64_t": (0, 2**64 - 1),
}
# Messages a fuzzer must not send as *valid* packets: SETUP_SIGNING would install a random key (trust on first
# use, by design) and lock every later unsigned client out, which is the feature, not a failure.
EXCLUDED = {"SETUP_SIGNING"}
# commands worth hitting with random parameters (uniform uint16 values would almost never reach a handler)
KNOWN_COMMANDS = (400, 176, 300, 224, 512, 410, 511, 510, 178, 20, 179, 520, 246, 21, 16, 17, 192, 2500)


class MavlinkFuzzer:
    """Seeded MAVLink packet generator (see module docstring). ``next()`` gives one datagram / write."""

    def __init__(self, seed: int, src_system: int = 255, target_system: int = 1) -> None:
        self.rng = random.Random(seed)
        self.target_system = target_system
        self.enc2 = M2.MAVLink(None, srcSystem=src_system, srcComponent=190)
        self.enc1 = M1.MAVLink(None, srcSystem=src_system, srcComponent=190)
        self.classes2 = sorted(
            (c for c in M2.mavlink_map.values() if c.msgname not in EXCLUDED), key=lambda c: c.id
        )
        self.classes1 = sorted(
            (c for c in M1.mavlink_map.values() if c.msgname not in EXCLUDED), key=lambda c: c.id
        )
        self.counts: dict[str, int] = {}

    # --- field values ---------------------------------------------------------------------------------
    def _scalar(self, ftype: str, name: str):
        r = self.rng
        if ftype in ("float", "double"):
            return r.choice(SPECIAL_FLOATS) if r.random() < 0.5 else r.uniform(-1e4, 1e4)
        lo, hi = INT_RANGES.get(ftype, (0, 255))
        if name == "target_system":
            return r.choice((self.target_system, self.target_system, 0, r.randint(lo, hi)))
        if name == "target_component":
            return r.choice((1, 0, r.randint(lo, hi)))
        if name == "command":
            return r.choice(KNOWN_COMMANDS) if r.random() < 0.7 else r.randint(lo, hi)
        return r.choice((lo, hi, 0, 1, r.randint(lo, hi)))

    def _message(self, cls):
        args = []
        for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
            n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
            if ftype == "char":
                k = self.rng.randint(0, max(n, 1))
                args.append(bytes(self.rng.randint(0, 255) for _ in range(k)))
            elif n:
                args.append([self._scalar(ftype, name) for _ in range(n)])
            else:
                args.append(self._scalar(ftype, name))
        return cls(*args)

    def valid_v2(self, cls=None) -> bytes:
        """A well-formed MAVLink 2 packet (right CRC) of a random message with random field values."""
        for _ in range(20):
            c = cls or self.rng.choice(self.classes2)
            try:
                return bytes(self._message(c).pack(self.enc2))
            except Exception:  # a value the packer refuses (e.g. a string it cannot encode): draw again
                continue
        return self.random_bytes()

    def valid_v1(self) -> bytes:
        for _ in range(20):
            c = self.rng.choice(self.classes1)
            try:
                return bytes(self._message(c).pack(self.enc1))
            except Exception:
                continue
        return self.random_bytes()

    def random_bytes(self) -> bytes:
        r = self.rng
        n = r.choice((0, 1, 6, 12, r.randint(0, 300), r.randint(0, 2000)))
        head = r.choice((b"", b"\xfd", b"\xfe"))
        return head + bytes(r.getrandbits(8) for _ in range(n))

    def mutated(self) -> bytes:
        """A valid packet broken in one of several ways."""
        r = self.rng
        pkt = bytearray(self.valid_v2() if r.random() < 0.8 else self.valid_v1())
        how = r.randrange(9)
        if how == 0 and len(pkt) > 2:  # bit flips
            for _ in range(r.randint(1, 4)):
                i = r.randrange(len(pkt))
                pkt[i] ^= 1 << r.randrange(8)
        elif how == 1:  # truncated
            pkt = pkt[: r.randrange(max(len(pkt), 1))]
        elif how == 2:  # bad CRC
            pkt[-2] ^= 0xFF
        elif how == 3 and len(pkt) > 1:  # wrong length byte
            pkt[1] = r.randrange(256)
        elif how == 4 and pkt[:1] == b"\xfd" and len(pkt) > 9:  # huge / unknown message id (v2: 24 bits)
            pkt[7:10] = r.choice((b"\xff\xff\xff", b"\x00\x00\x80", struct.pack("<I", r.getrandbits(24))[:3]))
        elif how == 5 and pkt[:1] == b"\xfd" and len(pkt) > 2:  # claims a signature it does not carry
            pkt[2] |= 0x01
        elif how == 6:  # extra garbage after a good packet
            pkt += bytes(r.getrandbits(8) for _ in range(r.randint(1, 40)))
        elif how == 7:  # two packets glued, the first one cut
            other = self.valid_v2()
            pkt = pkt[: r.randrange(max(len(pkt), 1))] + other
        else:  # payload swapped for random bytes, CRC left as it was
            for i in range(10, max(len(pkt) - 2, 10)):
                pkt[i] = r.getrandbits(8)
        return bytes(pkt)

    def next(self) -> bytes:
        """One hostile datagram: 25 % random bytes, 30 % valid random v2, 35 % mutated, 10 % v1."""
        x = self.rng.random()
        kind = "random" if x < 0.25 else "valid" if x < 0.55 else "mutated" if x < 0.9 else "v1"
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if kind == "random":
            return self.random_bytes()
        if kind == "valid":
            return self.valid_v2()
        if kind == "mutated":
            return self.mutated()
        return self.valid_v1()


# --------------------------------------------------------------------------------------------- DroneCAN
class CanFuzzer:
    """Seeded CAN-over-mcast packets: random UDP payloads, malformed mcast headers (magic, CRC, length) and
    well-formed frames with random or DroneCAN-shaped ids (RawCommand, esc.Status, NodeStatus, GetNodeInfo,
    multi-frame starts without ends, bad tail bytes, wrong transfer CRC)."""

    DRONECAN_TYPES = (1030, 1034, 341, 1)  # RawCommand, esc.Status, NodeStatus, GetNodeInfo (service)

    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.counts: dict[str, int] = {}

    def _frame(self, can_id: int, data: bytes, extended: bool = True, canfd: bool = False) -> bytes:
        from dronecan.driver.common import CANFrame

        return encode_packet(CANFrame(can_id, bytearray(data), extended, canfd=canfd))

    def _dronecan_id(self) -> int:
        r = self.rng
        dt = r.choice(self.DRONECAN_TYPES)
        src = r.choice((0, 1, 10, 20, 21, 127, r.randint(0, 127)))
        prio = r.randint(0, 31)
        if dt == 1:  # service request/response to a random node
            return (prio << 24) | (dt << 16) | (r.randint(0, 1) << 15) | (r.randint(0, 127) << 8) | 0x80 | src
        return (prio << 24) | (dt << 8) | src

    def next(self) -> bytes:
        r = self.rng
        x = r.random()
        if x < 0.15:
            kind = "random"
            pkt = bytes(r.getrandbits(8) for _ in range(r.randint(0, 100)))
        elif x < 0.35:
            kind = "bad_header"
            pkt = bytearray(self._frame(r.getrandbits(29), bytes(r.getrandbits(8) for _ in range(8))))
            i = r.choice((0, 2, 4, 6, len(pkt) - 1))
            pkt[i] ^= 0x5A
            pkt = bytes(pkt)
        elif x < 0.55:
            kind = "random_id"
            ext = r.random() < 0.8
            cid = r.getrandbits(29) if ext else r.getrandbits(11)
            n = r.randint(0, 8)
            pkt = self._frame(cid, bytes(r.getrandbits(8) for _ in range(n)), ext)
        else:
            kind = "dronecan"
            n = r.randint(0, 8)
            data = bytearray(r.getrandbits(8) for _ in range(n))
            if data:
                # tail byte: start/end/toggle bits and transfer id, often "start of a multi-frame transfer"
                data[-1] = r.choice((0x80, 0xC0, 0x40, 0x20, r.getrandbits(8))) | r.randint(0, 31)
            pkt = self._frame(self._dronecan_id(), bytes(data))
        self.counts[kind] = self.counts.get(kind, 0) + 1
        return pkt


# --------------------------------------------------------------------------------------------- senders
def _pace(rate_hz: float, sent: int, t0: float) -> None:
    import time

    if rate_hz > 0:
        ahead = sent / rate_hz - (time.monotonic() - t0)
        if ahead > 0:
            time.sleep(ahead)


def send_udp(host: str, port: int, seed: int, duration_s: float, rate_hz: float, sources: int, flood: bool):
    """Datagrams to host:port from `sources` sockets (round robin) for duration_s; rate_hz 0 = flat out.
    flood: mostly valid requests (HEARTBEAT, PING, PARAM_REQUEST_LIST, MISSION_REQUEST_LIST, COMMAND_LONG
    REQUEST_MESSAGE) that each cost the vehicle an answer, mixed with the fuzzer's packets."""
    import socket
    import time

    fz = MavlinkFuzzer(seed)
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(max(1, sources))]
    for s in socks:
        s.setblocking(False)
    enc = fz.enc2
    requests = [
        lambda: M2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
        lambda: M2.MAVLink_ping_message(fz.rng.getrandbits(63), fz.rng.getrandbits(32), 0, 0),
        lambda: M2.MAVLink_param_request_list_message(1, 1),
        lambda: M2.MAVLink_mission_request_list_message(1, 1, 0),
        lambda: M2.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0),
        lambda: M2.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 0.3, 9),
        lambda: M2.MAVLink_mission_clear_all_message(1, 1, 0),
    ]
    sent = errors = 0
    t0 = time.monotonic()
    while time.monotonic() - t0 < duration_s:
        for _ in range(50):
            pkt = bytes(fz.rng.choice(requests)().pack(enc)) if flood and fz.rng.random() < 0.7 else fz.next()
            try:
                socks[sent % len(socks)].sendto(pkt, (host, port))
                sent += 1
            except OSError:  # buffer full (flooding): the kernel drops, as a saturated link would
                errors += 1
                time.sleep(0.0002)
        _pace(rate_hz, sent, t0)
    for s in socks:
        s.close()
    return {"sent": sent, "send_errors": errors, **fz.counts}


def send_mcast(bus_number: int, seed: int, duration_s: float, rate_hz: float):
    """Hostile CAN-over-mcast packets onto bus N (loopback, TTL 0) for duration_s."""
    import socket
    import time

    from bridge.can.mcast import MCAST_PORT, group_of

    fz = CanFuzzer(seed)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
    s.bind(("127.0.0.1", 0))
    addr = (group_of(bus_number), MCAST_PORT)
    sent = errors = 0
    t0 = time.monotonic()
    while time.monotonic() - t0 < duration_s:
        for _ in range(20):
            try:
                s.sendto(fz.next(), addr)
                sent += 1
            except OSError:
                errors += 1
        _pace(rate_hz, sent, t0)
    s.close()
    return {"sent": sent, "send_errors": errors, **fz.counts}


def main(argv: list[str] | None = None) -> int:
    """`python -m tests.integration._fuzz udp|mcast ...`: run one sender, print its counts as JSON."""
    import argparse
    import json

    ap = argparse.ArgumentParser()
    ap.add_argument("kind", choices=["udp", "mcast"])
    ap.add_argument("target", help="udp: PORT on 127.0.0.1; mcast: bus number N")
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--duration", type=float, required=True)
    ap.add_argument("--rate", type=float, default=0.0, help="packets/s (0 = flat out)")
    ap.add_argument("--sources", type=int, default=1)
    ap.add_argument("--flood", action="store_true")
    a = ap.parse_args(argv)
    if a.kind == "udp":
        out = send_udp("127.0.0.1", int(a.target), a.seed, a.duration, a.rate, a.sources, a.flood)
    else:
        out = send_mcast(int(a.target), a.seed, a.duration, a.rate)
    print("FUZZ DONE " + json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
