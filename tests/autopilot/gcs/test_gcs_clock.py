"""The GCS face's clock (GcsConfig.clock): streams per simulated second, the wall-clock heartbeat keepalive
and the GCS-loss age, driven with explicit clocks over a real UDP socket pair (no sleeps)."""

from __future__ import annotations

import socket

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.gcs.server import HEARTBEAT_KEEPALIVE_S, GcsConfig, GcsServer
from autopilot.gcs.telemetry import DEFAULT_RATES_HZ
from autopilot.gcs.view import VehicleView

RATES = {"HEARTBEAT": 1.0, "ATTITUDE": 20.0}


@pytest.fixture
def gcs():
    """(make_server(clock), drain() -> {type: count}, send_heartbeat())."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.2)
    servers: list[GcsServer] = []
    peer: list = []
    parser = M.MAVLink(None)
    enc = M.MAVLink(None, srcSystem=255, srcComponent=190)

    def make(clock: str) -> GcsServer:
        srv = GcsServer(GcsConfig(endpoints=[f"udpout:127.0.0.1:{rx.getsockname()[1]}"], rates_hz=RATES,
                                  clock=clock))  # fmt: skip
        servers.append(srv)
        return srv

    def drain() -> dict[str, int]:
        counts: dict[str, int] = {}
        rx.setblocking(False)
        try:
            while True:
                data, addr = rx.recvfrom(65536)
                peer[:] = [addr]
                for m in parser.parse_buffer(data) or []:
                    counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
        except BlockingIOError:
            pass
        return counts

    def heartbeat() -> None:
        hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        rx.sendto(hb.pack(enc), peer[0])

    yield make, drain, heartbeat
    for s in servers:
        s.close()
    rx.close()


def _run(srv, wall0, sim0, wall_s, speed, dt_wall=0.004):
    """Poll every dt_wall wall s for wall_s, the sim clock running `speed` times faster; returns the end."""
    n = round(wall_s / dt_wall)
    view = VehicleView()
    for k in range(1, n + 1):
        srv.poll(wall0 + k * dt_wall, view, sim0 + k * dt_wall * speed)
    return wall0 + n * dt_wall, sim0 + n * dt_wall * speed


def test_sim_clock_streams_per_simulated_second(gcs):
    make, drain, _ = gcs
    srv = make("sim")
    _run(srv, 100.0, 0.0, 1.0, speed=10.0)  # 1 wall s = 10 sim s
    c = drain()
    assert 10 <= c["HEARTBEAT"] <= 11, c  # 1 per sim s
    assert 195 <= c["ATTITUDE"] <= 201, c  # 20 per sim s (200 per wall s: under the 250 polls per wall s)


def test_wall_clock_streams_per_wall_second(gcs):
    make, drain, _ = gcs
    srv = make("wall")
    _run(srv, 100.0, 0.0, 1.0, speed=10.0)
    c = drain()
    assert 1 <= c["HEARTBEAT"] <= 2 and 19 <= c["ATTITUDE"] <= 21, c


def test_paused_simulator_keeps_a_wall_clock_heartbeat_and_no_streams(gcs):
    make, drain, _ = gcs
    srv = make("sim")
    wall, sim = _run(srv, 100.0, 0.0, 0.5, speed=10.0)
    drain()
    _run(srv, wall, sim, 5.0, speed=0.0)  # the simulator stops: sim time stands still for 5 wall s
    c = drain()
    # one HEARTBEAT per HEARTBEAT_KEEPALIVE_S wall s keeps MAVSDK's ~3 s link timeout away; no stream is due
    n = round(5.0 / HEARTBEAT_KEEPALIVE_S)
    assert n - 1 <= c.get("HEARTBEAT", 0) <= n, c
    assert c.get("ATTITUDE", 0) == 0, c


def test_gcs_loss_age_needs_the_timeout_on_both_clocks(gcs):
    make, drain, heartbeat = gcs
    srv = make("sim")
    _run(srv, 100.0, 0.0, 0.1, speed=20.0)
    drain()  # learns the server's address
    heartbeat()
    wall, sim = _run(srv, 100.1, 2.0, 0.1, speed=20.0)
    assert srv.gcs_heartbeat_t is not None and srv.gcs_heartbeat_sim_t is not None
    hb_wall, hb_sim = srv.gcs_heartbeat_t, srv.gcs_heartbeat_sim_t
    # 20x: 1 wall s later the heartbeat is 20 sim s old but 1 wall s old: the age is 1 s (not lost at 5 s)
    assert wall + 1.0 - srv.gcs_heartbeat_ref(wall + 1.0, sim + 20.0) == pytest.approx(wall + 1.0 - hb_wall)
    # a paused simulator: 30 wall s, 0 sim s later the age is what passed in sim time (not lost)
    age = wall + 30.0 - srv.gcs_heartbeat_ref(wall + 30.0, sim)
    assert age == pytest.approx(sim - hb_sim)
    # both passed: the smaller of the two ages
    assert wall + 8.0 - srv.gcs_heartbeat_ref(wall + 8.0, hb_sim + 6.0) == pytest.approx(6.0)
    # the wall clock: exactly the time of the heartbeat, whatever the sim time
    w = make("wall")
    w.gcs_heartbeat_t, w.gcs_heartbeat_sim_t = 5.0, 3.0
    assert w.gcs_heartbeat_ref(100.0, 50.0) == 5.0


def test_bad_clock_is_refused():
    with pytest.raises(ValueError, match="GCS clock"):
        GcsServer(GcsConfig(endpoints=[], clock="gps"))


def test_a_sim_time_face_asks_to_be_polled_when_a_stream_is_due_on_sim_time(gcs):
    """A sim-time face asks for a poll when a stream is due on sim time (so each gets its rate per sim s)
    and not between (receiving goes on at the loop's wall period); the wall clock face never asks."""
    make, _, _ = gcs
    srv, w = make("sim"), make("wall")
    assert srv.sim_poll_due(0.0)  # never polled
    srv.poll(100.0, VehicleView(), 10.0)
    nxt = min(t for mid, t in srv.scheduler.next_due.items() if srv.scheduler.interval[mid] > 0)
    assert nxt == pytest.approx(10.0 + 1.0 / max(DEFAULT_RATES_HZ.values()))  # ATTITUDE's 20 Hz
    assert not srv.sim_poll_due(10.004) and not srv.sim_poll_due(nxt - 1e-6) and srv.sim_poll_due(nxt)
    srv.poll(100.001, VehicleView(), nxt)
    assert not srv.sim_poll_due(nxt + 0.004)
    w.poll(100.0, VehicleView(), 10.0)
    assert not w.sim_poll_due(99.0)  # the wall clock face: the loop's wall period only
