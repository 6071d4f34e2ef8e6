"""HITL over a serial cable (issue 16): vehicle-sim serves the HIL link on one end of a 921600-baud pty cable
that drops and corrupts bytes (tests/serial_link.py), our autopilot reads it on the other end and answers
with HIL_ACTUATOR_CONTROLS on the same cable (thrusters over MAVLink, no CAN: as a PX4 board in HITL), both
in real time (flags 0); MAVSDK uploads a two-waypoint mission over UDP, arms and flies it. The simulator's
truth log must pass within the acceptance radius of each waypoint, the simulator's status line must show
the link within its budget, and both ends must have counted the damaged bytes.
"""

from __future__ import annotations

import asyncio
import re

import numpy as np
import pytest

from tests.integration.clients import first_helper, mavsdk_autopilot, ned_mission_items
from tests.serial_link import PtySerialLink

pytest.importorskip("serial")
pytestmark = [pytest.mark.integration]

BAUD = 921600
# byte loss on the cable, each way: 1 byte in 5000 dropped and 1 in 10000 changed, so ~2 % of the 76-byte
# HIL_SENSOR frames are lost (a poor USB cable or a noisy UART; a clean one loses none)
DROP, CORRUPT = 2e-4, 1e-4
ACCEPT_M = 0.5
SPEED = 0.6
WAYPOINTS_NED = [(1.0, 0.0, 0.6), (2.0, 0.0, 0.6)]  # short and straight: the flight is real time (~25 s)

_first = first_helper(15.0)


async def _fly(port: int) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionPlan

    out: dict = {}
    async with mavsdk_autopilot(port, timeout_s=20.0) as system:
        assert system is not None, "MAVSDK saw no autopilot"
        tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        await _first(tel.subscribe_health(), lambda h: h.is_local_position_ok, 20)
        items = ned_mission_items(WAYPOINTS_NED, SPEED, ACCEPT_M)
        await mis.upload_mission(MissionPlan(items))
        await act.arm()
        await mis.start_mission()
        progress = await _first(mis.subscribe_mission_progress(), lambda p: p.current == p.total, 60)
        out["progress"] = (progress.current, progress.total)
        out["finished"] = await mis.is_mission_finished()
        await act.disarm()
    return out


def test_mission_over_a_lossy_serial_hil_link_in_real_time(spawn, free_udp_ports, tmp_path):
    (gcs,) = free_udp_ports(1)
    truth = tmp_path / "truth.npz"
    cable = PtySerialLink(tmp_path, BAUD, drop=DROP, corrupt=CORRUPT, seed=16, names=("ttySIM", "ttyFC"))
    with cable as link:
        sim = spawn(
            "-m", "vehicle_sim", "--hil", link.endpoint("a"), "--bus", "none", "--actuators", "mavlink",
            "--truth-log", str(truth), name="vehicle-sim",
        )  # fmt: skip
        sim.wait_for("READY", timeout=30)
        ap = spawn(
            "-m", "autopilot", "--hil", link.endpoint("b"), "--bus", "none", "--output", "mavlink",
            "--gcs", f"udpout:127.0.0.1:{gcs}", "--params", str(tmp_path / "p.json"), name="autopilot",
        )  # fmt: skip
        ap.wait_for("READY", timeout=30)
        out = asyncio.run(_fly(gcs))
        ap.stop()
        assert sim.stop(timeout=10) == 0  # SIGINT/SIGTERM: a clean exit writes the truth log
        stats = dict(link.stats)
    assert out["progress"] == (2, 2) and out["finished"] is True
    pos = np.load(truth)["eta"][:, :3]
    dists = [float(np.min(np.linalg.norm(pos - np.array(wp), axis=1))) for wp in WAYPOINTS_NED]
    assert all(d < ACCEPT_M for d in dists), f"truth missed waypoints: closest approaches {dists} m"
    status = [ln for ln in sim.output().splitlines() if ln.startswith("status")]
    last = status[-1]
    assert "OVER-BUDGET" not in last and float(re.search(r"link_load=(\S+)", last).group(1)) < 0.5
    assert int(re.search(r"bad_mavlink_bytes=(\d+)", last).group(1)) > 0  # the answers' damage, counted
    rtf = sorted(float(re.search(r"rtf=(\S+)", ln).group(1)) for ln in status[1:-1])  # whole seconds only
    assert 0.9 < rtf[len(rtf) // 2] < 1.1, status  # real time (the median second: a loaded CI may stall one)
    assert stats["ab"].dropped > 0 and stats["ab"].corrupted > 0 and stats["ba"].dropped > 0
