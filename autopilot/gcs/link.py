"""MAVLink endpoints of the GCS face (UDP, serial): non-blocking, several at once, replies to whoever talks.

Endpoint specs (bridge.mavlink.endpoint's syntax, as every link of the project):
- ``udpout:HOST:PORT`` sends to HOST:PORT from an ephemeral local port (QGC/MAVProxy on 14550, MAVSDK
  ``udpin://0.0.0.0:14540``); whatever answers on that socket becomes a peer too.
- ``udpin:HOST:PORT`` listens on HOST:PORT (default host 127.0.0.1) and sends to every address heard from.
- ``serial:DEVICE:BAUD`` a serial port (a telemetry radio such as a SiK pair at 57600, a USB cable): one
  peer, the device (bridge.mavlink.transports.serial.SerialPort: writes paced to BAUD / 10 bytes per
  second, a bounded queue, whole messages dropped and counted beyond it, the device reopened when it comes
  back). Its telemetry streams are thinned to fit the line (``SerialChannel``): streams may use
  STREAM_SHARE of the byte budget, measured every SCALE_WINDOW_S; every stream but HEARTBEAT is sent at
  ``scale`` times its rate, and a change of scale is announced as a STATUSTEXT (``UdpLink.notices``).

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
from bridge.mavlink.codec import CodecCounters, robust_parse
from bridge.mavlink.endpoint import Endpoint, parse_endpoint
from bridge.mavlink.transports.serial import PEER_SILENCE_S, SerialPort
from bridge.mavlink.transports.udp import RCVBUF_BYTES

PEER_TIMEOUT_S = 30.0  # a learned peer silent for this long is dropped (static targets never are)
MAX_DATAGRAMS_PER_POLL = 500
MAX_PEERS = 8  # learned peers per endpoint (a GCS, MAVSDK, MAVProxy...); more are sent nothing
# a serial GCS link: telemetry streams may fill half the line's byte budget. A SiK radio pair shares its air
# rate (64 kbit/s by default for a 57600 serial rate) between both directions in time slots, and the rest
# carries what must not wait: command acks, parameter and mission transfers, STATUSTEXT
STREAM_SHARE = 0.5
SCALE_WINDOW_S = 2.0  # the offered stream load is measured over this long before the scale is set again
# scaling starting or ending is announced, and a new scale that differs from the announced one by 25 % or more
SCALE_NOTICE_STEP = 0.25
GCS_QUEUE_S = 0.5  # a serial GCS link queues up to 0.5 s of line time (bursts: parameter lists, missions)
# streams may fill half the queue: the other half is kept for acks, parameters, mission items and STATUSTEXT,
# so a link that is over its budget (before the first rescale, or when the GCS asks for more) loses streams
STREAM_QUEUE_SHARE = 0.5
UNTHINNED = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT})  # presence: always at its own rate


@dataclass
class LinkStats:
    rx_packets: int = 0
    tx_packets: int = 0
    tx_errors: int = 0
    peers_dropped: int = 0  # learned peers pushed out by newer ones (MAX_PEERS)
    parsed: CodecCounters = field(default_factory=CodecCounters)  # what the parsers saw (robust_parse)

    @property
    def rx_messages(self) -> int:
        return self.parsed.messages

    @property
    def rx_bad(self) -> int:
        """Bad CRC, garbage, undecodable, a frame cut at a datagram's end."""
        return self.parsed.bad_frames

    @property
    def rx_unknown(self) -> int:
        """Valid framing, unknown message id."""
        return self.parsed.unknown_messages


GCS_SCHEMES = ("udpin", "udpout", "serial")


def gcs_endpoint(text: str) -> Endpoint:
    """Parse a GCS endpoint (``udpin:[HOST:]PORT``, ``udpout:[HOST:]PORT``, HOST 127.0.0.1 by default, or
    ``serial:DEVICE:BAUD``)."""
    e = parse_endpoint(text)
    if e.kind not in GCS_SCHEMES:
        raise ValueError(
            f"GCS endpoint {text!r}: expected udpin:HOST:PORT, udpout:HOST:PORT or serial:DEVICE:BAUD"
        )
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


class SerialChannel:
    """An open serial GCS endpoint: the paced port, one stream parser, the stream thinning (module doc).

    ``addr`` stands for the one peer, the device, where a UDP channel has addresses."""

    def __init__(self, endpoint: Endpoint, port: SerialPort, clock=time.monotonic) -> None:
        self.endpoint, self.port, self.sock = endpoint, port, port  # sock: what the loop selects on
        self.addr = ("serial", endpoint.host)
        self.target = None
        self.peers: dict = {}
        self.parser: mavlink.MAVLink | None = None
        self.scale = 1.0  # streams go out at this fraction of their rates
        self.streams_dropped = 0  # stream messages refused because the queue was past STREAM_QUEUE_SHARE
        self.announced = 1.0
        self._credit: dict[int, float] = {}
        self._clock = clock
        self._window0 = clock()
        self._stream_bytes = 0
        self._heard = -1e18  # when bytes last came from the device

    def heard(self, now: float) -> str | None:
        """Bytes came in: a ground station that starts talking after PEER_SILENCE_S of silence is told
        the current scale (the notice went out before it listened)."""
        new = now - self._heard >= PEER_SILENCE_S
        self._heard = now
        return self.notice() if new and self.scale < 1.0 else None

    def notice(self, offered: float | None = None) -> str:
        """The STATUSTEXT of the current scale: one 50-character chunk (the link it arrives on is the one it
        is about), e.g. "Telemetry at 62% rate: 57600 baud (4.6/2.9 kB/s)"."""
        if self.scale == 1.0:
            return f"Telemetry at full rate: {self.endpoint.port} baud"
        room = STREAM_SHARE * self.port.budget
        load = f" ({offered / 1000:.1f}/{room / 1000:.1f} kB/s)" if offered else ""
        return f"Telemetry at {self.scale * 100:.0f}% rate: {self.endpoint.port} baud{load}"

    def destinations(self) -> list:
        return [self.addr]

    def write(self, buf: bytes, mid: int | None) -> bool:
        """Send ``buf``; a stream message (``mid`` given) only as often as the scale lets it through."""
        if mid is not None and mid not in UNTHINNED:
            self._stream_bytes += len(buf)
            credit = self._credit.get(mid, 1.0) + self.scale
            if credit < 1.0:
                self._credit[mid] = credit
                return True  # thinned: not sent, as planned
            self._credit[mid] = credit - 1.0
            port = self.port
            if port.stats.queued + len(buf) > STREAM_QUEUE_SHARE * port.queue_limit:
                self.streams_dropped += 1  # the rest of the queue is kept for what must not wait
                return False
        return self.port.write(buf)

    def rescale(self) -> str | None:
        """Every SCALE_WINDOW_S: the scale that fits the offered streams into STREAM_SHARE of the budget.
        Returns the notice to announce when it moved by SCALE_NOTICE_STEP (or back to full rates)."""
        now = self._clock()
        span = now - self._window0
        if span < SCALE_WINDOW_S:
            return None
        offered = self._stream_bytes / span  # B/s of streams at full rates (thinned ones included)
        self._window0, self._stream_bytes = now, 0
        room = STREAM_SHARE * self.port.budget
        self.scale = 1.0 if offered <= room else max(0.01, room / offered)
        old = self.announced
        crossed = (self.scale < 1.0) != (old < 1.0)  # into or out of scaling: always said
        if not crossed and abs(self.scale - old) < SCALE_NOTICE_STEP * old:
            return None
        self.announced = self.scale
        return self.notice(offered)


class UdpLink:
    """A set of GCS endpoints (UDP sockets, serial ports) sharing one MAVLink 2 encoder (sysid/compid,
    sequence numbers). ``notices``: STATUSTEXT texts for the server to send (stream rates scaled)."""

    def __init__(
        self, endpoints: list[str], sysid: int = 1, compid: int = 1, signing: Signing | None = None
    ) -> None:
        self.encoder = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.encoder.WIRE_PROTOCOL_VERSION = "2.0"
        self.signing: Signing | None = None
        self.stats = LinkStats()
        self.endpoints: list[Channel | SerialChannel] = []
        self.notices: list[str] = []
        if signing is not None:
            self.set_signing(signing)
        try:
            for spec in endpoints:
                self.endpoints.append(self._open(spec))
        except Exception:
            self.close()
            raise

    @staticmethod
    def _open(spec: str) -> Channel | SerialChannel:
        e = gcs_endpoint(spec)
        kind, host, port = e.kind, e.host, e.port
        if kind == "serial":
            return SerialChannel(e, SerialPort(host, port, queue_s=GCS_QUEUE_S))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)  # a GCS's bursts (udp.py)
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
            if isinstance(e, SerialChannel):
                e.parser = None
            else:
                e.parsers.clear()

    def local_ports(self) -> list[int]:
        return [e.sock.getsockname()[1] for e in self.endpoints if isinstance(e, Channel)]

    def room(self) -> int:
        """Bytes that can be sent now without a serial queue dropping them (large on UDP-only links)."""
        serial = [e.port for e in self.endpoints if isinstance(e, SerialChannel)]
        rooms = [p.queue_limit - p.stats.queued for p in serial if p.is_open]
        return min(rooms) if rooms else 1 << 30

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
        serial = [e for e in self.endpoints if isinstance(e, SerialChannel)]
        for e in serial:
            out += self._recv_serial(e, now)
        udp = [e for e in self.endpoints if isinstance(e, Channel)]
        ready, _, _ = select.select([e.sock for e in udp], [], [], 0) if udp else ([], [], [])
        for e in udp:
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

    def _recv_serial(self, e: SerialChannel, now: float) -> list:
        """A serial channel: reopen a returned device, send what its budget allows, read and parse (a byte
        stream: a frame may span reads, so its parser keeps its buffer), rescale its streams."""
        port = e.port
        if not port.is_open and port.reopen_due():
            e.parser = None
        port.pump()
        data = port.read()
        notice = e.rescale()
        if notice:
            self.notices.append(notice)
        if not data:
            return []
        notice = e.heard(now)
        if notice:
            self.notices.append(notice)
        self.stats.rx_packets += 1
        if e.parser is None:
            e.parser = self._new_parser()
        msgs, raised = robust_parse(e.parser, data, self.stats.parsed)
        if raised:  # its state is not to be trusted: the next bytes start a new parser
            e.parser = None
        return [(m, e, e.addr) for m in msgs]

    def _new_parser(self) -> mavlink.MAVLink:
        """A robust parser of one peer's bytes, verifying signatures when signing is on (one replay table
        for all peers and endpoints)."""
        if self.signing is not None:
            parser = VerifyingParser(None)
            parser.signing = self.signing.state
        else:
            parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        return parser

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
            parser = e.parsers[addr] = self._new_parser()
        msgs, _raised = robust_parse(parser, data, self.stats.parsed)
        if len(parser.buf) - parser.buf_index > 0:
            # frames never span UDP datagrams: a truncated tail is bad data and must not eat the next datagram
            self.stats.parsed.bad_frames += 1
        parser.buf = bytearray()
        parser.buf_index = 0
        return msgs

    # --- send ------------------------------------------------------------------------------------------
    def pack(self, msg) -> bytes:
        if self.signing is not None:
            self.signing.refresh_clock()
        return msg.pack(self.encoder)

    def send(self, msg, only: tuple | None = None, stream: bool = False) -> None:
        """Pack once and send to every destination (or only to one endpoint/address). ``stream``: a
        telemetry stream message, which a serial channel may thin to fit its line."""
        buf = self.pack(msg)
        mid = msg.get_msgId() if stream else None
        if only is not None:
            self._sendto(only[0], buf, only[1], mid)
            return
        for e in self.endpoints:
            for dest in e.destinations():
                self._sendto(e, buf, dest, mid)

    def _sendto(self, e, buf: bytes, dest, mid: int | None = None) -> None:
        if isinstance(e, SerialChannel):
            if e.write(buf, mid):
                self.stats.tx_packets += 1
            else:  # the device is away or its queue is full: dropped, counted (the port counts bytes)
                self.stats.tx_errors += 1
            return
        try:
            e.sock.sendto(buf, dest)
            self.stats.tx_packets += 1
        except OSError:  # nobody listening (ECONNREFUSED), buffer full: drop, count, carry on
            self.stats.tx_errors += 1
