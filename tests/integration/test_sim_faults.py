"""Faults at the simulator's real interfaces: a lockstep vehicle-sim process with a --faults schedule and a
live --control-port, driven by this test as the autopilot side (pymavlink codec on the HIL TCP link, a
DroneCAN node on the mcast bus publishing RawCommand with the CAN_SENT flag). Sim time is the lockstep clock,
so every window below is exact to one IMU step (4 ms) or one CAN poll.

Each fault is checked at the wire while it is on and after it ends: HIL_SENSOR pressure bits/values (dropout,
freeze, bias), IMU bits (dropout), ODOMETRY/HIL_GPS (dropout, live freeze), esc.Status/NodeStatus per node id
(silent, error), no ESC frames at all (bus_off), NAMED_VALUE_INT LEAK (scheduled and via `hil fault`), and the
truth log's fault mask, records and thrust of a dead thruster.
"""

from __future__ import annotations

import re
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field

import numpy as np
import pytest

from bridge.dronecan.port import ESC_STATUS, NODE_STATUS, DroneCanPort, RawCommandPublisher
from bridge.mavlink import hil_contract as ls
from bridge.mavlink.codec import MavCodec, mavlink2
from hil.commands.fault import send_fault
from tests.integration._hil_procs import HIL
from vehicle_sim.faces.px4_hil import BARO_BITS, IMU_BITS
from vehicle_sim.faults.board import TARGET_BITS

pytestmark = [pytest.mark.integration, pytest.mark.can, pytest.mark.reliability]

N = 8  # bluerov2-heavy thrusters, ESC node ids 20..27
SCHEDULE = """
[[events]]
type = "fault"
target = "imu"
mode = "dropout"
at_s = 0.4
duration_s = 0.2

[[events]]
type = "fault"
target = "thruster"
mode = "dead"
index = 0
at_s = 0.5
duration_s = 1.0

[[events]]
type = "fault"
target = "pressure"
mode = "freeze"
at_s = 1.0
duration_s = 1.0

[[events]]
type = "fault"
target = "esc"
mode = "silent"
index = 1
at_s = 1.0
duration_s = 1.5

[[events]]
type = "fault"
target = "esc"
mode = "error"
index = 2
at_s = 1.0
duration_s = 1.0

[[events]]
type = "fault"
target = "leak"
mode = "on"
at_s = 2.0
duration_s = 1.0

[[events]]
type = "fault"
target = "pressure"
mode = "bias"
magnitude = 5000.0
at_s = 2.6
duration_s = 0.4

[[events]]
type = "fault"
target = "nav"
mode = "dropout"
at_s = 3.2
duration_s = 0.4

[[events]]
type = "fault"
target = "can"
mode = "bus_off"
at_s = 4.0
duration_s = 0.6
"""
DURATION_S = 6.0
LIVE_FREEZE_AT_S = 5.0  # nav freeze sent on the control port while the sim waits for this step's answer
CLI_LEAK_AT_S = 5.4  # `hil fault ... leak on` run as a process at this step
COMMANDS = [0.3, 0.3, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0]


@dataclass
class Wire:
    """What the autopilot side saw, stamped with the sim time of the tick it belonged to (s)."""

    sensors: list = field(default_factory=list)  # (t, HIL_SENSOR)
    odometry: list = field(default_factory=list)  # t of each ODOMETRY
    odometry_pos: list = field(default_factory=list)  # (t, x, y, z)
    gps: list = field(default_factory=list)  # t of each HIL_GPS
    leak: list = field(default_factory=list)  # (t, value)
    esc_status: list = field(default_factory=list)  # (t, node id, error_count)
    node_status: list = field(default_factory=list)  # (t, node id, health)
    acks: dict = field(default_factory=dict)


def connect(port: int) -> socket.socket:
    deadline = time.monotonic() + 20
    while True:
        try:
            s = socket.create_connection(("127.0.0.1", port), timeout=5)
            s.settimeout(10.0)
            return s
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def drive(hil_port: int, bus: str, control_port: int) -> Wire:
    """Answer every HIL_SENSOR until the sim stops; one RawCommand (CAN_SENT) every 5th step (50 Hz)."""
    w = Wire()
    sock = connect(hil_port)
    codec = MavCodec(src_system=1, src_component=1)
    can = DroneCanPort(bus, node_id=100, name="org.hilstack.test-autopilot")
    pub = RawCommandPublisher(can)
    now = [0.0]
    can.subscribe(
        ESC_STATUS, lambda tr, _t: w.esc_status.append((now[0], tr.source_node_id, tr.payload.error_count))
    )
    can.subscribe(
        NODE_STATUS, lambda tr, _t: w.node_status.append((now[0], tr.source_node_id, tr.payload.health))
    )
    pending: list = []
    try:
        while True:
            try:
                data = sock.recv(65536)
            except TimeoutError:
                raise AssertionError(f"no data from the simulator after t={now[0]:.3f}") from None
            if not data:
                break  # the simulator ran its --duration and closed
            for m in codec.decode(data):
                kind = m.get_type()
                if kind != "HIL_SENSOR":
                    pending.append(m)
                    continue
                t_us = int(m.time_usec)
                t = now[0] = t_us * 1e-6
                for p in pending:  # the messages sent before this tick's HIL_SENSOR belong to it
                    k = p.get_type()
                    if k == "ODOMETRY":
                        w.odometry.append(t)
                        w.odometry_pos.append((t, p.x, p.y, p.z))
                    elif k == "HIL_GPS":
                        w.gps.append(t)
                    elif k == "NAMED_VALUE_INT" and p.name == "LEAK":
                        w.leak.append((t, p.value))
                pending = []
                w.sensors.append((t, m))
                can.poll(t)
                step = t_us // 4000
                if abs(t - LIVE_FREEZE_AT_S) < 1e-9:
                    w.acks["live"] = send_fault(
                        control_port, {"target": "nav", "mode": "freeze"}, timeout_s=15.0
                    )
                    w.acks["junk"] = _raw_request(control_port, b"{not json")
                if abs(t - CLI_LEAK_AT_S) < 1e-9:
                    r = subprocess.run(
                        [HIL, "fault", "--port", str(control_port), "leak", "on"],
                        capture_output=True, text=True, timeout=60,
                    )  # fmt: skip
                    w.acks["cli"] = (r.returncode, r.stdout.strip())
                    r = subprocess.run(
                        [HIL, "fault", "--port", str(control_port), "esc", "silent", "--index", "99"],
                        capture_output=True, text=True, timeout=60,
                    )  # fmt: skip
                    w.acks["cli_bad"] = (r.returncode, r.stdout.strip())
                flags = ls.make_flags(True, False)
                if step % 5 == 0:
                    pub.publish(COMMANDS)
                    flags = ls.make_flags(True, True)
                vals = [float(x) for x in COMMANDS] + [0.0] * (16 - N)
                sock.send(codec.encode(mavlink2.MAVLink_hil_actuator_controls_message(t_us, vals, 0, flags)))
    finally:
        sock.close()
        can.close()
    return w


def _raw_request(port: int, data: bytes) -> dict:
    import json

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(5.0)
        s.sendto(data, ("127.0.0.1", port))
        return json.loads(s.recvfrom(65535)[0])


def recorder(request):
    """record(category, fault, expected, observed): a row of docs/reliability.md (the `reliability` fixture of
    tests/integration/conftest.py when present; the same user_properties row otherwise)."""
    try:
        rel = request.getfixturevalue("reliability")
        return rel.record
    except pytest.FixtureLookupError:

        def record(category: str, fault: str, expected: str, observed: str) -> None:
            row = {"category": category, "fault": fault, "expected": expected, "observed": observed}
            request.node.user_properties.append(("reliability", {**row, "test": request.node.nodeid}))

        return record


def in_window(t: float, a: float, b: float, margin: float = 0.03) -> bool:
    return a + margin <= t < b - margin


def test_faults_appear_at_the_interfaces_and_end_on_time(
    spawn, free_tcp_port, free_udp_port, mcast_bus, tmp_path, request
):
    record = recorder(request)
    sched = tmp_path / "faults.toml"
    sched.write_text(SCHEDULE)
    log = tmp_path / "truth.npz"
    sim = spawn(
        "-m", "vehicle_sim", "--lockstep", "--hil", f"tcp:{free_tcp_port}", "--bus", mcast_bus,
        "--control-port", str(free_udp_port), "--faults", str(sched), "--truth-log", str(log),
        "--duration", str(DURATION_S), "--status-every", "0.5", name="vehicle-sim",
    )  # fmt: skip
    sim.wait_for("READY", timeout=60)
    assert f"control=udp:127.0.0.1:{free_udp_port}" in sim.output()
    w = drive(free_tcp_port, mcast_bus, free_udp_port)
    sim.wait_for("stopped", timeout=30)
    out = sim.output()
    # a HIL_SENSOR per 4 ms step: the first at one period (4 ms, PX4 refuses 0), last DURATION_S - 4 ms
    assert w.sensors[0][0] == pytest.approx(0.004) and len(w.sensors) == round(DURATION_S / 0.004) - 1

    # IMU dropout [0.4, 0.6): HIL_SENSOR still every step (the clock), without the IMU bits
    for t, m in w.sensors:
        has_imu = m.fields_updated & IMU_BITS == IMU_BITS
        assert has_imu != (0.4 - 1e-9 <= t < 0.6 - 1e-9), t
    n_noimu = sum(1 for t, m in w.sensors if not m.fields_updated & IMU_BITS)
    record(
        "sim fault",
        "imu dropout 0.2 s",
        "HIL_SENSOR without IMU bits in the window only",
        f"{n_noimu} HIL_SENSOR without IMU bits, all in [0.4, 0.6) s",
    )
    # pressure: freeze [1, 2) -> one value repeated; bias [2.6, 3.0) -> +50 hPa; fresh samples at 50 Hz
    baro = [(t, m.abs_pressure) for t, m in w.sensors if m.fields_updated & BARO_BITS]
    frozen = {p for t, p in baro if 1.0 <= t < 2.0 - 1e-9}
    assert len([1 for t, _ in baro if 1.0 <= t < 2.0 - 1e-9]) == 50 and len(frozen) == 1
    assert len({p for t, p in baro if 0.0 <= t < 1.0}) > 3 and len({p for t, p in baro if 2.0 <= t < 2.6}) > 3
    # the steps at the window's edges (3 samples = 60 ms each side, so the vehicle's own motion stays small)
    before = np.median([p for t, p in baro if 2.54 <= t < 2.6 - 1e-9])
    first = np.median([p for t, p in baro if 2.6 - 1e-9 <= t < 2.66])
    last = np.median([p for t, p in baro if 2.94 <= t < 3.0 - 1e-9])
    after = np.median([p for t, p in baro if 3.0 - 1e-9 <= t < 3.06])
    during, after = first - before, after - last
    assert during == pytest.approx(50.0, abs=1.0) and after == pytest.approx(-50.0, abs=1.0)
    record(
        "sim fault",
        "pressure freeze 1 s",
        "one abs_pressure value repeated, then live again",
        f"50 fresh samples, {len(frozen)} distinct value",
    )
    record(
        "sim fault",
        "pressure bias +5000 Pa for 0.4 s",
        "+50 hPa step at the start, -50 hPa at the end",
        f"{during:+.2f} hPa at the start, {after:+.2f} hPa at the end",
    )
    # nav dropout [3.2, 3.6): no ODOMETRY and no HIL_GPS (at the surface); 10 Hz fixes outside
    assert not [t for t in w.odometry + w.gps if 3.2 - 1e-9 <= t < 3.6 - 1e-9]
    assert [round(t, 3) for t in w.odometry if 2.8 <= t < 4.0] == [2.8, 3.0, 3.6, 3.8]  # 5 Hz fix
    record(
        "sim fault", "nav dropout 0.4 s", "no ODOMETRY / HIL_GPS in the window", "none; fixes resume at 3.6 s"
    )
    # live nav freeze from 5.0 (control port, applied at the step the sim was waiting on)
    assert w.acks["live"]["ok"] and w.acks["live"]["t_s"] == pytest.approx(LIVE_FREEZE_AT_S)
    assert "nav:freeze" in w.acks["live"]["active"]
    assert w.acks["junk"]["ok"] is False and "JSON" in w.acks["junk"]["error"]
    pos = [(x, y, z) for t, x, y, z in w.odometry_pos if t >= LIVE_FREEZE_AT_S]
    moving = [(x, y, z) for t, x, y, z in w.odometry_pos if 4.0 <= t < LIVE_FREEZE_AT_S]
    assert len(pos) == 5 and len(set(pos)) == 1 and len(set(moving)) == len(moving)
    record(
        "sim fault",
        "nav freeze (live, control port)",
        "ack ok; ODOMETRY position repeated",
        f"ack t_s={w.acks['live']['t_s']}, {len(pos)} identical fixes; junk datagram -> ok=false",
    )

    # ESC 1 silent [1.0, 2.5): no esc.Status and no NodeStatus from node 21; it is back afterwards
    st21 = [t for t, nid, _ in w.esc_status if nid == 21]
    assert not [t for t in st21 if in_window(t, 1.0, 2.5)]
    assert [t for t in st21 if in_window(t, 0.0, 1.0)] and [t for t in st21 if in_window(t, 2.5, 4.0)]
    ns21 = [t for t, nid, _ in w.node_status if nid == 21]
    assert not [t for t in ns21 if in_window(t, 1.0, 2.5)] and [t for t in ns21 if in_window(t, 2.5, 4.0)]
    assert [t for t, nid, _ in w.node_status if nid == 20 and in_window(t, 1.0, 2.5)]  # the others talk
    record(
        "sim fault",
        "esc silent (node 21) 1.5 s",
        "no esc.Status / NodeStatus from node 21, then back",
        f"0 frames from node 21 in the window, {len(st21)} esc.Status in the run",
    )
    # ESC 2 error [1.0, 2.0): error_count rises, NodeStatus health ERROR (2) only then
    ec = [(t, e) for t, nid, e in w.esc_status if nid == 22]
    assert max(e for t, e in ec if t < 1.0) == 0
    n_err = max(e for t, e in ec)
    assert 18 <= n_err <= 22 and all(e == n_err for t, e in ec if t >= 2.05)  # 20 Hz for 1 s, then frozen
    assert [h for t, nid, h in w.node_status if nid == 22 and in_window(t, 1.0, 2.0)] == [2]
    assert {h for t, nid, h in w.node_status if nid == 22 and t >= 2.05} == {
        1
    }  # WARNING: errors were counted
    # CAN bus_off [4.0, 4.6): not one frame from any ESC; thrusters stop after the ESC timeout
    assert not [t for t, nid, _ in w.esc_status + w.node_status if in_window(t, 4.0, 4.6, 0.01)]
    assert len({nid for t, nid, _ in w.esc_status if in_window(t, 4.6, 5.0)}) == N
    record(
        "sim fault",
        "CAN bus_off 0.6 s",
        "no ESC frames in the window, all 8 ESCs back after",
        "0 frames in [4.0, 4.6) s, 8 ESCs reporting after",
    )
    # leak [2.0, 3.0) and from the CLI at 5.4 (applied while the sim waited: on the wire from the next tick):
    # NAMED_VALUE_INT LEAK at once on every change and at least once per sim second
    changes = [(round(t, 3), v) for (t, v), (_, v0) in zip(w.leak[1:], w.leak) if v != v0]
    assert changes == [(2.0, 1), (3.0, 0), (round(CLI_LEAK_AT_S + 0.004, 3), 1)]
    # the probe's state comes with the second HIL_SENSOR (8 ms)
    assert w.leak[0] == (pytest.approx(0.008), 0) and np.all(np.diff([t for t, _ in w.leak]) <= 1.0 + 1e-9)
    code, text = w.acks["cli"]
    assert code == 0 and '"ok": true' in text and "leak:on" in text
    code, text = w.acks["cli_bad"]
    assert code == 1 and '"ok": false' in text and "index 99 out of range" in text
    record(
        "sim fault",
        "leak on (scheduled, and `hil fault leak on`)",
        "NAMED_VALUE_INT LEAK=1 at once, 1 Hz",
        f"changes at {[t for t, _ in changes]} s; bad index via CLI -> exit 1, ok=false",
    )

    # the sim's own record: lines, status line, truth log mask and records, dead thruster's force
    assert "fault start esc1:silent t=1.000s" in out and "fault end esc1:silent t=2.500s" in out
    assert re.search(r"status t=1\.500s .*faults=esc1:silent,esc2:error,pressure:freeze,thruster0:dead", out)
    with np.load(log) as z:
        t, mask, forces = z["t"], z["faults"], z["thruster_forces"]
        recs = list(zip(z["fault_t"], z["fault_label"], z["fault_what"]))
    assert (1.0, "pressure:freeze", "start") in recs and (2.0, "pressure:freeze", "end") in recs
    on = (mask & TARGET_BITS["can"]) != 0
    assert t[on].min() == pytest.approx(4.0) and t[on].max() == pytest.approx(4.6 - 0.004)
    dead = (t > 1.0) & (t < 1.5)
    assert np.all(np.abs(forces[dead, 0]) < 0.5) and np.all(forces[dead, 2] > 5.0)
    assert np.all(forces[(t > 2.0) & (t < 2.5), 0] > 5.0)  # thruster 0 back after the fault
    assert np.all(np.abs(forces[(t > 1.3) & (t < 2.4), 1]) < 0.5)  # ESC 1 silent: its thruster stops too
    assert np.all(np.abs(forces[(t > 4.55) & (t < 4.6), :3]) < 2.0)  # bus off: ESC timeout 0.5 s, lag
    record(
        "sim fault",
        "thruster 0 dead 1 s",
        "zero thrust on thruster 0 only, back after",
        f"|F0| <= {np.abs(forces[dead, 0]).max():.2f} N vs F2 >= {forces[dead, 2].min():.1f} N",
    )


EV = '[[events]]\ntype = "fault"\nat_s = 1\n'


@pytest.mark.parametrize(
    ("toml", "expect"),
    [
        (EV + 'target = "esc"\nmode = "silent"\nindex = 8\n', "index 8 out of range"),
        ('[[events]]\ntype = "current"\nvelocity_ned = [1, 0, 0]\ntrigger = { at_time_s = 1 }\n', "fault"),
        ("[[events]\n", "not valid TOML"),
    ],
)
def test_bad_fault_files_are_one_line_errors(tmp_path, toml, expect):
    bad = tmp_path / "bad.toml"
    bad.write_text(toml)
    r = subprocess.run(
        [sys.executable, "-m", "vehicle_sim", "--bus", "none", "--hil", "tcp:0", "--faults", str(bad)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2 and expect in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_busy_control_port_is_a_one_line_error(free_udp_port):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", free_udp_port))
        r = subprocess.run(
            [sys.executable, "-m", "vehicle_sim", "--bus", "none", "--hil", "tcp:0", "--control-port",
             str(free_udp_port)],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    assert r.returncode == 2 and "--control-port: cannot bind" in r.stderr, r.stderr
