"""`python -m vehicle_sim.json_physics` against a test client that speaks ArduPilot SITL's JSON servo packet.

The client plays SITL: it sends servo packets (magic 18458, 16 channels, frame_rate 400) to the simulator's
UDP port and reads the newline-framed JSON state back (lockstep: one reply per packet).
"""

from __future__ import annotations

import re
import signal
import socket
import struct

import pytest

from vehicle_sim.faces.ardupilot_json import JsonState, decode_state, encode_servo

pytestmark = pytest.mark.integration

STARTUP_S = 60.0  # the numba kernel may compile on a cold cache
RATE = 400
NEUTRAL = [1500] * 16
DIVE = [1500] * 4 + [1600] * 4 + [1500] * 8  # ArduSub motors 5-8 are the vertical thrusters


class SitlClient:
    def __init__(self, port: int) -> None:
        self.addr = ("127.0.0.1", port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(5.0)

    def send(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def frame(self, count: int, pwm=NEUTRAL, rate: int = RATE) -> bytes:
        self.send(encode_servo(rate, count, pwm))
        return self.sock.recv(65536)

    def run(self, first: int, n: int, pwm=NEUTRAL) -> JsonState:
        reply = b""
        for k in range(first, first + n):
            reply = self.frame(k, pwm)
        return decode_state(reply)

    def nothing_back(self, wait_s: float = 0.3) -> bool:
        self.sock.settimeout(wait_s)
        try:
            self.sock.recv(65536)
            return False
        except TimeoutError:
            return True
        finally:
            self.sock.settimeout(5.0)

    def close(self) -> None:
        self.sock.close()


def _start(spawn, port: int, *extra: str):
    p = spawn(
        "-m", "vehicle_sim.json_physics", "--port", str(port), "--status-every", "0", *extra, name="json-sim"
    )
    p.wait_for("json-sim: READY", timeout=STARTUP_S)
    return p


def _final_counters(p) -> dict[str, int]:
    p.signal(signal.SIGTERM)
    p.wait_for("json-sim: stopped", timeout=10.0)
    out = p.output()
    late = [ln for ln in out.splitlines() if "kernels taken on after READY" in ln]
    assert not late, late  # every kernel the frames call was warm at READY (common.kernel_census)
    line = [ln for ln in out.splitlines() if ln.startswith("json-sim: t=")][-1]
    return {k: int(v) for k, v in re.findall(r"(\w+)=(\d+)(?:\s|$)", line)}


def test_lockstep_resend_restart_bad_packets_and_dive(spawn, free_udp_port):
    p = _start(spawn, free_udp_port)
    c = SitlClient(free_udp_port)
    try:
        # lockstep: each new frame_count is one 1/400 s step
        s1 = decode_state(c.frame(1))
        s2 = decode_state(c.frame(2))
        assert s1.timestamp == pytest.approx(1 / RATE, abs=1e-9)
        assert s2.timestamp == pytest.approx(2 / RATE, abs=1e-9)
        # resend: the same state again, without stepping
        again = c.frame(2, DIVE)
        assert decode_state(again).timestamp == s2.timestamp
        # bad packets: no answer, no step, counted
        c.send(b"\x1a\x48\x90")  # short
        c.send(struct.pack("<HHI", 4242, RATE, 3) + bytes(32))  # wrong magic
        c.send(encode_servo(RATE, 3, [65535] * 16))  # absurd pwm
        c.send(encode_servo(RATE, 3, [1500] * 16)[:-4])  # truncated
        assert c.nothing_back()
        neutral = c.run(3, 398)  # to t = 1 s
        assert neutral.timestamp == pytest.approx(1.0, abs=1e-9)
        # SITL restart: frame_count back to 0 -> the vehicle starts again from home
        first = decode_state(c.frame(0, DIVE))
        assert first.timestamp == pytest.approx(1 / RATE, abs=1e-9)
        assert abs(first.position[2]) < 1e-3
        dive = c.run(1, 399, DIVE)
        assert dive.timestamp == pytest.approx(1.0, abs=1e-9)
        # the vertical thrusters at 1600 us push the vehicle down (NED z grows) much faster than its weight
        assert dive.position[2] > neutral.position[2] + 0.05
        assert dive.velocity[2] > 0.05
        assert abs(dive.position[0]) < 0.01 and abs(dive.position[1]) < 0.01
        assert abs(dive.quaternion[0]) > 0.999  # level
    finally:
        c.close()
    counters = _final_counters(p)
    assert counters["bad_short"] == 1 and counters["bad_magic"] == 1
    assert counters["bad_pwm"] == 1 and counters["bad_length"] == 1
    assert counters["restarts"] == 1 and counters["repeats"] == 1
    assert counters["frames"] == 2 + 398 + 1 + 399


@pytest.mark.can
def test_can_commands_drive_the_vertical_thrusters(spawn, free_udp_port, mcast_bus):
    """Motors 5-8 on CAN (esc indices 4-7). The client plays ArduSub with CAN ESCs: one esc.RawCommand per
    frame (0.25 on the verticals) while the servo pwm stays at 1500; the vehicle dives and the ESC nodes
    report rpm for the verticals only."""
    from bridge.dronecan.port import DroneCanPort, EscStatusListener, RawCommandPublisher

    p = _start(spawn, free_udp_port, "--bus", mcast_bus, "--can-motors", "5-8")
    port = DroneCanPort(mcast_bus, node_id=10, name="test.ardusub")
    pub = RawCommandPublisher(port)
    status = EscStatusListener(port)
    c = SitlClient(free_udp_port)
    try:
        s = None
        for k in range(1, 401):  # 1 s of sim time
            pub.publish([0, 0, 0, 0, 0.25, 0.25, 0.25, 0.25])
            port.poll(k / RATE)
            s = decode_state(c.frame(k))
        assert s.position[2] > 0.05 and s.velocity[2] > 0.05  # pwm alone (1500) would only sink ~1.5 cm
        for k in range(50):  # collect the Status the nodes publish
            port.poll(1.0 + k * 0.01)
            c.frame(401 + k)
        got = {i: status.get(i) for i in range(8)}
        assert all(got[i] is not None and got[i].rpm > 0 for i in (4, 5, 6, 7)), got
        assert all(got[i] is None for i in (0, 1, 2, 3))  # not on CAN: no ESC node of ours
    finally:
        c.close()
        port.close()
    p.signal(signal.SIGTERM)
    p.wait_for("json-sim: stopped", timeout=10.0)
