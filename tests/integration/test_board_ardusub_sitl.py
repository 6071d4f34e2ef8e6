"""Issue 17 with ArduSub SITL itself as the sensor board (needs ARDUSUB_BIN: skipped without it).

ArduSub SITL runs on vehicle_sim's JSON physics (hil.run.ardusub.ArduSubStack, docs/ardusub.md), json_physics
also hosting our DroneCAN ESC nodes on a private mcast bus (`--can-motors all`: they drive the thrusters
while their RawCommands are fresh, ArduSub's own outputs stay at 1500 us, disarmed). Our autopilot reads
only ArduSub's streams on its TCP serial port (`--sensors fc:tcp:...,profile=ardusub,nav=board`:
SCALED_IMU2, SCALED_PRESSURE2, ATTITUDE, SYSTEM_TIME, and the position of ArduSub's GLOBAL_POSITION_INT
from its EKF origin as the navigation fix, SITL having no DVL) and commands the ESC nodes. MAVSDK flies a
1 m square (once ArduSub has an origin, ~18 s after start); json_physics's truth must pass within the
0.2 m acceptance radius of every waypoint (3-D: the depth is ours too, and the heavy vehicle sinks
~0.03 m/s uncontrolled).

SITL's parameters for this (BoardSitlConfig.params, reasons in docs/hardware.md "ArduSub SITL as the
board"): SIM_BARO_RND / SIM_BAR2_RND 0.02 m (SITL's default 0.2 m of uniform noise is ~50 times a Bar30's),
SIM_RATE_HZ 400 (one physics frame per ArduSub loop instead of 1200: a third of json_physics's work, so SITL
keeps real time on a loaded machine; our autopilot runs on the wall clock, a board slower than real time
is a different vehicle to it). The pace SITL kept is in every failure message. A second run (marked slow)
has SITL at 0.6 of real time (`--speedup 0.6`), as a loaded machine made it here (0.24-1.06 measured): the
board clock mapping must keep the board's own pace (autopilot.io.board.clock, max_drift), else its 20 ms
IMU steps read as 33 ms and each TIMESYNC moves its times on by 0.4 s.
"""

from __future__ import annotations

import asyncio
import os
import sys
import time

import numpy as np
import pytest

from hil.run.ardusub import ArduSubConfig, ArduSubError, ArduSubStack, find_binary
from hil.run.process import ManagedProcess
from hil.run.supervisor import parse_kv
from tests.integration.test_board_missions import fly, truth_min_distances

pytestmark = [pytest.mark.integration, pytest.mark.can]

# a 1 m square at 0.4-0.5 m depth, fixed heading (the square the GLOBAL_POSITION_INT velocity spoilt)
WAYPOINTS = [(1.0, 0.0, 0.4), (1.0, 1.0, 0.5), (0.0, 1.0, 0.5), (0.0, 0.0, 0.4)]
ACCEPT_M = 0.2
SITL_PARAMS = {"SIM_BARO_RND": 0.02, "SIM_BAR2_RND": 0.02, "SIM_RATE_HZ": 400}


class BoardSitlConfig(ArduSubConfig):
    """ArduSub SITL + json_physics whose ESC nodes are on `bus` (ArduSub itself not on CAN)."""

    bus: str = "mcast:0"

    def sim_argv(self) -> list[str]:
        return [*super().sim_argv(), "--bus", self.bus, "--can-motors", "all"]


def _binary():
    try:
        return find_binary()
    except ArduSubError as e:
        pytest.skip(str(e))


@pytest.mark.parametrize("speedup", [1.0, pytest.param(0.6, marks=pytest.mark.slow)])
def test_ardusub_sitl_as_the_board_flies_a_mission(speedup, tmp_path, free_udp_ports, mcast_bus):
    binary = _binary()
    gcs_port, json_port = free_udp_ports(2)
    instance = 4 + int.from_bytes(os.urandom(1), "little") % 20  # TCP 5800..5990: off the default 5760
    cfg = BoardSitlConfig(
        binary=binary, instance=instance, json_port=json_port, truth_log=str(tmp_path / "t.npz"),
        params=dict(SITL_PARAMS), speedup=speedup,
    )  # fmt: skip
    cfg.bus = mcast_bus
    stack = ArduSubStack(cfg)
    wall0 = time.monotonic()
    stack.start()
    ap = None
    try:
        argv = [sys.executable, "-m", "autopilot", "--vehicle", "bluerov2-heavy", "--bus", mcast_bus,
                "--sensors", f"fc:tcp:127.0.0.1:{cfg.tcp_port},profile=ardusub,nav=board",
                "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--params", str(tmp_path / "p.json"),
                "--status-every", "1"]  # fmt: skip
        ap = ManagedProcess(argv, env={**os.environ, "PYTHONUNBUFFERED": "1"}, name="autopilot")
        ap.wait_for("READY", timeout=60)
        # ArduSub SITL sets its EKF origin (GPS) ~18 s after start: no fix, no arming before
        flight = fly(gcs_port, hold_s=1.0, arm_within_s=60.0, waypoints=WAYPOINTS, accept_m=ACCEPT_M)
        out = asyncio.run(flight)
        # the board as the status line (and so `hil up`) shows it, with ArduSub's achieved rates
        status = [ln for ln in ap.output().splitlines() if ln.startswith("autopilot: t=")][-1]
        board = parse_kv(status)
    finally:
        if ap is not None:
            ap.stop()
        stack.stop()
    wall = time.monotonic() - wall0
    data = np.load(tmp_path / "t.npz")
    t = data["t"]
    pace = f"SITL kept {t[-1] / wall:.2f} of real time ({t[-1]:.1f} sim s in {wall:.1f} wall s)"
    assert out["progress"] == (len(WAYPOINTS), len(WAYPOINTS)), pace
    dists = truth_min_distances(tmp_path / "t.npz", WAYPOINTS)
    assert all(d < ACCEPT_M for d in dists), f"truth missed waypoints: closest approaches {dists} m; {pace}"
    assert board["board"] == "ok" and board["board_link"] == f"tcp:127.0.0.1:{cfg.tcp_port}", status
    rates = dict(kv.split(":") for kv in board["board_rates"].split(","))
    assert float(rates["imu"]) >= 25 and float(rates["pressure"]) >= 10 and float(rates["nav"]) >= 5, status
