"""Issue 17 with ArduSub SITL itself as the sensor board (needs ARDUSUB_BIN: skipped without it).

ArduSub SITL runs on vehicle_sim's JSON physics (hil.run.ardusub.ArduSubStack, docs/ardusub.md), json_sim
also hosting our DroneCAN ESC nodes on a private mcast bus (`--can-motors all`: they drive the thrusters
while their RawCommands are fresh, ArduSub's own outputs stay at 1500 us, disarmed). Our autopilot reads
only ArduSub's streams on its TCP serial port (`--sensors fc:tcp:...,profile=ardusub,nav=board`:
SCALED_IMU2, SCALED_PRESSURE2, ATTITUDE, SYSTEM_TIME, and ArduSub's GLOBAL_POSITION_INT from its EKF
origin as the navigation fix, SITL having no DVL) and commands the ESC nodes. A pymavlink GCS arms it
(once ArduSub has an origin, ~18 s) in DEPTH_HOLD: json_sim's truth shows the heavy vehicle sinking before
and its depth held afterwards.

A mission is not asserted here: flown on ArduSub's GPS-based estimate, the truth overshot the first
waypoint of a 1 m square by 0.9 m and passed another only at 0.27 m (docs/hardware.md), which no
acceptance radius worth the name covers; the missions are test_board_missions', on the DVL path.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.types import Mode
from hil.run.ardusub import ArduSubConfig, ArduSubError, ArduSubStack, find_binary
from hil.run.process import ManagedProcess
from tests.integration.test_failsafes import Gcs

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


def test_ardusub_sitl_as_the_board_holds_depth(tmp_path, free_udp_ports, mcast_bus):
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
                "--gcs", f"udpin:127.0.0.1:{gcs_port}", "--params", str(tmp_path / "p.json")]  # fmt: skip
        ap = ManagedProcess(argv, env={**os.environ, "PYTHONUNBUFFERED": "1"}, name="autopilot")
        ap.wait_for("READY", timeout=60)
        gcs = Gcs(gcs_port)
        gcs.wait("HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)
        # ArduSub SITL sets its EKF origin (GPS) ~18 s after start: no fix, no arming before
        deadline = time.monotonic() + 45.0
        while gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) != M.MAV_RESULT_ACCEPTED:
            assert time.monotonic() < deadline, f"never armed: {gcs.texts[-3:]}"
            _listen(gcs, 0.5)
        armed_wall = time.monotonic()
        gcs.set_mode(Mode.DEPTH_HOLD)
        _listen(gcs, 12.0)
    finally:
        if ap is not None:
            ap.stop()
        stack.stop()
    data = np.load(tmp_path / "t.npz")
    t, z = data["t"], data["eta"][:, 2]
    t_arm = t[-1] - (time.monotonic() - armed_wall)  # about: the truth log ends as the stack stops
    before = z[(t > t_arm - 8.0) & (t < t_arm - 1.0)]
    held = z[t > t_arm + 4.0]  # after the depth hold settled
    sink = (before[-1] - before[0]) / 7.0
    assert sink > 0.01, f"disarmed, the heavy vehicle sinks ({sink:.3f} m/s)"
    assert held.max() - held.min() < 0.1, (held.min(), held.max())


def _listen(gcs: Gcs, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        gcs.pump()
