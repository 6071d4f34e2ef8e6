"""vehicle-sim behind its HIL link, driven by a pymavlink client over real loopback sockets."""

from __future__ import annotations

import re
import socket
import time

import numpy as np
import pytest

from bridge.mavlink import hil_contract as ls
from bridge.mavlink.codec import MavCodec, mavlink2
from vehicle_sim.records.truth_log import load_truth_log

pytestmark = pytest.mark.integration

N_THRUSTERS = 8  # bluerov2-heavy
G = 9.82  # the vehicle file's g


class Client:
    """Minimal autopilot side of the HIL link: pymavlink codec over a TCP or UDP socket."""

    def __init__(self, port: int, kind: str = "tcp") -> None:
        self.kind, self.port = kind, port
        if kind == "tcp":
            deadline = time.monotonic() + 10
            while True:
                try:
                    self.sock = socket.create_connection(("127.0.0.1", port), timeout=2)
                    break
                except OSError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.05)
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.connect(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.codec = MavCodec(src_system=1, src_component=1)
        self.pending: list = []

    def send(self, msg) -> None:
        self.sock.send(self.codec.encode(msg))

    def send_raw(self, data: bytes) -> None:
        self.sock.send(data)

    def controls(self, c, t: int = 0, flags: int = 0) -> None:
        vals = [float(x) for x in c] + [0.0] * (16 - len(c))
        self.send(mavlink2.MAVLink_hil_actuator_controls_message(t, vals, 0, flags))

    def recv(self, timeout: float = 2.0) -> list:
        """Messages that arrived within ``timeout`` (returns as soon as something came)."""
        if self.pending:
            out, self.pending = self.pending, []
            return out
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(65536)
            except (TimeoutError, BlockingIOError):
                continue
            if not data:
                raise ConnectionError("server closed")
            msgs = self.codec.decode(data)
            if msgs:
                return msgs
        return []

    def collect(self, seconds: float) -> list:
        out: list = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            out += self.recv(0.1)
        return out

    def close(self) -> None:
        self.sock.close()


def start_sim(spawn, port: int, *extra: str, kind: str = "tcp"):
    p = spawn("-m", "vehicle_sim", "--bus", "none", "--hil", f"{kind}:{port}", *extra, name="vehicle-sim")
    p.wait_for("READY", timeout=30)
    return p


def next_status(p, pred, timeout: float = 10.0) -> str:
    """The first status line printed from now on that satisfies ``pred``."""
    seen = len(p.output().splitlines())
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        lines = p.output().splitlines()
        for ln in lines[seen:]:
            if ln.startswith("status") and pred(ln):
                return ln
        seen = len(lines)
        time.sleep(0.1)
    raise AssertionError(f"no matching status line in {timeout} s:\n{p.output()[-2000:]}")


def counter(line: str, name: str) -> int:
    m = re.search(rf"\b{name}=(\d+)", line)
    assert m, (name, line)
    return int(m.group(1))


def test_hil_sensor_rate_values_and_controls_move_the_vehicle(spawn, free_tcp_port):
    p = start_sim(spawn, free_tcp_port, "--imu-rate", "200")
    cli = Client(free_tcp_port)
    cli.collect(0.5)  # settle
    t0 = time.monotonic()
    msgs = cli.collect(3.0)
    wall = time.monotonic() - t0
    sensors = [m for m in msgs if m.get_type() == "HIL_SENSOR"]
    states = [m for m in msgs if m.get_type() == "HIL_STATE_QUATERNION"]
    odo = [m for m in msgs if m.get_type() == "ODOMETRY"]
    assert abs(len(sensors) / wall / 200.0 - 1.0) < 0.05, len(sensors) / wall
    steps = np.diff([m.time_usec for m in sensors])
    assert np.all(steps % 5000 == 0) and np.median(steps) == 5000
    assert states and odo and all(m.frame_id == mavlink2.MAV_FRAME_LOCAL_NED for m in odo)
    # HIL_SENSOR consistent with truth: gravity on z, pressure depth vs truth altitude (mm)
    acc = np.array([[m.xacc, m.yacc, m.zacc] for m in sensors])
    assert abs(acc[:, 2].mean() + G) < 0.1
    truth_acc = np.array([[s.xacc, s.yacc, s.zacc] for s in states]) * G / 1000.0
    assert np.all(np.abs(acc.mean(axis=0) - truth_acc.mean(axis=0)) < 0.1)
    baro = [m for m in sensors if m.fields_updated & mavlink2.HIL_SENSOR_UPDATED_ABS_PRESSURE]
    assert 0.15 < len(baro) / len(sensors) < 0.3  # 50 of 200 Hz
    depth_truth = -states[-1].alt / 1000.0
    p_expect_hpa = (101325.0 + 1000.0 * G * max(depth_truth, 0.0)) / 100.0
    assert abs(baro[-1].abs_pressure - p_expect_hpa) < 1.0  # 1 hPa = 1 cm of water

    # push down with the four vertical thrusters (t5..t8: positive output pushes +z)
    z0 = -states[-1].alt / 1000.0
    end = time.monotonic() + 2.0
    latest = None
    while time.monotonic() < end:
        cli.controls([0, 0, 0, 0, 0.6, 0.6, 0.6, 0.6])
        for m in cli.recv(0.02):
            if m.get_type() == "HIL_STATE_QUATERNION":
                latest = m
    assert latest is not None
    assert -latest.alt / 1000.0 - z0 > 0.1, (z0, latest.alt)
    assert "src=mavlink" in p.output()  # while the controls were flowing
    # once the client stops sending, its controls time out (0.5 s) and the thrusters stop
    line = next_status(p, lambda ln: "src=none" in ln)
    assert "connected=yes" in line and counter(line, "controls_ok") > 10
    cli.close()


def test_bad_input_is_ignored_counted_and_reported(spawn, free_tcp_port):
    p = start_sim(spawn, free_tcp_port)
    cli = Client(free_tcp_port)
    cli.collect(0.3)
    cli.send_raw(bytes(range(1, 200)))  # junk
    good = bytearray(cli.codec.encode(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)))
    good[-2] ^= 0xFF  # CRC broken
    cli.send_raw(bytes(good))
    cli.controls([float("nan")] + [0.0] * 7)
    cli.controls([0.0, float("inf")])
    cli.controls([0.0, 0.0, -float("inf")])
    cli.controls([2.0])
    cli.controls([0.0] * 7 + [-1.5])
    cli.send_raw(bytes([0xFD, 0xFF, 0, 0, 0, 1, 1, 0x60, 0xEA, 0x00]) + bytes(300))  # absurd header
    line = next_status(p, lambda ln: counter(ln, "rejected_controls") >= 5)
    assert counter(line, "rejected_controls") == 5
    assert counter(line, "bad_mavlink_bytes") >= 199
    assert counter(line, "bad_frames") >= 2
    # still alive and sane: truth keeps coming, finite
    states = [m for m in cli.collect(1.0) if m.get_type() == "HIL_STATE_QUATERNION"]
    assert states and p.alive()
    q = np.array(states[-1].attitude_quaternion)
    assert np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 1e-3
    cli.close()


def test_client_can_disconnect_and_reconnect(spawn, free_tcp_port):
    p = start_sim(spawn, free_tcp_port)
    a = Client(free_tcp_port)
    assert any(m.get_type() == "HIL_SENSOR" for m in a.collect(0.5))
    a.close()
    time.sleep(0.3)
    b = Client(free_tcp_port)
    assert any(m.get_type() == "HIL_SENSOR" for m in b.collect(0.5))
    line = next_status(p, lambda ln: counter(ln, "connects") >= 2)
    assert counter(line, "connects") == 2 and "connected=yes" in line
    b.close()


def test_udp_option(spawn, free_udp_port):
    p = start_sim(spawn, free_udp_port, kind="udp")
    cli = Client(free_udp_port, kind="udp")
    msgs: list = []
    for _ in range(20):  # the autopilot speaks first over UDP (and keeps talking)
        cli.controls([0.0] * 8)
        msgs += cli.collect(0.1)
    assert sum(m.get_type() == "HIL_SENSOR" for m in msgs) > 50, p.output()
    cli.close()


def answer_hil_sensors(port: int, steps: int, answer) -> list[int]:
    """Read ``steps`` HIL_SENSORs from the simulator at ``port``, calling answer(cli, time_usec) after each;
    return the time_usec sequence."""
    cli = Client(port)
    times: list[int] = []
    while len(times) < steps:
        msgs = cli.recv(5.0)
        assert msgs, f"no HIL_SENSOR after {len(times)} steps"
        for m in msgs:
            if m.get_type() != "HIL_SENSOR":
                continue
            t = m.time_usec
            times.append(t)
            answer(cli, t)
    cli.close()
    return times


def lockstep_client(port: int, steps: int, can_flag: bool = False) -> list[int]:
    """Answer ``steps`` HIL_SENSORs with deterministic controls; return the time_usec sequence."""

    def answer(cli: Client, t: int) -> None:
        k = t // 4000
        c = [0.3 * np.sin(0.05 * k), 0.0, 0.0, 0.0, 0.5, 0.5, -0.2, -0.2]
        cli.controls(c, t=t, flags=ls.make_flags(True, can_flag))

    return answer_hil_sensors(port, steps, answer)


def test_lockstep_one_step_per_answer_and_waits_without_answer(spawn, free_tcp_port):
    p = start_sim(spawn, free_tcp_port, "--lockstep")
    times = lockstep_client(free_tcp_port, 150)
    assert times[0] == 4000  # the first HIL_SENSOR at one period (the first tick is not sent)
    assert np.all(np.diff(times) == 4000)  # exactly one period per answered HIL_SENSOR
    # no answer: the simulator does not run ahead
    cli = Client(free_tcp_port)
    first = [m.time_usec for m in cli.recv(3.0) if m.get_type() == "HIL_SENSOR"]
    time.sleep(0.5)
    more = [m.time_usec for m in cli.collect(0.3) if m.get_type() == "HIL_SENSOR"]
    assert first and all(t == first[0] for t in more)  # at most a re-send of the same step
    cli.controls([0.0] * 8, t=first[0] - 4000, flags=ls.LOCKSTEP)  # stale answer: no step, counted
    time.sleep(0.2)
    assert not [m for m in cli.collect(0.3) if m.get_type() == "HIL_SENSOR" and m.time_usec != first[0]]
    cli.controls([0.0] * 8, t=first[0], flags=ls.LOCKSTEP)
    nxt = [m.time_usec for m in cli.recv(3.0) if m.get_type() == "HIL_SENSOR"]
    assert nxt and nxt[-1] == first[0] + 4000
    assert p.alive()
    cli.close()


def test_two_lockstep_runs_with_the_same_seed_give_identical_truth(spawn, free_tcp_port, tmp_path):
    logs = []
    for run in range(2):
        port = free_tcp_port if run == 0 else _another_port()
        log = tmp_path / f"truth{run}.npz"
        p = start_sim(spawn, port, "--lockstep", "--seed", "5", "--duration", "0.6", "--truth-log", str(log))
        lockstep_client(port, 149)  # 150 ticks, the first not sent
        assert p.proc.wait(15) == 0, p.output()
        logs.append(load_truth_log(log))
    a, b = logs
    assert a["t"].shape == (150,)
    for k in ("t", "eta", "nu", "thruster_forces"):
        np.testing.assert_array_equal(a[k], b[k])
    assert np.abs(a["eta"][-1, 2] - a["eta"][0, 2]) > 1e-4  # the controls did something
    assert np.all(np.isfinite(a["eta"]))


def _another_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_stock_mavutil_connection_gets_hil_sensor_and_can_steer(spawn, free_tcp_port):
    from pymavlink import mavutil

    start_sim(spawn, free_tcp_port)
    conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{free_tcp_port}", source_system=1, source_component=1)
    try:
        m = conn.recv_match(type="HIL_SENSOR", blocking=True, timeout=5)
        assert m is not None and abs(m.zacc + G) < 0.2
        conn.mav.hil_actuator_controls_send(0, [0.0] * 16, 0, 0)
        assert conn.recv_match(type="HIL_STATE_QUATERNION", blocking=True, timeout=5) is not None
    finally:
        conn.close()
