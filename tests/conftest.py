"""Shared test fixtures.

Integration tests run concurrently with other developers' runs on the same machine, so nothing here uses
fixed ports or fixed CAN bus numbers: every test gets free UDP/TCP ports and its own mcast bus.
"""

from __future__ import annotations

import os
import socket
import sys
from collections.abc import Iterator

import pytest

from bridge.can import socketcan_available
from bridge.can.mcast import claim_bus
from hil.run.process import ManagedProcess


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def free_tcp_port() -> int:
    return _free_port(socket.SOCK_STREAM)


@pytest.fixture
def free_tcp_ports():
    """Callable returning n distinct free TCP ports (free_tcp_port is one value per test)."""

    def make(n: int) -> list[int]:
        ports: set[int] = set()
        while len(ports) < n:
            ports.add(_free_port(socket.SOCK_STREAM))
        return sorted(ports)

    return make


@pytest.fixture
def free_udp_port() -> int:
    return _free_port(socket.SOCK_DGRAM)


@pytest.fixture
def free_udp_ports():
    """Callable returning n distinct free UDP ports."""

    def make(n: int) -> list[int]:
        ports: set[int] = set()
        while len(ports) < n:
            ports.add(_free_port(socket.SOCK_DGRAM))
        return sorted(ports)

    return make


@pytest.fixture
def mcast_bus():
    """A CAN-over-UDP-multicast bus of this test alone, claimed against every other test, bench and run on
    the machine (bridge.can.mcast.claim_bus; bus 0 is left to ArduPilot SITL and users)."""
    with claim_bus() as claim:
        yield claim.spec


@pytest.fixture(params=["mcast", pytest.param("socketcan:vcan0", marks=pytest.mark.vcan)])
def can_spec(request):
    """A CAN bus spec: this test's mcast bus, or socketcan:vcan0 (skipped with the reason where the kernel
    has no vcan0)."""
    if request.param == "mcast":
        return request.getfixturevalue("mcast_bus")
    ok, reason = socketcan_available(request.param.partition(":")[2])
    if not ok:
        pytest.skip(reason)
    return request.param


@pytest.fixture
def spawn() -> Iterator:
    """Start real child processes (own process group); all are stopped at teardown."""
    procs: list[ManagedProcess] = []

    def start(*args: str, env: dict[str, str] | None = None, name: str | None = None) -> ManagedProcess:
        full_env = dict(os.environ)
        full_env["PYTHONUNBUFFERED"] = "1"
        if env:
            full_env.update(env)
        argv = [sys.executable, *args] if args and args[0] == "-m" else list(args)
        p = ManagedProcess(argv, env=full_env, name=name or args[-1])
        procs.append(p)
        return p

    yield start
    for p in reversed(procs):
        p.stop()


@pytest.fixture(scope="module")
def rov():
    from vehicles.model import load_vehicle

    return load_vehicle("bluerov2-heavy")
