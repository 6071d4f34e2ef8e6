"""Issue 6 acceptance: MAVSDK flies the quadrotor through the real stack.

vehicle_sim (quad-x, the multicopter plant with barometer, GPS, four DroneCAN ESC nodes and the gripper node)
and the autopilot (PX4 personality, MAV_TYPE_QUADROTOR) run as two processes in lockstep over TCP, rotors on
an mcast: CAN bus. MAVSDK native (mavsdk 4.x) connects, arms, takes off (action.takeoff -> AUTO.TAKEOFF ->
HOLD), flies a three-waypoint mission at 5 m, lands (action.land -> AUTO.LAND -> land detector -> disarm).
The simulator's truth log must pass every waypoint within the acceptance radius and end on the ground.
A pymavlink GCS releases the three payloads (DO_GRIPPER, DO_SET_SERVO) and is refused the fourth.
"""

from __future__ import annotations

import asyncio
import math
import time

import numpy as np
import pytest

from common.geo import DEFAULT_ORIGIN
from tests.integration.clients import (
    PymavlinkGcs,
    first_helper,
    mavsdk_autopilot,
    ned_mission_items,
    quad_stack,
)

pytestmark = [pytest.mark.integration, pytest.mark.can]

ACCEPT_M = 1.0
SPEED = 3.0
ALT_M = 5.0
WAYPOINTS_NED = [(6.0, 0.0, -ALT_M), (6.0, 6.0, -ALT_M), (0.0, 6.0, -ALT_M)]  # north, east, down (m)
_first = first_helper(30.0)
# MAVSDK's flight mode comes from HEARTBEAT: on the GCS face's sim clock (`hil up --lockstep`'s) it comes once
# per sim second, so the 4 sim s of AUTO.TAKEOFF show at any speed and the MAVSDK flights run uncapped (0).
MAVSDK_SPEED = 0.0
MAVSDK_CLOCK = "sim"


async def fly(port: int, yaw_deg: float = math.nan) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionPlan
    from mavsdk.plugins.telemetry import FlightMode, LandedState

    out: dict = {}
    async with mavsdk_autopilot(port, timeout_s=30.0) as system:
        assert system is not None, "MAVSDK saw no autopilot"
        tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        await _first(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok, 60)
        out["in_air0"] = await _first(tel.subscribe_in_air())
        await act.set_takeoff_altitude(ALT_M)
        out["takeoff_alt"] = await act.get_takeoff_altitude()
        await act.arm()
        await act.takeoff()
        out["mode_takeoff"] = await _first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.TAKEOFF)
        out["in_air"] = await _first(tel.subscribe_in_air(), lambda a: a, 60)
        await _first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 60)
        out["alt_hold"] = (await _first(tel.subscribe_position())).relative_altitude_m
        items = ned_mission_items(WAYPOINTS_NED, SPEED, ACCEPT_M, yaw_deg=yaw_deg)
        await mis.upload_mission(MissionPlan(items))
        await mis.start_mission()
        progress = await _first(mis.subscribe_mission_progress(), lambda p: p.current == p.total, 120)
        out["progress"] = (progress.current, progress.total)
        out["finished"] = await mis.is_mission_finished()
        await act.land()
        out["mode_land"] = await _first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.LAND)
        out["landing"] = await _first(tel.subscribe_landed_state(), lambda s: s == LandedState.LANDING, 30)
        out["in_air_end"] = await _first(tel.subscribe_in_air(), lambda a: not a, 60)
        out["armed_end"] = await _first(tel.subscribe_armed(), lambda a: not a, 30)
    return out


@pytest.mark.slow  # a real-time take-off, mission and landing: ~20 s
@pytest.mark.timeout(240)
@pytest.mark.parametrize("controller", ["quad_pid", "stsmc"])
def test_mavsdk_takeoff_mission_land(tmp_path, free_tcp_port, free_udp_port, mcast_bus, controller):
    """Both controllers fly the legs heading along them (yaw NaN: 0 -> 90 -> 180 deg, through the wrap)."""
    s = quad_stack(
        tmp_path,
        free_tcp_port,
        free_udp_port,
        mcast_bus,
        controller,
        speed_factor=MAVSDK_SPEED,
        gcs_clock=MAVSDK_CLOCK,
    )
    try:
        out = asyncio.run(fly(free_udp_port))
    finally:
        s.stop()  # flushes the truth log
    assert out["in_air0"] is False
    assert abs(out["takeoff_alt"] - ALT_M) < 1e-3
    assert out["in_air"] is True
    assert abs(out["alt_hold"] - ALT_M) < 0.5
    assert out["progress"] == (3, 3) and out["finished"] is True
    assert out["in_air_end"] is False and out["armed_end"] is False
    truth = np.load(tmp_path / "truth.npz")
    pos = truth["eta"][:, :3]
    dists = [float(np.min(np.linalg.norm(pos - np.array(wp), axis=1))) for wp in WAYPOINTS_NED]
    assert all(d < ACCEPT_M for d in dists), f"truth missed waypoints: closest approaches {dists} m"
    assert float(np.max(-pos[:, 2])) < ALT_M + 1.0, "overshot the mission altitude"
    assert abs(float(pos[-1, 2])) < 0.05, f"truth did not end on the ground: z = {pos[-1, 2]:.3f} m"
    assert np.hypot(*(pos[-1, :2] - np.array(WAYPOINTS_NED[-1][:2]))) < ACCEPT_M, "landed off the last point"


async def fly_rtl(port: int) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionItem, MissionPlan
    from mavsdk.plugins.telemetry import FlightMode

    out: dict = {}
    async with mavsdk_autopilot(port, timeout_s=30.0) as system:
        assert system is not None, "MAVSDK saw no autopilot"
        tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        await _first(tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok, 60)
        await act.set_return_to_launch_altitude(RTL_ALT_M)
        lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(*RTL_WP[:2], 0.0)
        item = MissionItem(
            latitude_deg=lat,
            longitude_deg=lon,
            relative_altitude_m=-RTL_WP[2],
            speed_m_s=SPEED,
            is_fly_through=False,
            acceptance_radius_m=ACCEPT_M,
        )
        await mis.upload_mission(MissionPlan([item]))
        await act.arm()
        await mis.start_mission()  # on the ground: climbs vertically first, then flies the waypoint
        await _first(mis.subscribe_mission_progress(), lambda p: p.current == p.total, 90)
        await act.return_to_launch()
        rtl = FlightMode.RETURN_TO_LAUNCH
        out["mode_rtl"] = await _first(tel.subscribe_flight_mode(), lambda m: m == rtl)
        out["armed_end"] = await _first(tel.subscribe_armed(), lambda a: not a, 90)
        out["in_air_end"] = await _first(tel.subscribe_in_air())
    return out


RTL_ALT_M = 6.0
RTL_WP = (8.0, 0.0, -3.0)


@pytest.mark.timeout(200)
def test_mavsdk_return_to_launch(tmp_path, free_tcp_port, free_udp_port, mcast_bus):
    """Mission start on the ground (vertical climb first), one waypoint at 3 m, then RTL: climb to
    RTL_RETURN_ALT (6 m, set through MAVSDK), fly home, land, disarm."""
    s = quad_stack(
        tmp_path,
        free_tcp_port,
        free_udp_port,
        mcast_bus,
        "quad_pid",
        speed_factor=MAVSDK_SPEED,
        gcs_clock=MAVSDK_CLOCK,
    )
    try:
        out = asyncio.run(fly_rtl(free_udp_port))
    finally:
        s.stop()
    assert out["armed_end"] is False and out["in_air_end"] is False
    pos = np.load(tmp_path / "truth.npz")["eta"][:, :3]
    assert float(np.min(np.linalg.norm(pos - np.array(RTL_WP), axis=1))) < ACCEPT_M
    assert float(np.max(-pos[:, 2])) == pytest.approx(RTL_ALT_M, abs=0.5)
    low = pos[-pos[:, 2] < 2.0]
    assert float(np.max(np.hypot(low[:, 0], low[:, 1]))) < 1.0, "left or reached home below 2 m"
    assert np.hypot(*pos[-1, :2]) < 0.5 and abs(float(pos[-1, 2])) < 0.05


class _Gcs(PymavlinkGcs):
    """pymavlink GCS listening where the autopilot sends (udpin), answering to the sender."""

    timeout_s = 10.0

    def __init__(self, port: int) -> None:
        from pymavlink import mavutil

        self.port = port
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, dialect="ardupilotmega"
        )

    def wait(self, mtype, timeout: float | None = None, cond=None):
        deadline = time.monotonic() + (self.timeout_s if timeout is None else timeout)
        while time.monotonic() < deadline:
            self.send_heartbeat()
            m = self.conn.recv_match(type=mtype, blocking=True, timeout=0.5)
            if m is not None and m.get_srcSystem() == 1 and (cond is None or cond(m)):
                return m
        raise AssertionError(f"no {mtype} within the timeout")


@pytest.mark.timeout(180)
def test_payload_release_commands(tmp_path, free_tcp_port, free_udp_port, mcast_bus):
    """DO_GRIPPER release and DO_SET_SERVO (PLD_SERVO 9, 1900 us) drop the loads one by one (the sim's truth
    mass falls 9.46 -> 2.45 kg); with none left the command is DENIED with a STATUSTEXT."""
    from pymavlink.dialects.v20 import ardupilotmega as M

    s = quad_stack(tmp_path, free_tcp_port, free_udp_port, mcast_bus, "quad_pid")
    gcs = _Gcs(free_udp_port)
    try:
        gcs.wait("HEARTBEAT", 30)
        results = [
            gcs.command(M.MAV_CMD_DO_GRIPPER, 1, M.GRIPPER_ACTION_RELEASE),
            gcs.command(M.MAV_CMD_DO_SET_SERVO, 9, 1900),
        ]
        gcs.command(M.MAV_CMD_DO_SET_SERVO, 9, 1100)  # closed again: accepted, no release
        results.append(gcs.command(M.MAV_CMD_DO_GRIPPER, 1, M.GRIPPER_ACTION_RELEASE))
        assert results == [M.MAV_RESULT_ACCEPTED] * 3
        assert gcs.command(M.MAV_CMD_DO_GRIPPER, 1, M.GRIPPER_ACTION_RELEASE) == M.MAV_RESULT_DENIED
        text = gcs.wait("STATUSTEXT", 10, cond=lambda m: "no payload left" in m.text)
        assert text.severity == M.MAV_SEVERITY_WARNING
        assert gcs.command(M.MAV_CMD_DO_SET_SERVO, 5, 1900) == M.MAV_RESULT_UNSUPPORTED
        # the gripper's actuator.Status comes back over CAN: the autopilot streams it as pld_rel
        gcs.wait("NAMED_VALUE_FLOAT", 30, cond=lambda m: m.name == "pld_rel" and m.value == 3.0)
    finally:
        gcs.close()
        s.stop()
    mass = np.load(tmp_path / "truth.npz")["mass_kg"]
    assert abs(float(mass[0]) - 9.46) < 1e-6 and abs(float(mass[-1]) - 2.45) < 1e-6
    # each drop of the truth mass is the next payload(s) in order (1.5, 3.46, 2.05 kg, vehicles/quad-x.toml):
    # two releases whose commands reach the gripper in one CAN poll land in one tick (two rising edges in
    # one read), so drops may merge neighbours; pld_rel == 3 above counts the releases themselves
    levels = [float(m) for k, m in enumerate(np.round(mass, 3)) if k == 0 or m != np.round(mass[k - 1], 3)]
    drops = np.round(-np.diff(levels), 3).tolist()
    payloads, i = [1.5, 3.46, 2.05], 0
    for d in drops:
        j = next((j for j in range(i + 1, 4) if abs(sum(payloads[i:j]) - d) < 1e-3), None)
        assert j is not None, f"a drop of {d} kg is not the next payloads {payloads[i:]} (levels {levels})"
        i = j
    assert i == 3, f"not every payload left: levels {levels}"
