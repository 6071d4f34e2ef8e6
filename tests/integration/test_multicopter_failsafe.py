"""Multicopter failsafe through the real stack: GCS link loss -> RTL with a STATUSTEXT (issue 6 follow-up).

vehicle_sim quad-x and the autopilot (quad_pid, PX4 personality) in lockstep over TCP, rotors on an mcast:
CAN bus; a pymavlink GCS sends heartbeats, arms and takes off (NAV_TAKEOFF, MIS_TAKEOFF_ALT 2.5 m), then
goes silent: after COM_DL_LOSS_T (2 s here, from the parameter file) the autopilot announces "Failsafe: GCS
link lost, returning to launch" and its HEARTBEAT shows AUTO.RTL; when the heartbeats come back it
announces the recovery and stays in RTL (the operator takes over by changing mode).
"""

from __future__ import annotations

import json
import math
import time

import pytest

from autopilot.gcs.personality import get_personality
from autopilot.types import Mode
from tests.integration.clients import quad_stack

pytestmark = [pytest.mark.integration, pytest.mark.can]


class _Gcs:
    def __init__(self, port: int) -> None:
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, dialect="common"
        )
        self.beating = True
        self.texts: list[str] = []
        self._hb = 0.0

    def pump(self):
        if self.beating and time.monotonic() - self._hb > 0.5:
            self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)
            self._hb = time.monotonic()
        m = self.conn.recv_match(blocking=True, timeout=0.1)
        if m is None or m.get_srcSystem() != 1:
            return None
        if m.get_type() == "STATUSTEXT":
            self.texts.append(m.text)
        return m

    def wait(self, timeout: float, pred):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.pump()
            if m is not None and pred(m):
                return m
        raise AssertionError(f"timed out; STATUSTEXTs so far: {self.texts}")

    def command(self, cmd: int, *params: float) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        ack = self.wait(15.0, lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)
        return int(ack.result)


@pytest.mark.timeout(180)
def test_gcs_link_loss_returns_to_launch_with_a_statustext(tmp_path, free_tcp_port, free_udp_port, mcast_bus):
    (tmp_path / "params.json").write_text(json.dumps({"COM_DL_LOSS_T": 2.0}))
    px4 = get_personality("px4", "multicopter")
    stack = quad_stack(tmp_path, free_tcp_port, free_udp_port, mcast_bus, "quad_pid")
    gcs = _Gcs(free_udp_port)
    try:
        gcs.wait(60.0, lambda m: m.get_type() == "HEARTBEAT")
        deadline = time.monotonic() + 60.0
        while gcs.command(400, 1.0) != 0:  # MAV_CMD_COMPONENT_ARM_DISARM: pre-arm checks need GPS first
            assert time.monotonic() < deadline, f"arming refused: {gcs.texts}"
            time.sleep(0.5)
        assert gcs.command(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == 0  # NAV_TAKEOFF
        gcs.wait(60.0, lambda m: m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == 2)  # IN_AIR
        assert not any("Failsafe" in t for t in gcs.texts), gcs.texts
        gcs.beating = False  # the link is lost
        lost = "Failsafe: GCS link lost, returning to launch"
        gcs.wait(60.0, lambda m: m.get_type() == "STATUSTEXT" and lost in m.text)
        gcs.wait(10.0, lambda m: m.get_type() == "HEARTBEAT" and px4.decode(m.custom_mode) is Mode.RTL)
        gcs.beating = True
        gcs.wait(30.0, lambda m: m.get_type() == "STATUSTEXT" and "Failsafe cleared: gcs back" in m.text)
        hb = gcs.wait(10.0, lambda m: m.get_type() == "HEARTBEAT")
        assert px4.decode(hb.custom_mode) is Mode.RTL  # it stays until the operator changes mode
    finally:
        gcs.conn.close()
        stack.stop()
