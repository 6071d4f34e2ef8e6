"""The shared read loop of the autopilot's MAVLink links (autopilot.io.reads), on real sockets."""

from __future__ import annotations

import select
import socket

from autopilot.io.reads import RECV_SIZE, read_waiting


def _pair(kind: int) -> tuple[socket.socket, socket.socket]:
    a, b = socket.socketpair(socket.AF_UNIX, kind)
    a.setblocking(False)
    return a, b


def test_a_stream_is_read_until_a_short_read_and_stays_up() -> None:
    a, b = _pair(socket.SOCK_STREAM)
    with a, b:
        b.sendall(b"x" * (RECV_SIZE + 10))
        reads, up = read_waiting(a, datagram=False)
        assert up and b"".join(reads) == b"x" * (RECV_SIZE + 10) and len(reads) == 2
        assert read_waiting(a, datagram=False) == ([], True)  # nothing waiting: up, no reads


def test_a_stream_closed_by_its_peer_is_down_after_what_came_before() -> None:
    a, b = _pair(socket.SOCK_STREAM)
    with a:
        b.sendall(b"last words")
        b.close()
        reads, up = read_waiting(a, datagram=False)
        if reads:  # the data and the end may come in one call or two
            assert reads == [b"last words"]
            reads, up = read_waiting(a, datagram=False)
        assert (reads, up) == ([], False)


def test_datagrams_are_read_one_per_recv_until_it_would_block() -> None:
    a, b = _pair(socket.SOCK_DGRAM)
    with a, b:
        for d in (b"one", b"two", b"three"):
            b.send(d)
        assert read_waiting(a, datagram=True) == ([b"one", b"two", b"three"], True)


def _refused_udp() -> socket.socket:
    """A connected UDP socket with an ECONNREFUSED pending (its peer port closed: ICMP port unreachable)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # nobody listens there now
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.connect(("127.0.0.1", port))
    s.setblocking(False)
    s.send(b"hello")
    assert select.select([s], [], [], 5.0)[0]  # the pending error makes it readable
    return s


def test_udp_refused_is_not_a_failure_of_a_datagram_link_but_is_of_a_stream() -> None:
    with _refused_udp() as s:
        assert read_waiting(s, datagram=True) == ([], True)
    with _refused_udp() as s:
        assert read_waiting(s, datagram=False) == ([], False)
