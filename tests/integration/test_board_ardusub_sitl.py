"""Issue 17 with ArduSub SITL itself as the sensor board (needs ARDUSUB_BIN: skipped without it).

ArduSub SITL runs on vehicle_sim's JSON physics (hil.run.ardusub.ArduSubStack, docs/ardusub.md), json_sim
also hosting our DroneCAN ESC nodes on a private mcast bus (`--can-motors all`: they drive the thrusters
while their RawCommands are fresh, ArduSub's own outputs stay at 1500 us, disarmed). Our autopilot reads
only ArduSub's streams on its TCP serial port (`--sensors fc:tcp:...,profile=ardusub,nav=board`:
SCALED_IMU2, SCALED_PRESSURE2, ATTITUDE, SYSTEM_TIME, and ArduSub's GLOBAL_POSITION_INT from its home as
the navigation fix, SITL having no DVL) and commands the ESC nodes. MAVSDK flies the four waypoints of
test_board_missions; json_sim's truth must pass within the acceptance radius of each, and the vehicle must
then hold the last waypoint's depth.
"""

from __future__ import annotations

import asyncio
import os
import sys

import numpy as np
import pytest

from hil.run.ardusub import ArduSubConfig, ArduSubError, ArduSubStack, find_binary
from hil.run.process import ManagedProcess
from tests.integration.test_board_missions import ACCEPT_M, WAYPOINTS_NED, fly, truth_min_distances

pytestmark = [pytest.mark.integration, pytest.mark.can]


class BoardSitlConfig(ArduSubConfig):
    """ArduSub SITL + json_sim whose ESC nodes are on `bus` (ArduSub itself not on CAN)."""

    bus: str = "mcast:0"

    def sim_argv(self) -> list[str]:
        return [*super().sim_argv(), "--bus", self.bus, "--can-motors", "all"]


def _binary():
    try:
        return find_binary()
    except ArduSubError as e:
        pytest.skip(str(e))


def test_ardusub_sitl_as_the_board(tmp_path, free_udp_ports, mcast_bus):
    binary = _binary()
    gcs_port, json_port = free_udp_ports(2)
    instance = 4 + int.from_bytes(os.urandom(1), "little") % 20  # TCP 5800..5990: off the default 5760
    cfg = BoardSitlConfig(
        binary=binary, instance=instance, json_port=json_port, truth_log=str(tmp_path / "t.npz")
    )
    cfg.bus = mcast_bus
    stack = ArduSubStack(cfg)
    stack.start()
    ap = None
    try:
        argv = [sys.executable, "-m", "autopilot", "--vehicle", "bluerov2-heavy", "--bus", mcast_bus,
                "--sensors", f"fc:tcp:127.0.0.1:{cfg.tcp_port},profile=ardusub,nav=board",
                "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--params", str(tmp_path / "p.json")]  # fmt: skip
        ap = ManagedProcess(argv, env={**os.environ, "PYTHONUNBUFFERED": "1"}, name="autopilot")
        ap.wait_for("READY", timeout=60)
        # ArduSub SITL sets its home (GPS + EKF origin) ~18 s after start: no fix, no arming before
        out = asyncio.run(fly(gcs_port, hold_s=5.0, arm_within_s=45.0))
    finally:
        if ap is not None:
            ap.stop()
        stack.stop()
    assert out["progress"] == (len(WAYPOINTS_NED), len(WAYPOINTS_NED))
    dists = truth_min_distances(tmp_path / "t.npz")
    assert all(d < ACCEPT_M for d in dists), f"truth missed waypoints: closest approaches {dists} m"
    data = np.load(tmp_path / "t.npz")
    t, z = data["t"], data["eta"][:, 2]
    held = z[t >= t[-1] - 4.0]  # the last 4 s: holding the last waypoint's depth after the mission
    assert np.all(np.abs(held - WAYPOINTS_NED[-1][2]) < 0.1), (held.min(), held.max())
