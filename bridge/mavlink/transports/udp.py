"""UDP transports: ``udp:HOST:PORT`` (a client sending to HOST:PORT; on the serving side, bound there),
``udpin:HOST:PORT`` (bound there, answers whoever sent last) and ``udpout:HOST:PORT`` (sends to HOST:PORT)."""

from __future__ import annotations

import select
import socket

# Receive buffer of a MAVLink UDP socket: a GCS streams bursts (OFFBOARD set-points ahead of time, a mission
# upload, a parameter list) that the kernel's default (~208 kB, ~160 datagrams) drops while this process is
# descheduled for tens of ms on a loaded machine; 1 MiB holds ~800 of them. The kernel caps it at
# net.core.rmem_max.
RCVBUF_BYTES = 1 << 20


class UdpServer:
    """A bound UDP socket; the peer is whoever sent the last datagram (the autopilot talks first)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 4560) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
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

    def fds(self) -> list[socket.socket]:
        """What to select on for inbound traffic: the one bound socket."""
        return [self._sock]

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


def connect_udp(host: str, port: int) -> socket.socket:
    """A UDP socket connected to host:port (the server learns our address from our first datagram)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        s.connect((host, port))
    except OSError:
        s.close()
        raise
    return s


class UdpTransport:
    """``udp:``: send to HOST:PORT as a client, or bind there when a server is asked for."""

    address = "HOST:PORT"
    datagram = True
    connection = False
    serves = connects = True

    def serve(self, endpoint) -> UdpServer:
        return UdpServer(endpoint.host, endpoint.port)

    def connect(self, endpoint) -> socket.socket:
        return connect_udp(endpoint.host, endpoint.port)


class UdpInTransport(UdpTransport):
    """``udpin:``: bind HOST:PORT and answer whoever talks (a client of it gives ``udpout:HOST:PORT``)."""

    connects = False

    def connect(self, endpoint) -> socket.socket:
        raise ValueError(f"{endpoint} listens; send to it with udpout:{endpoint.host}:{endpoint.port}")


class UdpOutTransport(UdpTransport):
    """``udpout:``: send to HOST:PORT (a client; a server binds with udp: or udpin:)."""

    serves = False

    def serve(self, endpoint) -> UdpServer:
        raise ValueError(f"{endpoint} sends to a peer; a server binds udpin:{endpoint.host}:{endpoint.port}")


UDP = UdpTransport()
UDPIN = UdpInTransport()
UDPOUT = UdpOutTransport()
