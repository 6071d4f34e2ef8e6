"""Multicopter guidance: MissionGuidance plus take-off, landing and return to launch, the PX4 way.

Frames as autopilot.guidance.mission (NED m, z down; altitude = -z relative to the home origin). On top of
the legs
of MissionGuidance:

- take-off (MAV_CMD_NAV_TAKEOFF item or command, TAKEOFF mode): a vertical leg from where the vehicle is to
  the take-off altitude at `takeoff_speed`; a mission started on the ground gets one first, to the first
  target's altitude (at least the take-off altitude), as PX4 does with a mission without a take-off item.
- landing (MAV_CMD_NAV_LAND item or command, LAND mode, the end of RTL): a horizontal leg to the landing
  point (item lat/lon, or here) and then a descent at `land_speed` whose reference keeps going down through
  the ground (`LAND_DEPTH_M` below the start): the touchdown is found by the core's land detector
  (autopilot.kinds.multicopter.land_detector.LandDetector), which then disarms; the target is never "reached".
- return to launch: climb to `rtl_alt_m` above the launch point if lower, fly there, land.

Targets carry a kind ('takeoff', 'land', 'wp'): `current_kind` tells the core which phase it is in (PX4's
position set-point type, which EXTENDED_SYS_STATE.landed_state reports). Pure: no I/O, time passed in.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.guidance.limits import RAMP_BANDWIDTHS, MotionLimits
from autopilot.guidance.mission import MissionGuidance, _Target
from autopilot.guidance.mission_items import MissionItem
from common.geo import GeoOrigin

MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
LAND_DEPTH_M = 50.0  # the landing descent aims this far below its start (the land detector ends it)
LAND_RADIUS_M = 1e-3  # a landing target is never accepted by distance
QUAD_BANDWIDTH_RAD_S = 1.5  # quad_pid's (and stsmc's) x, y position bandwidth (autopilot.control.registry)


class AirGuidance(MissionGuidance):
    """MissionGuidance for a multicopter. Speeds m/s, accelerations m/s^2, altitudes m above home."""

    def __init__(
        self,
        origin: GeoOrigin,
        cruise_speed: float = 3.0,
        acceptance_radius: float = 1.0,
        max_accel: float = 1.5,
        yaw_rate: float = 1.0,
        item0_is_home: bool = False,
        takeoff_speed: float = 1.5,
        land_speed: float = 0.7,
        takeoff_alt_m: float = 2.5,
        rtl_alt_m: float = 10.0,
    ) -> None:
        """Defaults: PX4's MPC_TKO_SPEED 1.5 m/s, MPC_LAND_SPEED 0.7 m/s, MIS_TAKEOFF_ALT 2.5 m; cruise 3 m/s,
        1.5 m/s^2 peak acceleration, 1 rad/s peak yaw rate, RTL altitude 10 m (chosen for a test field); the
        shortest ramp 2 / 1.5 s from quad_pid's 1.5 rad/s position bandwidth (autopilot.guidance.limits)."""
        lim = MotionLimits(max_accel, RAMP_BANDWIDTHS / QUAD_BANDWIDTH_RAD_S, yaw_rate)
        super().__init__(origin, cruise_speed, acceptance_radius, item0_is_home=item0_is_home, limits=lim)
        self.takeoff_speed = float(takeoff_speed)
        self.land_speed = float(land_speed)
        self.takeoff_alt_m = float(takeoff_alt_m)
        self.rtl_alt_m = float(rtl_alt_m)
        self.launch_point = np.zeros(3)  # NED m: where the vehicle was armed (set by the core); RTL goes here

    # ------------------------------------------------------------------ target builders
    def _takeoff_target(self, seq: int, xy: np.ndarray, z: float) -> _Target:
        """Vertical climb over xy to NED z (m)."""
        pos = np.array([xy[0], xy[1], z])
        return _Target(seq, pos, math.nan, 0.0, self.takeoff_speed, None, kind="takeoff")

    def _land_targets(self, seq: int, xy: np.ndarray, z_from: float) -> list[_Target]:
        """Over the landing point at z_from (a synthetic target), then the descent (kind 'land')."""
        over = _Target(-1, np.array([xy[0], xy[1], z_from]), math.nan, 0.0, None, None)
        down = np.array([xy[0], xy[1], z_from + LAND_DEPTH_M])
        return [over, _Target(seq, down, math.nan, 0.0, self.land_speed, LAND_RADIUS_M, kind="land")]

    def _rtl_targets(self, seq: int, here: np.ndarray) -> list[_Target]:
        z = min(float(here[2]), float(self.launch_point[2]) - self.rtl_alt_m)
        climb = _Target(-1, np.array([here[0], here[1], z]), math.nan, 0.0, self.takeoff_speed, None)
        return [climb, *self._land_targets(seq, self.launch_point[:2], z)]

    def _special_targets(self, it: MissionItem, prev: np.ndarray, eta0: np.ndarray, speed) -> list | None:
        if it.command == MAV_CMD_NAV_TAKEOFF:
            pos = self._item_pos(it, prev)  # lat/lon ignored by PX4 for a multicopter take-off: climb here
            return [self._takeoff_target(it.seq, prev[:2], min(float(pos[2]), float(prev[2]) - 0.5))]
        if it.command == MAV_CMD_NAV_LAND:
            pos = self._item_pos(it, prev)
            return self._land_targets(it.seq, pos[:2], float(prev[2]))
        if it.command == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._rtl_targets(it.seq, prev)
        return None

    # ------------------------------------------------------------------ modes
    def takeoff(self, eta, alt_m: float | None = None) -> None:
        """Climb vertically from eta (6) to alt_m (m above the launch point; None = takeoff_alt_m), then
        hold there."""
        e = np.asarray(eta, dtype=float).reshape(-1)
        alt = self.takeoff_alt_m if alt_m is None else max(float(alt_m), 0.5)
        self._replace_plan([self._takeoff_target(-1, e[:2], float(self.launch_point[2]) - alt)], "takeoff")

    def land(self, eta) -> None:
        """Land where the vehicle is (eta, 6)."""
        e = np.asarray(eta, dtype=float).reshape(-1)
        self._replace_plan(self._land_targets(-1, e[:2], float(e[2]))[1:], "land")

    def return_to_launch(self, eta=None) -> None:
        """Climb to rtl_alt_m above the launch point if lower, fly over it, land (eta: the pose now)."""
        here = self._last_ref.eta_r[:3] if eta is None and self._last_ref is not None else np.asarray(eta)[:3]
        self._replace_plan(self._rtl_targets(-1, np.asarray(here, dtype=float)), "rtl")

    def prepend_takeoff(self, eta) -> None:
        """A mission starting on the ground: climb vertically first, to the altitude of the target about to
        be flown (at least takeoff_alt_m). No-op when that target is a take-off already."""
        if self.mode != "mission" or self._idx >= len(self._targets):
            return
        nxt = self._targets[self._idx]
        if nxt.kind == "takeoff":
            return
        e = np.asarray(eta, dtype=float).reshape(-1)
        z = float(self.launch_point[2]) - self.takeoff_alt_m
        if math.isfinite(nxt.pos[2]):
            z = min(z, float(nxt.pos[2]))
        self._targets.insert(self._idx, self._takeoff_target(-1, e[:2], z))
        self._restart()

    def complete_landing(self) -> int:
        """The land detector found the touchdown: the landing target counts as reached and the plan ends.
        Returns its mission seq (-1 for a LAND/RTL-mode landing)."""
        if self.current_kind != "land":
            return -1
        tg = self._targets[self._idx]
        if tg.seq >= 0:
            self._reached.append(tg.seq)
        self._actions.extend(tg.actions)
        self._idx = len(self._targets)
        self._phase = "done"
        return tg.seq
