"""hil.run.stack.port_in_use: a port that only TIME_WAIT connections of a stopped server hold is free (the
simulator binds with SO_REUSEADDR and gets it), a live listener or a UDP owner is not."""

from __future__ import annotations

import socket
import time

import pytest

from bridge.mavlink.transports.tcp import TcpServer
from hil.run.stack import port_in_use


def _leave_time_wait(port: int) -> None:
    """Serve one client on `port` with the simulator's own server and stop it first (the server side does
    the active close, so its end of the connection stays in TIME_WAIT on `port`)."""
    server = TcpServer("127.0.0.1", port)
    client = socket.create_connection(("127.0.0.1", port), timeout=2.0)
    deadline = time.monotonic() + 5.0
    while not server.connected:
        assert time.monotonic() < deadline, "the server never accepted"
        server.poll(0.05)
    server.close()
    client.recv(1)  # the server's FIN: the client sees the end, then closes (its side goes to CLOSED)
    client.close()


def _plain_bind_fails(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


def test_a_port_held_only_by_time_wait_is_free_and_the_server_binds_it(free_tcp_port):
    _leave_time_wait(free_tcp_port)
    # the situation of a restart right after a stop: a bind without SO_REUSEADDR is refused
    if not _plain_bind_fails(free_tcp_port):
        pytest.skip("this kernel left no TIME_WAIT socket on the port (nothing to prove)")
    assert not port_in_use(free_tcp_port)
    again = TcpServer("127.0.0.1", free_tcp_port)  # what the restarted simulator does
    again.close()


def test_a_live_listener_is_in_use(free_tcp_port):
    server = TcpServer("127.0.0.1", free_tcp_port)
    try:
        assert port_in_use(free_tcp_port)
    finally:
        server.close()
    assert not port_in_use(free_tcp_port)


def test_a_port_bound_without_reuse_is_in_use(free_tcp_port):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", free_tcp_port))
        assert port_in_use(free_tcp_port)


def test_udp_probe_sees_an_owner_that_set_reuseaddr(free_udp_ports):
    port = free_udp_ports(1)[0]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
        assert port_in_use(port, socket.SOCK_DGRAM)
    assert not port_in_use(port, socket.SOCK_DGRAM)
