"""The vehicle-sim command: bad arguments, clean shutdown, and the CAN actuator path (mcast bus)."""

from __future__ import annotations

import re
import signal
import socket
import time

import numpy as np
import pytest

from bridge.mavlink import hil_contract as ls
from tests.integration.test_hil_link import Client, lockstep_client, start_sim
from vehicle_sim.records.truth_log import load_truth_log

pytestmark = pytest.mark.integration


def run_to_exit(spawn, *args: str, timeout: float = 30.0):
    p = spawn("-m", "vehicle_sim", *args, name="vehicle-sim")
    rc = p.proc.wait(timeout)
    time.sleep(0.1)  # let the reader thread drain
    return rc, p.output()


def assert_one_line_error(rc: int, out: str, *words: str) -> None:
    assert rc != 0
    assert "Traceback" not in out, out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1, out
    assert lines[0].startswith("vehicle-sim: error:")
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_unknown_vehicle(spawn, free_tcp_port):
    rc, out = run_to_exit(spawn, "--vehicle", "no-such-rov", "--bus", "none", "--hil", f"tcp:{free_tcp_port}")
    assert_one_line_error(rc, out, "no-such-rov", "bluerov2-heavy")


def test_port_in_use(spawn, free_tcp_port):
    with socket.socket() as s:
        s.bind(("127.0.0.1", free_tcp_port))
        s.listen(1)
        rc, out = run_to_exit(spawn, "--bus", "none", "--hil", f"tcp:{free_tcp_port}")
    assert_one_line_error(rc, out, "in use", "--hil tcp:")


@pytest.mark.parametrize(
    "args,words",
    [
        (["--bus", "can0"], ["--bus", "mcast:N"]),
        (["--bus", "mcast:999"], ["--bus"]),
        (["--hil", "serial:/dev/ttyS0"], ["--hil", "serial:DEVICE:BAUD"]),
        (["--hil", "serial:/nonexistent/ttyACM0:921600"], ["--hil", "cannot open serial device", "ttyACM*"]),
        (["--hil-profile", "tiny"], ["--hil-profile"]),
        (["--hil", "tcp:abc"], ["--hil", "tcp:4560"]),
        (["--imu-rate", "-5"], ["--imu-rate"]),
        (["--truth-log", "/nonexistent-dir/x.npz"], ["--truth-log"]),
        (["--truth-log", "x.txt"], [".npz or .csv"]),
        (["--actuators", "can"], ["CAN bus"]),
        (["--no-such-option"], ["--no-such-option"]),
        (["--speed-factor", "2"], ["--speed-factor", "--lockstep"]),
        (["--lockstep", "--speed-factor", "0"], ["--speed-factor", "> 0"]),
    ],
)
def test_bad_arguments_one_line_with_fix(spawn, free_tcp_port, args, words):
    base = ["--hil", f"tcp:{free_tcp_port}"]
    if "--bus" not in args:
        base += ["--bus", "none"]
    rc, out = run_to_exit(spawn, *base, *args)
    assert_one_line_error(rc, out, *words)


def test_sigterm_exits_cleanly_and_flushes_the_truth_log(spawn, free_tcp_port, tmp_path):
    log = tmp_path / "truth.csv"
    p = spawn(
        "-m",
        "vehicle_sim",
        "--bus",
        "none",
        "--hil",
        f"tcp:{free_tcp_port}",
        "--truth-log",
        str(log),
        name="vehicle-sim",
    )
    ready = p.wait_for("READY", timeout=30)
    assert f"tcp:127.0.0.1:{free_tcp_port}" in ready
    p.wait_for("status t=", timeout=10)
    p.signal(signal.SIGTERM)
    assert p.proc.wait(10) == 0, p.output()
    time.sleep(0.1)
    assert "Traceback" not in p.output()
    data = load_truth_log(log)
    assert data["t"].shape[0] > 100 and data["thruster_forces"].shape[1] == 8
    assert np.all(np.diff(data["t"]) > 0) and np.all(np.isfinite(data["eta"]))
    # the port is free again
    with socket.socket() as s:
        s.bind(("127.0.0.1", free_tcp_port))


def test_sigint_exits_cleanly(spawn, free_tcp_port):
    p = spawn("-m", "vehicle_sim", "--bus", "none", "--hil", f"tcp:{free_tcp_port}", name="vehicle-sim")
    p.wait_for("READY", timeout=30)
    p.signal(signal.SIGINT)
    assert p.proc.wait(10) == 0, p.output()


@pytest.mark.can
def test_lockstep_over_can_with_can_sent_flag(spawn, free_tcp_port, mcast_bus, tmp_path):
    """The autopilot side publishes one RawCommand per step, then answers with LOCKSTEP|CAN_SENT."""
    from bridge.dronecan.port import EscStatusListener, RawCommandPublisher

    log = tmp_path / "truth.npz"
    p = spawn(
        "-m",
        "vehicle_sim",
        "--bus",
        mcast_bus,
        "--hil",
        f"tcp:{free_tcp_port}",
        "--lockstep",
        "--actuators",
        "can",
        "--duration",
        "1.0",
        "--status-every",
        "0.5",
        "--truth-log",
        str(log),
        name="vehicle-sim",
    )
    p.wait_for("READY", timeout=30)
    from vehicles.model import load_vehicle

    for t in load_vehicle("bluerov2-heavy").thrusters:  # every ESC node id is announced
        assert f"esc{t.esc_index}/node{t.node_id}" in p.output()
    assert mcast_bus in p.output()
    pub = RawCommandPublisher(mcast_bus, node_id=100)
    listener = EscStatusListener(pub.port)
    cli = Client(free_tcp_port)
    steps = 0
    try:
        while steps < 249:  # 250 ticks, the first not sent
            msgs = cli.recv(5.0)
            assert msgs, f"stalled after {steps} steps:\n{p.output()[-2000:]}"
            for m in msgs:
                if m.get_type() != "HIL_SENSOR":
                    continue
                pub.publish([0, 0, 0, 0, 0.7, 0.7, 0.7, 0.7])
                listener.poll(time.monotonic())
                cli.controls([0.0] * 8, t=m.time_usec, flags=ls.make_flags(True, True))
                steps += 1
        assert p.proc.wait(15) == 0, p.output()
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            listener.poll(time.monotonic())
            time.sleep(0.01)
    finally:
        cli.close()
        pub.close()
    time.sleep(0.1)
    out = p.output()
    status = [ln for ln in out.splitlines() if ln.startswith("status")][-1]
    assert int(re.search(r"can_wait_misses=(\d+)", status).group(1)) == 0, status
    assert int(re.search(r"can_raw_commands=(\d+)", status).group(1)) >= 249
    z = load_truth_log(log)["eta"][:, 2]
    assert z[-1] - z[0] > 0.05  # HIL controls were zero: the dive came over CAN
    st = listener.get(4)
    assert st is not None and st.rpm > 0 and st.current > 0 and 14.0 < st.voltage <= 16.0


def test_lockstep_speed_factor_holds_the_run_to_x_real_time(spawn, free_tcp_port):
    """--speed-factor 2: 2 sim s take at least 1 wall s however fast the answers come (a lower bound only: the
    machine's speed can make it longer, never shorter)."""
    p = start_sim(spawn, free_tcp_port, "--lockstep", "--speed-factor", "2", "--duration", "2.0")
    t0 = time.monotonic()
    # every step of the 2 sim s (the first tick not sent), answered at once
    steps = len(lockstep_client(free_tcp_port, 499))
    wall = time.monotonic() - t0
    assert p.proc.wait(15) == 0, p.output()
    assert steps >= 499  # 2 s at 250 Hz (plus re-sends)
    assert wall >= 2.0 / 2.0 - 0.02, f"2 sim s in {wall:.3f} wall s: faster than --speed-factor 2"
