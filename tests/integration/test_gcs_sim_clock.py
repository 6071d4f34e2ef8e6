"""The GCS face on sim time (autopilot --gcs-clock sim, what `hil up --lockstep` passes): MAVSDK flies the
four-waypoint mission of test_stack_missions at full lockstep speed, no --speed-factor cap, and the
simulator's truth passes every waypoint within the acceptance radius.

On sim time the streams keep their rates per simulated second: MAVSDK's attitude samples (their
timestamp_us is our time_boot_ms, the loop's sensor time) come at about the ATTITUDE stream's 20 Hz of sim
time. On the wall clock they came at 20 Hz of wall time, 20 / speed per simulated second.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from hil.run.stack import Stack, StackConfig
from tests.integration.clients import mavsdk_autopilot
from tests.integration.test_stack_missions import ACCEPT_M, SPEED, _first, truth_min_distances, waypoints_geo

pytestmark = [pytest.mark.integration, pytest.mark.can]

ATTITUDE_HZ = 20.0  # autopilot.gcs.telemetry.DEFAULT_RATES_HZ["ATTITUDE"]


async def fly(port: int) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionItem, MissionPlan

    out: dict = {"attitude_us": []}
    async with mavsdk_autopilot(port, timeout_s=20.0) as system:
        assert system is not None, "MAVSDK saw no autopilot"
        tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        await _first(tel.subscribe_health(), lambda h: h.is_local_position_ok, 30)
        items = [
            MissionItem(
                latitude_deg=lat, longitude_deg=lon, relative_altitude_m=alt, speed_m_s=SPEED,
                is_fly_through=False, acceptance_radius_m=ACCEPT_M,
            )
            for lat, lon, alt in waypoints_geo()
        ]  # fmt: skip
        await mis.upload_mission(MissionPlan(items))
        await act.arm()

        async def attitudes() -> None:
            async for a in tel.subscribe_attitude_euler():
                out["attitude_us"].append(a.timestamp_us)

        watch = asyncio.ensure_future(attitudes())
        t0 = time.monotonic()
        await mis.start_mission()
        progress = await _first(mis.subscribe_mission_progress(), lambda p: p.current == p.total, 240)
        out["mission_wall_s"] = time.monotonic() - t0
        watch.cancel()
        out["progress"] = (progress.current, progress.total)
        out["finished"] = await mis.is_mission_finished()
        await act.disarm()
    return out


@pytest.mark.timeout(180)
def test_mavsdk_mission_at_full_lockstep_speed_with_the_gcs_face_on_sim_time(
    tmp_path, free_tcp_port, free_udp_ports, mcast_bus
):
    gcs_port = free_udp_ports(1)[0]
    cfg = StackConfig(
        hil_port=free_tcp_port, gcs_ports=[gcs_port], bus=mcast_bus, lockstep=True, gcs_clock="sim",
        param_file=str(tmp_path / "params.json"), truth_log=str(tmp_path / "truth.npz"),
    )  # fmt: skip
    assert cfg.speed_factor == 0  # uncapped
    s = Stack(cfg)
    s.start()
    try:
        out = asyncio.run(fly(gcs_port))
    finally:
        s.stop()  # flushes the truth log
    assert out["progress"] == (4, 4) and out["finished"] is True
    dists = truth_min_distances(tmp_path / "truth.npz")
    assert all(d < ACCEPT_M for d in dists), f"truth missed waypoints: closest approaches {dists} m"
    us = np.array(sorted(set(out["attitude_us"])), dtype=float)
    sim_s = (us[-1] - us[0]) * 1e-6
    rate = (len(us) - 1) / sim_s
    speed = sim_s / out["mission_wall_s"]
    print(f"mission: {sim_s:.1f} sim s in {out['mission_wall_s']:.1f} wall s ({speed:.1f}x); "
          f"attitude {rate:.1f} per sim s")  # fmt: skip
    # within 20 % of the stream's rate per sim s: the wall clock gives 20 / speed, under it from 1.25x up
    # (this stack ran 2-6x here); the sim clock gives 20 at any speed (the loop polls the face on sim time)
    assert rate > 0.8 * ATTITUDE_HZ, (rate, speed)
