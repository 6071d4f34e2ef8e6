"""MAVLink 2 wire helpers: a counting codec and non-blocking server endpoints (TCP one-client, UDP).

The codec wraps pymavlink's generated ``common`` dialect (MAVLink 2). Parsing is robust: junk bytes, CRC
failures and unknown message ids come back as counted events, never as exceptions. The endpoints move raw
bytes only (no message knowledge), so the HIL server and the autopilot can share them.

Loopback by default (host 127.0.0.1): nothing here sends traffic off the machine unless a caller asks.
"""

from __future__ import annotations

import select
import socket
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from bridge.mavlink.fast_codec import FastEncoder, split_fast, split_lite

__all__ = [
    "Endpoint",
    "MavCodec",
    "TcpServer",
    "UdpServer",
    "mavlink2",
    "open_server",
    "parse_endpoint",
]


@dataclass(frozen=True)
class Endpoint:
    """A server endpoint: ``kind`` is 'tcp' or 'udp', ``host`` the address to bind, ``port`` the port."""

    kind: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


def parse_endpoint(spec: str, host: str = "127.0.0.1") -> Endpoint:
    """Parse 'tcp:4560', 'udp:14560' or 'tcp:HOST:PORT' into an Endpoint. Raises ValueError with the fix."""
    parts = str(spec).strip().split(":")
    if len(parts) == 3:
        kind, host, port_s = parts
    elif len(parts) == 2:
        kind, port_s = parts
    else:
        raise ValueError(f"bad HIL endpoint {spec!r}: use tcp:PORT or udp:PORT (e.g. tcp:4560)")
    kind = kind.lower()
    if kind not in ("tcp", "udp"):
        raise ValueError(f"bad HIL endpoint {spec!r}: transport must be tcp or udp (e.g. tcp:4560)")
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(
            f"bad HIL endpoint {spec!r}: port must be a number 1..65535 (e.g. tcp:4560)"
        ) from None
    if not 0 <= port <= 65535:
        raise ValueError(f"bad HIL endpoint {spec!r}: port must be 1..65535")
    return Endpoint(kind, host, port)


@dataclass
class CodecCounters:
    """What the parser saw: good messages, bytes of junk/CRC-failed frames, unknown message ids."""

    messages: int = 0
    bad_bytes: int = 0
    bad_frames: int = 0
    unknown_messages: int = 0


@dataclass
class MavCodec:
    """Encode messages to MAVLink 2 bytes and parse a byte stream, counting everything that is not a message.

    One codec per connection direction pair: its sequence numbers and parser state belong to one stream.
    Call ``reset_parser()`` when a new client connects so a half frame of the old one is not glued on.
    """

    src_system: int = 1
    src_component: int = 1
    counters: CodecCounters = field(default_factory=CodecCounters)

    def __post_init__(self) -> None:
        self._tx = mavlink2.MAVLink(None, self.src_system, self.src_component)
        self._fast = FastEncoder(self._tx)
        self.reset_parser()

    def reset_parser(self) -> None:
        self._rx = mavlink2.MAVLink(None, 255, 0)
        self._rx.robust_parsing = True

    def encode(self, msg: mavlink2.MAVLink_message) -> bytes:
        """Pack one message as a MAVLink 2 frame (advances this codec's sequence number)."""
        return bytes(msg.pack(self._tx))

    def encode_args(self, cls: type, args: tuple | list) -> bytes:
        """``encode(cls(*args))`` without building the message: the fast path (bridge.mavlink.fast_codec) for
        the
        HIL link's types, byte-identical; pymavlink for any other type."""
        if FastEncoder.supports(cls):
            return self._fast.encode(cls, args)
        return self.encode(cls(*args))

    def decode_lite(self, data: bytes, skip: frozenset[int] = frozenset()) -> tuple[list, dict[int, int]]:
        """``decode`` for a consumer that only reads fields: the whole leading frames of the fast types come
        as bridge.mavlink.fast_codec.LiteMessages (ids in ``skip`` checked and counted, not decoded: returned
        as
        {msgid: count}); the rest goes through ``decode`` (pymavlink messages, junk counted as there)."""
        data = bytes(data)
        if self._rx.buf_len() != 0:  # pymavlink holds a partial frame: the bytes continue it
            return self.decode(data), {}
        fast, skipped, used = split_lite(data, skip)
        self.counters.messages += len(fast) + sum(skipped.values())
        if used < len(data):
            fast.extend(self.decode(data[used:]))
        return fast, skipped

    def decode(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        """Feed bytes; return the complete, CRC-valid messages of known ids. Junk is counted, never raised."""
        out: list[mavlink2.MAVLink_message] = []
        data = bytes(data)
        if self._rx.buf_len() == 0:  # pymavlink holds no partial frame: whole frames first, fast
            fast, used = split_fast(data)
            self.counters.messages += len(fast)
            out.extend(fast)
            data = data[used:]
            if not data:
                return out
        try:
            msgs = self._rx.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some corrupt headers despite robust_parsing
            self.counters.bad_bytes += len(data)
            self.counters.bad_frames += 1
            self.reset_parser()
            return out
        for m in msgs:
            kind = m.get_type()
            if kind == "BAD_DATA":
                self.counters.bad_frames += 1
                self.counters.bad_bytes += len(getattr(m, "data", b"") or b"")
            elif kind.startswith("UNKNOWN"):
                self.counters.unknown_messages += 1
            else:
                self.counters.messages += 1
                out.append(m)
        return out


class TcpServer:
    """A listening TCP socket that serves one client at a time (the autopilot), non-blocking.

    A new client replaces the current one (the old connection is closed): a restarted autopilot gets the
    link at once even when its old connection is half-open or its close has not been read yet.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 4560) -> None:
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listen.bind((host, port))
        except OSError:
            self._listen.close()
            raise
        self._listen.listen(2)
        self._listen.setblocking(False)
        self._client: socket.socket | None = None
        self.peer: tuple[str, int] | None = None
        self.connections = 0  # clients accepted so far
        self.disconnects = 0

    @property
    def address(self) -> tuple[str, int]:
        return self._listen.getsockname()

    @property
    def connected(self) -> bool:
        return self._client is not None

    def _accept(self) -> bool:
        try:
            conn, addr = self._listen.accept()
        except (BlockingIOError, InterruptedError):
            return False
        self._drop()
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client, self.peer = conn, addr
        self.connections += 1
        return True

    def _drop(self) -> None:
        if self._client is not None:
            try:
                self._client.close()
            finally:
                self._client, self.peer = None, None
                self.disconnects += 1

    def poll(self, timeout_s: float = 0.0) -> tuple[bytes, bool]:
        """Wait up to ``timeout_s`` for a connection or data. Returns (bytes received, new client?)."""
        socks = [self._listen] + ([self._client] if self._client else [])
        try:
            readable, _, _ = select.select(socks, [], [], max(0.0, timeout_s))
        except (InterruptedError, ValueError):
            return b"", False
        new = False
        if self._listen in readable:
            new = self._accept()
        chunks: list[bytes] = []
        if self._client is not None and (self._client in readable or new):
            while True:
                try:
                    data = self._client.recv(65536)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self._drop()
                    break
                if not data:
                    self._drop()
                    break
                chunks.append(data)
                if len(data) < 65536:  # the socket had no more: no second recv (syscall) to learn that
                    break
        return b"".join(chunks), new

    def send(self, data: bytes) -> bool:
        """Send to the client (all or nothing within a short bound). False when nobody is connected."""
        if self._client is None:
            return False
        view = memoryview(data)
        while view:
            try:
                n = self._client.send(view)
                view = view[n:]
            except (BlockingIOError, InterruptedError):
                _, w, _ = select.select([], [self._client], [], 0.5)
                if not w:  # client stopped reading: drop it rather than block the loop
                    self._drop()
                    return False
            except OSError:  # EPIPE, ECONNRESET...: the client went away
                self._drop()
                return False
        return True

    def close(self) -> None:
        self._drop()
        self._listen.close()


class UdpServer:
    """A bound UDP socket; the peer is whoever sent the last datagram (the autopilot talks first)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 4560) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, port))
        except OSError:
            self._sock.close()
            raise
        self._sock.setblocking(False)
        self.peer: tuple[str, int] | None = None
        self.connections = 0
        self.disconnects = 0

    @property
    def address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    @property
    def connected(self) -> bool:
        return self.peer is not None

    def poll(self, timeout_s: float = 0.0) -> tuple[bytes, bool]:
        try:
            readable, _, _ = select.select([self._sock], [], [], max(0.0, timeout_s))
        except (InterruptedError, ValueError):
            return b"", False
        chunks: list[bytes] = []
        new = False
        while readable:
            try:
                data, addr = self._sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable from a vanished peer
                if self.peer is not None:
                    self.peer = None
                    self.disconnects += 1
                break
            if addr != self.peer:
                self.peer = addr
                self.connections += 1
                new = True
            chunks.append(data)
        return b"".join(chunks), new

    def send(self, data: bytes) -> bool:
        if self.peer is None:
            return False
        try:
            self._sock.sendto(data, self.peer)
            return True
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            self.peer = None
            self.disconnects += 1
            return False

    def close(self) -> None:
        self._sock.close()


def open_server(endpoint: Endpoint) -> TcpServer | UdpServer:
    """Bind the endpoint (raises OSError, e.g. EADDRINUSE, when the port is taken)."""
    if endpoint.kind == "tcp":
        return TcpServer(endpoint.host, endpoint.port)
    return UdpServer(endpoint.host, endpoint.port)
