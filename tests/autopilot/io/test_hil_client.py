"""HilClient: the autopilot's end of the HIL link, against a plain TCP socket playing the simulator."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

from autopilot.io.hil_client import HilClient, HilLinkError
from bridge.mavlink.codec import MavCodec, mavlink2
from bridge.mavlink.hil_contract import LOCKSTEP


@pytest.fixture
def link():
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    client = HilClient(f"tcp:127.0.0.1:{srv.getsockname()[1]}")
    client.connect(timeout_s=5)
    peer, _ = srv.accept()
    yield client, peer
    client.close()
    peer.close()
    srv.close()


def _sensor(t_us: int):
    return mavlink2.MAVLink_hil_sensor_message(
        t_us, 0, 0, -9.8, 0, 0, 0, 0.2, 0, 0.4, 1013.0, 0, 0, 15, 0x3FF, 0
    )


def _recv(client: HilClient, n: int, timeout: float = 2.0) -> list[tuple[str, int]]:
    """(type, time_usec) of the frames the client decodes, until n came or the timeout."""
    out: list = []
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        out += [(k, t) for f in client.poll() for k, t in zip(f.kinds(), f.time_usec, strict=True)]
        time.sleep(0.005)
    return out


def test_sensor_messages_pass_truth_is_dropped_and_junk_counted(link):
    client, peer = link
    sim = MavCodec(1, 51)
    truth = mavlink2.MAVLink_hil_state_quaternion_message(
        1, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
    )
    peer.sendall(sim.encode(truth) + b"garbage-bytes" + sim.encode(_sensor(4000)))
    # the truth frame is decoded (CRC-checked) and counted; the source has no decoder for it
    assert _recv(client, 2) == [("HIL_STATE_QUATERNION", 1), ("HIL_SENSOR", 4000)]
    assert client.counters.truth_dropped == 1
    assert client.counters.bad_bytes > 0


def test_actuator_answer_echoes_time_and_clamps_bad_values(link):
    client, peer = link
    client.send_actuators(123456, [0.5, math.nan, 7.0, -math.inf], LOCKSTEP)
    peer.settimeout(2)
    got = MavCodec(255, 0).decode(peer.recv(4096))
    assert len(got) == 1 and got[0].get_type() == "HIL_ACTUATOR_CONTROLS"
    m = got[0]
    assert m.time_usec == 123456 and m.flags == LOCKSTEP
    assert list(m.controls[:4]) == [0.5, 0.0, 1.0, 0.0]
    assert all(c == 0.0 for c in m.controls[4:])


def test_commands_of_any_form_frame_the_same_bytes(link):
    """The core's flat float64 array is framed as it is; a list, a float32 array, a 2-D array and a tuple
    are converted first: the same bytes for the same values (NaN, inf, out of range, -0.0, fewer than 16
    slots, none)."""
    client, peer = link
    peer.settimeout(2)
    values = [0.5, math.nan, 7.0, -math.inf, -0.0, -0.25, math.inf, 0.125]
    for n in (8, 3, 0):
        v = values[:n]
        frames = set()
        for form in (np.array(v), v, tuple(v), np.array(v, np.float32), np.array(v).reshape(1, -1)):
            client.send_actuators(4000 + n, form, LOCKSTEP)
            frames.add(peer.recv(4096))
        assert len(frames) == 1
        (m,) = MavCodec(255, 0).decode(frames.pop())
        want = [0.5, 0.0, 1.0, 0.0, -0.0, -0.25, 0.0, 0.125][:n]
        assert m.time_usec == 4000 + n and list(m.controls[:n]) == want and not any(m.controls[n:])


@pytest.mark.parametrize("t_us", [2**53, 2**63, 2**64 - 1])
def test_a_hostile_time_is_echoed_exactly(link, t_us):
    """A time_usec beyond what the compiled encoder takes (a fuzzed HIL_SENSOR's 2**63) is still answered,
    framed by pymavlink: the same bytes, no exception."""
    client, peer = link
    client.send_actuators(t_us, [0.5, 2.0], LOCKSTEP)
    peer.settimeout(2)
    (m,) = MavCodec(255, 0).decode(peer.recv(4096))
    assert m.time_usec == t_us and list(m.controls[:3]) == [0.5, 1.0, 0.0]


def test_peer_close_marks_disconnected(link):
    client, peer = link
    peer.close()
    _recv(client, 1, timeout=0.3)
    assert not client.connected


def test_bad_endpoint_and_unreachable_simulator_are_one_line_errors(free_tcp_port):
    with pytest.raises(HilLinkError) as e:
        HilClient("tcp:localhost")
    assert "\n" not in str(e.value)
    c = HilClient(f"tcp:127.0.0.1:{free_tcp_port}")
    with pytest.raises(HilLinkError) as e:
        c.connect(timeout_s=0.3)
    assert "start vehicle-sim" in str(e.value) and "\n" not in str(e.value)


def test_the_scan_of_a_read_is_warmed_with_the_client():
    """HilClient warms the compiled scan for what a read hands it (a read-only buffer of the received
    bytes): decoding the first read loads no other signature inside the loop."""
    from bridge.mavlink import hil_frames

    c = HilClient("tcp:127.0.0.1:4560")
    n = len(hil_frames.scan_frames.signatures)
    msg = mavlink2.MAVLink_hil_sensor_message(
        4000, 0.0, 0.0, -9.8, 0, 0, 0, 0.2, 0, 0.4, 1013.0, 0, 0, 20.0, 7, 0
    )
    frames = c._parse(MavCodec().encode(msg))
    assert frames.plans and len(hil_frames.scan_frames.signatures) == n
