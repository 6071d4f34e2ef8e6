"""A stack restarted right after a stop: the HIL port still holds the stopped simulator's TIME_WAIT
connection, yet `Stack.start` (hil up's path: port_in_use, then the simulator's bind) must succeed."""

from __future__ import annotations

import socket

import pytest

from hil.run.stack import Stack, StackConfig, port_in_use

pytestmark = [pytest.mark.integration, pytest.mark.can]

TRIES = 4


def _plain_bind_refused(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return True
    return False


def test_restart_right_after_a_stop(tmp_path, free_tcp_port, free_udp_ports, mcast_bus):
    cfg = StackConfig(
        hil_port=free_tcp_port,
        gcs_ports=free_udp_ports(1),
        bus=mcast_bus,
        param_file=str(tmp_path / "params.json"),
        status_every=0.2,
    )
    # a simulator that exits with unread bytes from the autopilot closes with RST and leaves no TIME_WAIT:
    # try a few stops until one leaves it (the first does, nearly always)
    for _ in range(TRIES):
        first = Stack(cfg).start()
        first.sim.wait_for("connected=yes", timeout=30)  # the HIL connection is up: one to leave behind
        first.sim.stop()  # the simulator goes first, as in a crash: its end closes actively
        first.stop()
        if _plain_bind_refused(free_tcp_port):
            break
    else:
        pytest.fail(f"no TIME_WAIT left on the HIL port in {TRIES} stops: nothing is proved")
    assert not port_in_use(free_tcp_port), "a stopped stack's port must count as free"
    second = Stack(cfg)
    try:
        second.start()
        assert second.sim.alive() and second.autopilot.alive()
    finally:
        second.stop()
