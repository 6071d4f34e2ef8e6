"""TCP transports: ``tcp:HOST:PORT`` (a client connecting to HOST:PORT; on the serving side, a listener
there) and ``tcpin:HOST:PORT`` (a listener only). The server serves one client at a time, non-blocking."""

from __future__ import annotations

import select
import socket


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

    def fds(self) -> list[socket.socket]:
        """What to select on for inbound traffic: the listener (a new client) and the client (its bytes)."""
        return [self._listen] if self._client is None else [self._listen, self._client]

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


def connect_tcp(host: str, port: int) -> socket.socket:
    """A TCP connection to host:port with Nagle off (a lockstep answer must not wait for more bytes)."""
    s = socket.create_connection((host, port), timeout=1.0)
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return s


class TcpTransport:
    """``tcp:``: connect as a client, or listen when a server is asked for (the simulator's ``tcp:4560``)."""

    address = "HOST:PORT"
    datagram = False
    connection = True
    serves = connects = True

    def serve(self, endpoint) -> TcpServer:
        return TcpServer(endpoint.host, endpoint.port)

    def connect(self, endpoint) -> socket.socket:
        return connect_tcp(endpoint.host, endpoint.port)


class TcpInTransport(TcpTransport):
    """``tcpin:``: listen on HOST:PORT only (a client of it gives ``tcp:HOST:PORT``)."""

    connects = False

    def connect(self, endpoint) -> socket.socket:
        raise ValueError(f"{endpoint} listens; connect to it with tcp:{endpoint.host}:{endpoint.port}")


TCP = TcpTransport()
TCPIN = TcpInTransport()
