"""Issue 5 acceptance: MAVSDK flies a mission with each controller, selected through the CTRL_TYPE parameter.

One stack per controller (vehicle_sim + the real autopilot, lockstep, mcast CAN) on a vehicle the controller
fits; MAVSDK native (mavsdk 4.x) sets CTRL_TYPE with its param plugin (the autopilot starts with `pid`),
reads it back, uploads two waypoints, arms, starts the mission and waits for it to finish. The simulator's
truth log must pass within the acceptance radius of both waypoints (judged on the physics), on the DOFs the
vehicle controls:
- pid (bluerov2-heavy), dtac (seed-uuv), backstepping and pid_dob (seed 003's auv-6dof with the fine
  navigation fix, at the seed's 100 Hz): two waypoints 1 m apart at 0.3 m depth, judged in 3-D.
- l1 and ansf (seed 002's ac-rov, paper gains): ac-rov has only its two vertical thrusters (depth and pitch;
  the allocator gives no surge or sway force), so the mission is a depth mission: two waypoints at the
  launch position, 0.4 m and 0.8 m deep. Judged on depth only (north/east are not controlled; the vehicle
  keeps them within a few cm because nothing pushes it sideways at zero pitch, and the autopilot's own 3-D
  acceptance on its estimate still has to pass for the mission to finish).

The stack starts each vehicle at z = 0 and the mission starts after MAVSDK has connected, set CTRL_TYPE and
seen a local position: seconds of simulated time, more under load. ac-rov (0.95 N) and auv-6dof (7 N) are
positively buoyant; without a free surface in the simulator they rose out of the water meanwhile (auv-6dof
at 0.18 m/s: 2 m above the surface after 12 s, where the pressure sensor reads 0 m), the estimate left the
truth and the dive back took longer than the mission deadline. With vehicle_sim.physics.surface they float at
their floating depth (0.095 m and 0.091 m) however long the wait, and the missions start from there.
The multicopter controllers (quad_pid, stsmc) fly a MAVSDK mission in test_quad_missions.py.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from autopilot.control.registry import available_controllers
from hil.run.stack import Stack, StackConfig
from tests.integration.clients import first_helper, mavsdk_autopilot, ned_mission_items

pytestmark = [pytest.mark.integration, pytest.mark.can]

ACCEPT_M = 0.5
HORIZONTAL = [(1.0, 0.0, 0.3), (2.0, 0.0, 0.3)]  # NED m (north, east, depth)
DEPTH = [(0.0, 0.0, 0.4), (0.0, 0.0, 0.8)]  # ac-rov: at the launch position, two depths
FINE_NAV = "hil/scenarios/vehicles/auv-6dof-fine-nav.toml"
ALL_AXES, DEPTH_AXIS = (0, 1, 2), (2,)
CASES = [
    # controller, vehicle, control rate (Hz), waypoints (NED m), truth axes judged
    ("pid", "bluerov2-heavy", 50.0, HORIZONTAL, ALL_AXES),
    ("dtac", "seed-uuv", 50.0, HORIZONTAL, ALL_AXES),
    ("l1", "ac-rov", 50.0, DEPTH, DEPTH_AXIS),
    ("ansf", "ac-rov", 50.0, DEPTH, DEPTH_AXIS),
    ("backstepping", FINE_NAV, 100.0, HORIZONTAL, ALL_AXES),
    ("pid_dob", FINE_NAV, 100.0, HORIZONTAL, ALL_AXES),
]

_first = first_helper(20.0)


async def fly(port: int, controller: str, waypoints) -> dict:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionPlan

    out: dict = {"t0": time.monotonic()}
    async with mavsdk_autopilot(port, timeout_s=30.0) as system:
        out["t_connect"] = time.monotonic()
        assert system is not None, "MAVSDK saw no autopilot"
        tel, act, mis, par = (
            TelemetryAsync(system),
            ActionAsync(system),
            MissionAsync(system),
            ParamAsync(system),
        )
        idx = available_controllers().index(controller)
        await par.set_param_float("CTRL_TYPE", float(idx))
        out["ctrl_type"] = await par.get_param_float("CTRL_TYPE")
        await _first(tel.subscribe_health(), lambda h: h.is_local_position_ok, 30)
        items = ned_mission_items(waypoints, 0.4, ACCEPT_M)
        out["t_health"] = time.monotonic()
        await mis.upload_mission(MissionPlan(items))
        await act.arm()
        await mis.start_mission()
        # poll is_mission_finished as well as the progress stream: a short lockstep mission can end between
        # start_mission and the stream's first event
        deadline = time.monotonic() + 120.0
        while not await mis.is_mission_finished() and time.monotonic() < deadline:
            await asyncio.sleep(0.5)
        progress = await _first(mis.subscribe_mission_progress(), lambda p: p.current == p.total, 20)
        out["t_done"] = time.monotonic()
        out["progress"] = (progress.current, progress.total)
        out["finished"] = await mis.is_mission_finished()
        await act.disarm()
    return out


def data_t(truth) -> float:
    return float(np.load(truth)["t"][-1])


@pytest.mark.parametrize("controller,vehicle,rate,waypoints,axes", CASES, ids=[c[0] for c in CASES])
def test_mavsdk_mission_with_ctrl_type(controller, vehicle, rate, waypoints, axes, tmp_path, free_tcp_port,
                                       free_udp_ports, mcast_bus):  # fmt: skip
    gcs_port = free_udp_ports(1)[0]
    truth = tmp_path / "truth.npz"
    cfg = StackConfig(
        vehicle=vehicle,
        controller="pid",
        hil_port=free_tcp_port,
        gcs_ports=[gcs_port],
        bus=mcast_bus,
        lockstep=True,
        rate_hz=rate,
        param_file=str(tmp_path / "params.json"),
        truth_log=str(truth),
    )
    with Stack(cfg) as s:
        try:
            out = asyncio.run(fly(gcs_port, controller, waypoints))
        except BaseException:
            print(s.autopilot.output()[-3000:])
            raise
        s.stop()  # flushes the truth log
        log = s.autopilot.output()
    print("\n".join(line for line in log.splitlines() if "Failsafe" in line))  # none expected
    t0 = out["t0"]
    print(f"{controller}: connect {out['t_connect'] - t0:.1f} s, health {out['t_health'] - t0:.1f} s,"
          f" mission done {out['t_done'] - t0:.1f} s, sim {data_t(truth):.1f} s")  # fmt: skip
    assert out["ctrl_type"] == available_controllers().index(controller)
    assert out["progress"] == (2, 2) and out["finished"] is True
    data = np.load(truth)
    pos = data["eta"][:, list(axes)]
    dists = [float(np.min(np.linalg.norm(pos - np.array(wp)[list(axes)], axis=1))) for wp in waypoints]
    print(f"{controller}: closest approaches {[round(d, 3) for d in dists]} m on axes {axes}, final truth"
          f" {data['eta'][-1, :3].round(3)} m, highest {data['eta'][:, 2].min():.3f} m")  # fmt: skip
    assert all(d < ACCEPT_M for d in dists), f"{controller}: closest approaches {dists} m\n{log[-2000:]}"
    # it never left the water while MAVSDK connected (the stack starts every vehicle at z = 0)
    assert data["eta"][:, 2].min() > -0.1, f"{controller}: rose to {data['eta'][:, 2].min():.2f} m"
