"""MulticopterCore in-process: the quad-x plant (vehicle_sim.physics.multicopter, the neighbour faked here
without
its process) feeds synthetic IMU / barometer / GPS samples to the core, whose rotor commands drive the plant.

Checks the PX4 flight phases end to end with no sockets: take-off -> HOLD, a mission with NAV_TAKEOFF,
waypoints, a DO_GRIPPER item and NAV_LAND (touchdown -> disarm -> mission complete), RTL, idle on the
ground, landed_state, and the pure pieces (land detector, payload counter, PX4 mode tables).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.commander import Commander
from autopilot.core import CoreConfig
from autopilot.estimation.air import isa_altitude_m, isa_pressure_pa
from autopilot.gcs.personality import get_personality, px4_custom_mode
from autopilot.guidance.mission_items import MissionItem
from autopilot.kinds.multicopter.core import MulticopterCore
from autopilot.kinds.multicopter.land_detector import (
    IDLE_COMMAND,
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    LANDED_TAKEOFF,
    LandDetector,
)
from autopilot.kinds.multicopter.payload import PayloadCounter
from autopilot.types import Mode
from common.geo import DEFAULT_ORIGIN
from vehicle_sim.physics.multicopter import MulticopterPlant
from vehicles.multicopter import load_multicopter

H = 0.004
MAG_NED = np.array([0.2, 0.0, 0.4])  # gauss, declination 0
REL = 6  # MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


class Flight:
    """Plant + synthetic sensors + core, stepped at 250 Hz (GPS 10 Hz, baro 50 Hz)."""

    def __init__(self, controller: str = "quad_pid") -> None:
        self.model = load_multicopter("quad-x")
        self.plant = MulticopterPlant(self.model)
        self.plant.reset()
        self.plant.settle_on_ground()
        self.cmd = Commander()
        cfg = CoreConfig(controller=controller, loop_rate_hz=250.0, mag_declination_rad=0.0)
        self.core = MulticopterCore(self.model, self.cmd, cfg)
        self.t = 0.0
        self.k = 0
        self.log: list[tuple[float, np.ndarray, int, bool]] = []
        self.reached: list[int] = []
        self.actions: list[MissionItem] = []

    def sense(self) -> None:
        p, t = self.plant, self.t
        eta, nu = p.eta(), p.nu()
        rot = p.rotation()
        self.core.on_imu(t, p.specific_force_body(), nu[3:], rot.T @ MAG_NED)
        if self.k % 5 == 0:
            self.core.on_pressure(t, isa_pressure_pa(DEFAULT_ORIGIN.alt_m - eta[2]))
        if self.k % 25 == 0:
            lat, lon, alt = DEFAULT_ORIGIN.to_geodetic(*eta[:3])
            self.core.on_gps(t, lat, lon, alt, eph_m=0.3, epv_m=0.5, vel_ned=rot @ nu[:3])

    def run(self, seconds: float, until=None) -> bool:
        for _ in range(round(seconds / H)):
            self.sense()
            out = self.core.step(self.t)
            self.reached += out.reached
            self.actions += out.actions
            self.plant.set_thruster_commands(out.commands)
            self.plant.advance(H)
            self.t += H
            self.k += 1
            self.log.append((self.t, self.plant.eta()[:3].copy(), self.core.landed_state, self.cmd.armed))
            if until is not None and until():
                return True
        return until is None

    def arm(self) -> None:
        self.run(0.5)  # estimator settles
        ok, why = self.cmd.arm()
        assert ok, why


def _item(seq: int, command: int, n: float = 0.0, e: float = 0.0, alt: float = 0.0, **params) -> MissionItem:
    lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(n, e, 0.0)
    x, y = (round(lat * 1e7), round(lon * 1e7)) if (n or e) else (0, 0)
    return MissionItem(seq, REL, command, x=x, y=y, z=alt, **params)


def test_isa_round_trip():
    for alt in (-100.0, 0.0, 5.0, 1234.5):
        assert isa_altitude_m(isa_pressure_pa(alt)) == pytest.approx(alt, abs=1e-6)
    assert isa_pressure_pa(0.0) == pytest.approx(101325.0)
    assert isa_pressure_pa(1000.0) == pytest.approx(89874.6, abs=1.0)  # ISA table


def test_idle_on_ground_then_takeoff_to_hold_and_land():
    f = Flight()
    f.arm()
    f.cmd.set_mode(Mode.HOLD)
    f.run(1.0)
    out = f.core.last
    assert f.core.landed_state == LANDED_ON_GROUND
    assert np.all(out.commands == IDLE_COMMAND) and f.plant.on_ground()
    f.core.request_takeoff(4.0)
    f.cmd.set_mode(Mode.TAKEOFF)
    assert f.run(15.0, until=lambda: f.cmd.mode is Mode.HOLD), "take-off never completed"
    states = {s for _, _, s, _ in f.log}
    assert LANDED_TAKEOFF in states
    f.run(3.0)
    assert f.core.landed_state == LANDED_IN_AIR
    assert -f.plant.eta()[2] == pytest.approx(4.0, abs=0.3)
    f.cmd.set_mode(Mode.LAND)
    assert f.run(20.0, until=lambda: not f.cmd.armed), "never landed and disarmed"
    assert LANDED_LANDING in {s for _, _, s, _ in f.log[-500:]}
    assert f.core.landed_state == LANDED_ON_GROUND and f.plant.on_ground()
    assert "Landing detected, disarmed" in f.core.events


def test_mission_takeoff_waypoint_release_land():
    f = Flight()
    f.cmd.replace_mission(
        [
            _item(0, 22, alt=3.0),  # NAV_TAKEOFF
            _item(1, 16, n=4.0, alt=3.0, param2=0.5),  # NAV_WAYPOINT, 0.5 m acceptance
            _item(2, 211, param1=1.0, param2=0.0),  # DO_GRIPPER release: due when item 1 is reached
            _item(3, 21),  # NAV_LAND here
        ]
    )
    f.arm()
    f.cmd.start_mission()
    assert f.run(60.0, until=lambda: not f.cmd.armed), "mission did not end disarmed"
    pos = np.array([p for _, p, _, _ in f.log])
    assert np.min(np.linalg.norm(pos - [4.0, 0.0, -3.0], axis=1)) < 0.5
    assert f.reached == [0, 1, 3]
    assert [a.command for a in f.actions] == [211]
    assert f.cmd.mission_complete and f.plant.on_ground()
    assert np.hypot(*(pos[-1, :2] - [4.0, 0.0])) < 0.5


def test_mission_started_on_ground_climbs_first_and_rtl_lands_home():
    f = Flight()
    f.cmd.replace_mission([_item(0, 16, n=3.0, e=3.0, alt=4.0, param2=0.5)])
    f.arm()
    f.cmd.start_mission()
    assert f.run(30.0, until=lambda: f.cmd.mission_complete)
    pos = np.array([p for _, p, _, _ in f.log])
    climb = pos[-pos[:, 2] < 3.5]  # below 3.5 m: still over the launch point (vertical take-off first)
    assert np.max(np.hypot(climb[:, 0], climb[:, 1])) < 0.3
    f.core.guidance.rtl_alt_m = 5.0
    f.cmd.set_mode(Mode.RTL)
    assert f.run(40.0, until=lambda: not f.cmd.armed), "RTL did not land"
    end = f.plant.eta()[:3]
    assert np.hypot(end[0], end[1]) < 0.5 and f.plant.on_ground()
    assert np.max(-np.array([p for _, p, _, _ in f.log])[:, 2]) == pytest.approx(5.0, abs=0.5)


@pytest.mark.parametrize("tau, lo, hi", [(0.3, 0.0, 2.5), (0.0, 3.0, 90.0)])
def test_attitude_estimate_compensates_the_vehicle_acceleration(tau, lo, hi):
    """A 15 m leg at 3 m/s (1.5 m/s^2 ramps, ~12 deg tilt): peak roll/pitch error of the estimate (deg) with
    the GPS-acceleration compensation (measured 1.5) and without it (measured 4.4)."""
    f = Flight()
    f.core.estimator.accel_tau_s = tau
    f.cmd.replace_mission([_item(0, 16, n=15.0, alt=4.0, param2=0.5)])
    f.arm()
    f.cmd.start_mission()
    worst = 0.0

    def track() -> bool:
        nonlocal worst
        est, tru = f.core.estimator.estimate()[0], f.plant.eta()
        worst = max(worst, float(np.degrees(np.max(np.abs(est[3:5] - tru[3:5])))))
        return f.cmd.mission_complete

    assert f.run(40.0, until=track)
    assert lo <= worst <= hi


def test_idle_disarms_after_preflight_timeout():
    f = Flight()
    f.arm()
    f.cmd.set_mode(Mode.HOLD)
    assert f.run(12.0, until=lambda: not f.cmd.armed)
    assert any("without take-off" in e for e in f.core.events)


def test_land_detector_needs_a_stall_for_its_hold_time():
    d = LandDetector(hold_s=1.0)
    still = np.zeros(3)
    assert not d.update(0.0, still, -0.0, 0.5)
    assert not d.update(0.9, still, 0.0, 0.5)
    assert d.update(1.0, still, 0.0, 0.5)
    d.reset()
    assert not d.update(0.0, np.array([0.0, 0.0, 0.6]), 0.0, 0.5)  # still descending
    assert not d.update(2.0, still, 0.0, 0.1)  # following its reference: not stalled


def test_payload_counter_refuses_when_empty_and_follows_the_gripper():
    c = PayloadCounter(2)
    assert c.request()[0] and c.remaining == 1
    c.on_status(2.0)  # the gripper reports two released (e.g. another GCS)
    ok, why = c.request()
    assert not ok and "no payload left" in why and c.remaining == 0
    c.on_status(math.nan)
    assert c.remaining == 0


def test_px4_multicopter_modes():
    air, sub = get_personality("px4", "multicopter"), get_personality("px4")
    takeoff, land = px4_custom_mode(4, 2), px4_custom_mode(4, 6)
    assert air.decode(takeoff) is Mode.TAKEOFF and air.decode(land) is Mode.LAND
    assert air.encode(Mode.TAKEOFF) == takeoff and air.encode(Mode.LAND) == land
    assert sub.decode(land) is Mode.SURFACE and sub.decode(takeoff) is None
    for mode in Mode:
        assert air.decode(air.encode(mode)) is not None


def test_leading_release_item_waits_for_the_mission():
    """A DO_GRIPPER before any NAV item is due when the mission is flown, not when it is uploaded in HOLD."""
    from autopilot.guidance.air import AirGuidance

    g = AirGuidance(DEFAULT_ORIGIN)
    eta = np.zeros(6)
    g.load([_item(0, 211, param2=0.0), _item(1, 16, n=2.0, alt=3.0)], eta)
    g.hold(eta)
    g.reference(0.0, eta)
    assert g.pop_actions() == []
    g.load([_item(0, 211, param2=0.0), _item(1, 16, n=2.0, alt=3.0)], eta)
    g.reference(0.1, eta)
    assert [a.seq for a in g.pop_actions()] == [0]
    g.reference(0.2, eta)
    assert g.pop_actions() == []
