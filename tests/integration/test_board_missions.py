"""Issue 17 acceptance: the autopilot fed only by a flight controller's streams flies a MAVSDK mission.

vehicle_sim plays the board (`--board ardusub|px4 --board-link ...`: SCALED_IMU2 / SCALED_PRESSURE2 /
ATTITUDE / SYSTEM_TIME and the DVL's VISION_POSITION_DELTA / GLOBAL_VISION_POSITION_ESTIMATE for ArduSub,
HIGHRES_IMU / SCALED_PRESSURE / ATTITUDE_QUATERNION / ODOMETRY for PX4, 1 Hz until the autopilot requests its
rates) on one end of a pty serial cable (tests/serial_link.py, the byte budget of a UART: 115200 baud for
ArduSub, 921600 for PX4); the autopilot on the other end reads nothing else (`--sensors fc:serial:...`),
real time, on its own 50 Hz clock. Thrusters go once over DroneCAN (the simulator's ESC nodes on an mcast
bus) and once through the board's PWM outputs (ArduSub RC_CHANNELS_OVERRIDE, PX4 DO_SET_ACTUATOR;
`--thrusters pwm --bus none`). MAVSDK uploads four waypoints, arms, starts and waits for the end; the
simulator's truth log must pass within the acceptance radius of each waypoint.

The square is 0.5 m a side at 0.4-0.5 m depth with a 0.2 m acceptance radius, flown at a fixed heading (yaw
0: no turns), instead of test_stack_missions' 3 m square: the guidance's legs are rest-to-rest with a
0.05 m/s^2 peak acceleration (autopilot.guidance.mission), ~7.6 s for 0.5 m, so a real-time flight of four
legs takes ~31 s (a test ~24 s of wall time measured, ~41 s on a slow machine). Two of the four profile x
thruster pairs run by default (both profiles, both thruster paths); the other two are marked slow, so CI runs
two in each of its streams (.ci/run: the background stream, VM + equiv + slow, was ~210 s the longer).
"""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from hil.run.stack import Stack, StackConfig
from tests.integration.clients import first_helper, mavsdk_autopilot, ned_mission_items
from tests.serial_link import PtySerialLink

pytest.importorskip("serial")
pytestmark = [pytest.mark.integration]

ACCEPT_M = 0.2
SPEED = 0.5
WAYPOINTS_NED = [(0.5, 0.0, 0.4), (0.5, 0.5, 0.5), (0.0, 0.5, 0.5), (0.0, 0.0, 0.4)]
_first = first_helper(15.0)


async def fly(
    port: int, hold_s: float = 0.0, arm_within_s: float = 10.0, waypoints=WAYPOINTS_NED, accept_m=ACCEPT_M
) -> dict:
    """Upload `waypoints` (NED m) with acceptance radius accept_m, arm (retrying for arm_within_s while
    pre-arm refuses), fly them; then hold_s s in the hold that ends a mission; disarm."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionPlan

    out: dict = {}
    async with mavsdk_autopilot(port, timeout_s=20.0) as system:
        assert system is not None, "MAVSDK saw no autopilot"
        tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        await _first(tel.subscribe_health(), lambda h: h.is_local_position_ok, 30)
        await mis.upload_mission(MissionPlan(ned_mission_items(waypoints, SPEED, accept_m, yaw_deg=0.0)))
        for _ in range(
            round(arm_within_s / 0.5)
        ):  # pre-arm waits for the board's streams to reach their rates
            try:
                await act.arm()
                break
            except Exception as exc:  # ActionError: "Arming denied: board: ..." until the rates are up
                out["arm_refusal"] = str(exc)
                await asyncio.sleep(0.5)
        else:
            raise AssertionError(f"arming refused for {arm_within_s:g} s: {out['arm_refusal']}")
        await mis.start_mission()
        progress = await _first(mis.subscribe_mission_progress(), lambda p: p.current == p.total, 90)
        out["progress"] = (progress.current, progress.total)
        await asyncio.sleep(hold_s)
        await act.disarm()
    return out


def truth_min_distances(truth_file, waypoints=WAYPOINTS_NED) -> list[float]:
    pos = np.load(truth_file)["eta"][:, :3]
    return [float(np.min(np.linalg.norm(pos - np.array(wp), axis=1))) for wp in waypoints]


# ArduSub's SERIAL0_BAUD default (a Navigator's or Pixhawk's USB port as BlueOS opens it); PX4 talks on its
# USB port (CDC ACM, 921600 nominal). The PX4 path also flew at 115200 here, but near its 11.5 kB/s budget
# (computed at full rates 9.5 kB/s board -> autopilot: HIGHRES_IMU 3.7, ODOMETRY 2.4, a COMMAND_ACK per
# DO_SET_ACTUATOR 2.2), too little margin for a loaded CI machine (docs/hardware.md has the measured loads)
BAUD = {"ardusub": 115200, "px4": 921600}


@pytest.mark.parametrize(
    "profile,thrusters",
    [
        ("ardusub", "can"),
        ("px4", "pwm"),
        pytest.param("ardusub", "pwm", marks=pytest.mark.slow),  # ~24 s a flight: CI's second stream
        pytest.param("px4", "can", marks=pytest.mark.slow),
    ],
)
def test_board_mission(profile, thrusters, tmp_path, free_tcp_port, free_udp_ports, mcast_bus):
    gcs_port = free_udp_ports(1)[0]
    with PtySerialLink(tmp_path, BAUD[profile]) as link:
        out, stats = _fly_over(link, profile, thrusters, tmp_path, free_tcp_port, gcs_port, mcast_bus)
    assert out["progress"] == (len(WAYPOINTS_NED), len(WAYPOINTS_NED))
    dists = truth_min_distances(tmp_path / "truth.npz")
    assert all(d < ACCEPT_M for d in dists), f"truth missed waypoints: closest approaches {dists} m"
    assert stats["ab"].read > 0 and stats["ba"].read > 0  # both ways went over the pty cable


def _fly_over(link, profile, thrusters, tmp_path, hil_port, gcs_port, mcast_bus):
    sim_link, ap_link = link.endpoint("a"), link.endpoint("b")
    bus = mcast_bus if thrusters == "can" else "none"
    cfg = StackConfig(
        hil_port=hil_port,
        gcs_ports=[gcs_port],
        bus=bus,
        lockstep=False,
        param_file=str(tmp_path / "params.json"),
        truth_log=str(tmp_path / "truth.npz"),
        sim_args=["--board", profile, "--board-link", sim_link],
        autopilot_args=["--sensors", f"fc:{ap_link},profile={profile}", "--thrusters", thrusters],
    )
    stack = Stack(cfg)
    stack.start()
    try:
        out = asyncio.run(fly(gcs_port))
    finally:
        stack.stop()
    return out, dict(link.stats)
