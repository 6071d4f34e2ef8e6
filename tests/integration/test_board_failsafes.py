"""Issue 17: a board's streams in the pre-arm checks and the failsafes, on the whole stack.

vehicle_sim plays an ArduSub board over a pty serial cable (115200 baud), the autopilot reads only it
(`--sensors fc:serial:...`, thrusters on an mcast CAN bus), a raw pymavlink GCS arms and listens
(tests.integration.test_failsafes.Gcs). Faults come from the simulator's control port: a sensor that drops
out of the sensor models drops out of the board's stream (vehicle_sim.faces.board.face), so the autopilot
sees a stream stop, as with a dead sensor on a real board.

- a board whose streams are capped at 5 Hz: arming is refused, and the refusal names the stream and the
  rate it arrives at;
- a pressure, nav and IMU dropout while armed: the same failsafe STATUSTEXTs as over the HIL link
  (autopilot.failsafe.monitor), and the recoveries when the streams come back.
"""

from __future__ import annotations

import re
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from hil.commands.fault import send_fault
from hil.run.stack import Stack, StackConfig
from tests.integration.test_failsafes import Gcs
from tests.serial_link import PtySerialLink

pytest.importorskip("serial")
pytestmark = [pytest.mark.integration, pytest.mark.can]


def _stack(tmp_path, link, hil_port, gcs_port, bus, ctl_port=None, board_options=()):
    sim_args = ["--board", "ardusub", "--board-link", link.endpoint("a")]
    for o in board_options:
        sim_args += ["--board-option", o]
    cfg = StackConfig(
        hil_port=hil_port,
        gcs_ports=[],
        bus=bus,
        lockstep=False,
        param_file=str(tmp_path / "params.json"),
        control_port=ctl_port,
        sim_args=sim_args,
        autopilot_args=[
            "--sensors",
            f"fc:{link.endpoint('b')},profile=ardusub",
            "--gcs",
            f"udpin:127.0.0.1:{gcs_port}",
        ],
    )
    return Stack(cfg)


def _arm(gcs: Gcs) -> int:
    return gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)


def test_pre_arm_names_the_slow_stream_and_its_rate(tmp_path, free_tcp_port, free_udp_port, mcast_bus):
    with PtySerialLink(tmp_path, 115200) as link:
        stack = _stack(tmp_path, link, free_tcp_port, free_udp_port, mcast_bus, board_options=["max_rate=5"])
        stack.start()
        try:
            gcs = Gcs(free_udp_port)
            gcs.wait("HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)
            _listen(gcs, 4.0)  # the 2 s rate windows fill
            assert _arm(gcs) != M.MAV_RESULT_ACCEPTED
            text = gcs.wait_text("Arming denied")
        finally:
            stack.stop()
    # the board streams at its 5 Hz cap; the autopilot counts arrivals over a 2 s window (window_s of
    # autopilot/io/board/streams.py), so one arrival more or less at the window's edges (a loaded machine's
    # jitter) reads 5.0 +- 0.5 Hz
    for name, need in (("SCALED_IMU2", 25), ("SCALED_PRESSURE2", 10)):
        m = re.search(rf"board: {name} at ([0-9.]+) Hz \(need >= {need} Hz\)", text)
        assert m is not None, text
        assert abs(float(m.group(1)) - 5.0) <= 0.5, text


def test_streams_that_stop_trigger_the_failsafes(tmp_path, free_tcp_port, free_udp_ports, mcast_bus):
    gcs_port, ctl_port = free_udp_ports(2)
    with PtySerialLink(tmp_path, 115200) as link:
        stack = _stack(tmp_path, link, free_tcp_port, gcs_port, mcast_bus, ctl_port=ctl_port)
        stack.start()
        try:
            gcs = Gcs(gcs_port)
            gcs.wait("HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)
            for _ in range(20):  # until the board's streams are at their rates and the fix is in
                if _arm(gcs) == M.MAV_RESULT_ACCEPTED:
                    break
                _listen(gcs, 0.5)
            else:
                raise AssertionError(f"never armed: {gcs.texts[-3:]}")
            _fault(ctl_port, "pressure", "dropout")
            gcs.wait_text("Failsafe: pressure lost", timeout=10)
            _fault(ctl_port, "pressure", "clear")
            gcs.wait_text("Failsafe cleared: pressure sensor back", timeout=10)
            _fault(ctl_port, "nav", "dropout")
            gcs.wait_text("Failsafe: nav fix lost, depth+heading hold only", timeout=10)
            _fault(ctl_port, "nav", "clear")
            gcs.wait_text("Failsafe cleared: nav fix back", timeout=10)
            _fault(ctl_port, "imu", "dropout")
            gcs.wait_text("Failsafe: IMU lost, surfacing (heave control only)", timeout=10)
        finally:
            stack.stop()


def _listen(gcs: Gcs, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        gcs.pump()


def _fault(port: int, target: str, mode: str) -> None:
    ack = send_fault(port, {"type": "fault", "target": target, "mode": mode})
    assert ack.get("ok"), ack
