"""UDP MAVLink endpoints of the GCS face: non-blocking, several at once, replies to whoever talks.

Endpoint specs:
- ``udpout:HOST:PORT`` sends to HOST:PORT from an ephemeral local port (QGC/MAVProxy on 14550, MAVSDK
  ``udpin://0.0.0.0:14540``); whatever answers on that socket becomes a peer too.
- ``udpin:HOST:PORT`` listens on HOST:PORT (default host 127.0.0.1) and sends to every address heard from.

`recv()` reads with select timeout 0; malformed bytes are counted, never raised. Loopback by default.

Hostile input: a sender becomes a peer (gets telemetry) only once it sent a valid MAVLink message, at most
MAX_PEERS per endpoint (the least recently heard is dropped), and `recv(deadline)` stops reading at the
deadline, so a flood costs the loop a bounded time per poll; the rest waits in (or overflows) the socket
buffer, as on a saturated radio link.
"""

from __future__ import annotations

import select
import socket
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.gcs.signing import Signing, VerifyingParser
from bridge.mavlink.endpoint import Endpoint, parse_endpoint

PEER_TIMEOUT_S = 30.0  # a learned peer silent for this long is dropped (static targets never are)
MAX_DATAGRAMS_PER_POLL = 500
MAX_PEERS = 8  # learned peers per endpoint (a GCS, MAVSDK, MAVProxy...); more are sent nothing


@dataclass
class LinkStats:
    rx_packets: int = 0
    rx_messages: int = 0
    rx_bad: int = 0  # bad CRC, garbage, undecodable
    rx_unknown: int = 0  # valid framing, unknown message id
    tx_packets: int = 0
    tx_errors: int = 0
    peers_dropped: int = 0  # learned peers pushed out by newer ones (MAX_PEERS)


GCS_SCHEMES = ("udpin", "udpout")


def gcs_endpoint(text: str) -> Endpoint:
    """Parse a GCS endpoint (``udpin:[HOST:]PORT`` or ``udpout:[HOST:]PORT``, HOST 127.0.0.1 by default)."""
    e = parse_endpoint(text)
    if e.kind not in GCS_SCHEMES:
        raise ValueError(f"GCS endpoint {text!r}: expected udpin:HOST:PORT or udpout:HOST:PORT")
    return e


@dataclass
class Channel:
    """An open GCS endpoint: its socket, its static target (udpout) and the peers it learned."""

    endpoint: Endpoint
    sock: socket.socket
    target: tuple[str, int] | None
    peers: dict[tuple[str, int], float] = field(default_factory=dict)
    parsers: dict[tuple[str, int], mavlink.MAVLink] = field(default_factory=dict)

    def destinations(self) -> list[tuple[str, int]]:
        out = list(self.peers)
        if self.target is not None and self.target not in self.peers:
            out.append(self.target)
        return out


class UdpLink:
    """A set of UDP endpoints sharing one MAVLink 2 encoder (sysid/compid, sequence numbers)."""

    def __init__(
        self, endpoints: list[str], sysid: int = 1, compid: int = 1, signing: Signing | None = None
    ) -> None:
        self.encoder = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.encoder.WIRE_PROTOCOL_VERSION = "2.0"
        self.signing: Signing | None = None
        self.stats = LinkStats()
        self.endpoints: list[Channel] = []
        if signing is not None:
            self.set_signing(signing)
        try:
            for spec in endpoints:
                self.endpoints.append(self._open(spec))
        except Exception:
            self.close()
            raise

    @staticmethod
    def _open(spec: str) -> Channel:
        e = gcs_endpoint(spec)
        kind, host, port = e.kind, e.host, e.port
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        if kind == "udpin":
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
            return Channel(e, sock, None)
        sock.bind(("127.0.0.1" if host.startswith("127.") or host == "localhost" else "0.0.0.0", 0))
        return Channel(e, sock, (socket.gethostbyname(host), port))

    def set_signing(self, signing: Signing | None) -> None:
        """Share one signing state between the encoder and every peer's parser (None: no signing)."""
        self.signing = signing
        self.encoder.signing = signing.state if signing is not None else mavlink.MAVLinkSigning()
        for e in self.endpoints:
            e.parsers.clear()

    def local_ports(self) -> list[int]:
        return [e.sock.getsockname()[1] for e in self.endpoints]

    def close(self) -> None:
        for e in self.endpoints:
            e.sock.close()
        self.endpoints = []

    # --- receive ------------------------------------------------------------------------------------
    def recv(self, deadline: float | None = None) -> list[tuple[object, Channel, tuple[str, int]]]:
        """The MAVLink messages waiting now (non-blocking): [(msg, endpoint, sender address)]. With a
        `deadline` (monotonic s) reading stops there; what is left is read at the next call."""
        if not self.endpoints:
            return []
        out = []
        now = time.monotonic()
        ready, _, _ = select.select([e.sock for e in self.endpoints], [], [], 0)
        for e in self.endpoints:
            if e.sock not in ready:
                continue
            for _ in range(MAX_DATAGRAMS_PER_POLL):
                if deadline is not None and time.monotonic() >= deadline:
                    break
                try:
                    data, addr = e.sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ICMP port unreachable from a closed peer: not fatal
                    break
                self.stats.rx_packets += 1
                msgs = self._parse(e, addr, data)
                if msgs:
                    self._learn_peer(e, addr, now)
                elif addr not in e.peers:
                    e.parsers.pop(addr, None)  # garbage from a stranger: keep no state for it
                for msg in msgs:
                    out.append((msg, e, addr))
            for addr, seen in list(e.peers.items()):
                if now - seen > PEER_TIMEOUT_S:
                    del e.peers[addr]
                    e.parsers.pop(addr, None)
        return out

    def _learn_peer(self, e: Channel, addr: tuple[str, int], now: float) -> None:
        if addr not in e.peers and len(e.peers) >= MAX_PEERS:
            oldest = min(e.peers, key=e.peers.get)
            del e.peers[oldest]
            e.parsers.pop(oldest, None)
            self.stats.peers_dropped += 1
        e.peers[addr] = now

    def _parse(self, e: Channel, addr: tuple[str, int], data: bytes) -> list:
        parser = e.parsers.get(addr)
        if parser is None:
            if self.signing is not None:
                parser = VerifyingParser(None)
                parser.signing = self.signing.state  # one replay table for all peers and endpoints
            else:
                parser = mavlink.MAVLink(None)
            parser.robust_parsing = True
            e.parsers[addr] = parser
        good = []
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises MAVError / struct.error on some garbage
            self.stats.rx_bad += 1
            msgs = []
        if len(parser.buf) - parser.buf_index > 0:
            # frames never span UDP datagrams: a truncated tail is bad data and must not eat the next datagram
            self.stats.rx_bad += 1
        parser.buf = bytearray()
        parser.buf_index = 0
        for m in msgs:
            t = m.get_type()
            if t == "BAD_DATA":
                self.stats.rx_bad += 1
            elif t.startswith("UNKNOWN"):
                self.stats.rx_unknown += 1
            else:
                self.stats.rx_messages += 1
                good.append(m)
        return good

    # --- send ------------------------------------------------------------------------------------------
    def pack(self, msg) -> bytes:
        if self.signing is not None:
            self.signing.refresh_clock()
        return msg.pack(self.encoder)

    def send(self, msg, only: tuple[Channel, tuple[str, int]] | None = None) -> None:
        """Pack once and send to every destination (or only to one endpoint/address)."""
        buf = self.pack(msg)
        if only is not None:
            self._sendto(only[0], buf, only[1])
            return
        for e in self.endpoints:
            for dest in e.destinations():
                self._sendto(e, buf, dest)

    def _sendto(self, e: Channel, buf: bytes, dest: tuple[str, int]) -> None:
        try:
            e.sock.sendto(buf, dest)
            self.stats.tx_packets += 1
        except OSError:  # nobody listening (ECONNREFUSED), buffer full: drop, count, carry on
            self.stats.tx_errors += 1
