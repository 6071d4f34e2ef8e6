"""Issue 3 acceptance: the real clients fly real missions on the whole stack.

vehicle_sim and the autopilot run as two processes (HIL over TCP, thrusters on an mcast: CAN bus, lockstep
so the run is fast and deterministic); MAVSDK native (mavsdk 4.x) and mavsdk_grpc (System() API with its
bundled mavsdk_server) connect over UDP, upload a four-waypoint mission with depths, arm, start it and wait
for it to finish. Afterwards the simulator's truth log must pass within the acceptance radius of every
waypoint: the mission is judged on the physics, not on what the autopilot believes.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from common.geo import DEFAULT_ORIGIN
from hil.run.stack import Stack, StackConfig
from tests.integration.clients import (
    first_helper,
    geo_mission_items,
    grpc_drone,
    grpc_mission_items,
    mavsdk_autopilot,
)

pytestmark = [pytest.mark.integration, pytest.mark.can]

ACCEPT_M = 0.5
SPEED = 0.5
# NED offsets (north, east, depth) of the four waypoints, metres
WAYPOINTS_NED = [(3.0, 0.0, 1.0), (3.0, 3.0, 2.0), (0.0, 3.0, 2.0), (0.0, 0.0, 1.0)]


def waypoints_geo() -> list[tuple[float, float, float]]:
    """(lat, lon, relative altitude = -depth) of the waypoints."""
    out = []
    for n, e, d in WAYPOINTS_NED:
        lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(n, e, 0.0)
        out.append((lat, lon, -d))
    return out


def truth_min_distances(truth_file) -> list[float]:
    data = np.load(truth_file)
    pos = data["eta"][:, :3]
    return [float(np.min(np.linalg.norm(pos - np.array(wp), axis=1))) for wp in WAYPOINTS_NED]


_first = first_helper(15.0)


async def fly_native(port: int) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionPlan

    out: dict = {}
    async with mavsdk_autopilot(port, timeout_s=20.0) as system:
        assert system is not None, "MAVSDK saw no autopilot"
        tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        out["position"] = await _first(tel.subscribe_position())
        out["attitude"] = await _first(tel.subscribe_attitude_euler())
        out["armed0"] = await _first(tel.subscribe_armed())
        out["mode0"] = await _first(tel.subscribe_flight_mode())
        await _first(tel.subscribe_health(), lambda h: h.is_local_position_ok, 30)
        items = geo_mission_items(waypoints_geo(), SPEED, ACCEPT_M)
        await mis.upload_mission(MissionPlan(items))
        await act.arm()
        await mis.start_mission()
        progress = await _first(mis.subscribe_mission_progress(), lambda p: p.current == p.total, 240)
        out["progress"] = (progress.current, progress.total)
        out["finished"] = await mis.is_mission_finished()
        await act.disarm()
    return out


async def fly_grpc(port: int, grpc_port: int) -> dict:
    from mavsdk_grpc.mission import MissionPlan

    out: dict = {}
    async with grpc_drone(port, grpc_port, connect_timeout_s=20) as drone:
        out["position"] = await _first(drone.telemetry.position())
        out["attitude"] = await _first(drone.telemetry.attitude_euler())
        out["armed0"] = await _first(drone.telemetry.armed())
        out["mode0"] = await _first(drone.telemetry.flight_mode())
        await _first(drone.telemetry.health(), lambda h: h.is_local_position_ok, 30)
        items = grpc_mission_items(waypoints_geo(), SPEED, False, ACCEPT_M)
        await drone.mission.upload_mission(MissionPlan(items))
        await drone.action.arm()
        await drone.mission.start_mission()
        progress = await _first(drone.mission.mission_progress(), lambda p: p.current == p.total, 240)
        out["progress"] = (progress.current, progress.total)
        out["finished"] = await drone.mission.is_mission_finished()
        await drone.action.disarm()
    return out


@pytest.fixture
def stack(tmp_path, free_tcp_port, free_udp_ports, mcast_bus):
    gcs_port = free_udp_ports(1)[0]
    cfg = StackConfig(
        hil_port=free_tcp_port,
        gcs_ports=[gcs_port],
        bus=mcast_bus,
        lockstep=True,
        param_file=str(tmp_path / "params.json"),
        truth_log=str(tmp_path / "truth.npz"),
    )
    s = Stack(cfg)
    s.start()
    yield s, gcs_port, tmp_path / "truth.npz"
    s.stop()


def _check_flight(out: dict, truth_file) -> None:
    assert out["armed0"] is False
    assert abs(out["position"].latitude_deg - DEFAULT_ORIGIN.lat_deg) < 1e-4
    assert math.isfinite(out["attitude"].yaw_deg)
    assert out["progress"][0] == out["progress"][1] == len(WAYPOINTS_NED)
    assert out["finished"] is True
    dists = truth_min_distances(truth_file)
    assert all(d < ACCEPT_M for d in dists), f"truth missed waypoints: closest approaches {dists} m"


def test_mavsdk_native_flies_mission(stack):
    s, gcs_port, truth = stack
    out = asyncio.run(fly_native(gcs_port))
    s.stop()  # flushes the truth log
    _check_flight(out, truth)


def test_mavsdk_grpc_flies_mission(stack, free_tcp_ports):
    s, gcs_port, truth = stack
    grpc_port = next(p for p in free_tcp_ports(2) if p != s.config.hil_port)
    out = asyncio.run(fly_grpc(gcs_port, grpc_port))
    s.stop()
    _check_flight(out, truth)
