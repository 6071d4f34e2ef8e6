"""Vehicle state machine: armed state, mode, pre-arm checks, home and mission progress.

The GCS face asks it to arm, disarm and change modes; the main loop reads it each step (armed, mode,
mission_current, mission_state, speed setpoint) and reports mission progress back. Every request returns
(ok, reason) and leaves the state unchanged when refused. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from autopilot.guidance.mission_items import MissionItem
from autopilot.types import Mode

FORCE_ARM_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that skips pre-arm checks (PX4 / ArduPilot)

# MISSION_STATE (MAVLink common)
MISSION_STATE_NO_MISSION = 1
MISSION_STATE_NOT_STARTED = 2
MISSION_STATE_ACTIVE = 3
MISSION_STATE_PAUSED = 4
MISSION_STATE_COMPLETE = 5

# MAV_STATE (HEARTBEAT system_status)
MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY = 3, 4, 5, 6

PreArmCheck = Callable[[], str | None]
"""A pre-arm check returns None when fine, else a one-line reason (e.g. 'no navigation fix')."""
MissionCheck = Callable[[list[MissionItem]], str | None]
"""A mission check returns None when the vehicle can fly the items, else a one-line reason (the core installs
one: a depth/pitch law cannot fly a horizontal mission)."""


@dataclass
class Home:
    """Home position: geodetic (deg, deg, m AMSL)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0


@dataclass
class Commander:
    """Armed/mode/mission state of the vehicle."""

    mode: Mode = Mode.MANUAL
    armed: bool = False
    home: Home | None = None
    mission: list[MissionItem] = field(default_factory=list)
    mission_current: int = 0
    mission_started: bool = False
    mission_complete: bool = False
    speed_setpoint: float | None = None  # m/s, from DO_CHANGE_SPEED; None = mission/default speed
    mission_version: int = 0  # bumped on every mission change so the loop can reload guidance
    pre_arm_checks: list[tuple[str, PreArmCheck]] = field(default_factory=list)
    mission_check: MissionCheck | None = None  # asked at upload (autopilot.gcs) and before MISSION mode
    modes_need_mission: frozenset[Mode] = frozenset({Mode.MISSION})
    modes_need_home: frozenset[Mode] = frozenset({Mode.RTL})
    # failsafe state (autopilot.failsafe.monitor): the mode a failsafe put the vehicle in (until the operator
    # picks a
    # mode), why, whether any failsafe trigger is active, and whether position modes are refused (no nav fix)
    failsafe_mode: Mode | None = None
    failsafe_reason: str = ""
    degraded: bool = False
    position_lost: bool = False
    modes_need_position: frozenset[Mode] = frozenset(
        {Mode.MISSION, Mode.GUIDED, Mode.RTL, Mode.HOLD, Mode.POSITION_HOLD, Mode.CIRCLE}
    )

    # --- arming -------------------------------------------------------------------------------------
    def add_pre_arm_check(self, name: str, check: PreArmCheck) -> None:
        self.pre_arm_checks.append((name, check))

    def failing_checks(self) -> list[str]:
        """Reasons of the failing pre-arm checks (a check that raises counts as failing)."""
        out = []
        for name, check in self.pre_arm_checks:
            try:
                reason = check()
            except Exception as exc:
                reason = f"{name} check error: {exc}"
            if reason:
                out.append(str(reason))
        return out

    def arm(self, force: bool = False) -> tuple[bool, str]:
        if self.armed:
            return True, "already armed"
        if not force:
            failing = self.failing_checks()
            if failing:
                return False, "Arming denied: " + "; ".join(failing)
        self.armed = True
        return True, "Armed" + (" (forced)" if force else "")

    def disarm(self, force: bool = False) -> tuple[bool, str]:
        self.armed = False
        self.failsafe_mode = None
        return True, "Disarmed"

    # --- modes --------------------------------------------------------------------------------------
    def check_mission(self, items: list[MissionItem]) -> str | None:
        """None when the vehicle can fly `items`, else the one-line reason (a failing check counts as one)."""
        if self.mission_check is None or not items:
            return None
        try:
            return self.mission_check(list(items))
        except Exception as exc:
            return f"mission check error: {exc}"

    def set_mode(self, mode: Mode) -> tuple[bool, str]:
        if mode in self.modes_need_mission and not self.mission:
            return False, f"{mode.value} denied: no mission"
        if mode is Mode.MISSION and self.mode is not Mode.MISSION:
            why = self.check_mission(self.mission)
            if why:
                return False, f"{mode.value} denied: {why}"
        if mode in self.modes_need_home and self.home is None:
            return False, f"{mode.value} denied: no home position"
        if mode in self.modes_need_position and self.position_lost:
            return False, f"{mode.value} denied: no position estimate (nav fix lost)"
        if mode is Mode.MISSION and self.mode is not Mode.MISSION:
            if self.mission_complete:
                self.mission_current = 0
                self.mission_complete = False
            self.mission_started = True
        self.mode = mode
        self.failsafe_mode = None  # the operator's choice ends a failsafe mode (ArduSub, PX4)
        return True, f"Mode {mode.value}"

    def failsafe_set_mode(self, mode: Mode, reason: str) -> bool:
        """A failsafe's mode change: no mission/home checks (SURFACE and the holds need neither). A hold never
        replaces a failsafe SURFACE. Returns True when the mode changed. It stays until the operator's next
        `set_mode` (or a disarm)."""
        if self.failsafe_mode is Mode.SURFACE and mode is not Mode.SURFACE:
            return False
        if self.mode is mode and self.failsafe_mode is mode:
            return False
        self.mode = mode
        self.failsafe_mode = mode
        self.failsafe_reason = str(reason)
        return True

    def system_state(self) -> int:
        """HEARTBEAT system_status (MAV_STATE): EMERGENCY while surfacing for a failsafe, CRITICAL while a
        failsafe trigger is active, else ACTIVE when armed, STANDBY when not."""
        if self.armed and self.failsafe_mode is Mode.SURFACE and self.mode is Mode.SURFACE:
            return MAV_STATE_EMERGENCY
        if self.degraded:
            return MAV_STATE_CRITICAL
        return MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    def start_mission(self, first: int | None = None, last: int | None = None) -> tuple[bool, str]:
        """MAV_CMD_MISSION_START: from item `first` (default: current) in MISSION mode."""
        if not self.mission:
            return False, "Mission start denied: no mission"
        if first is not None and not 0 <= first < len(self.mission):
            return False, f"Mission start denied: no item {first}"
        if first is not None:
            self.mission_current = first
        self.mission_complete = False
        ok, reason = self.set_mode(Mode.MISSION)
        self.mission_started = ok
        return ok, reason

    # --- mission ------------------------------------------------------------------------------------
    def replace_mission(self, items: list[MissionItem]) -> None:
        self.mission = list(items)
        self.mission_current = 0
        self.mission_started = False
        self.mission_complete = False
        self.mission_version += 1

    def set_mission_current(self, seq: int) -> tuple[bool, str]:
        if not 0 <= seq < max(len(self.mission), 1) or (not self.mission and seq != 0):
            return False, f"no mission item {seq}"
        self.mission_current = int(seq)
        self.mission_complete = False
        self.mission_version += 1
        return True, f"current item {seq}"

    def mission_state(self) -> int:
        if not self.mission:
            return MISSION_STATE_NO_MISSION
        if self.mission_complete:
            return MISSION_STATE_COMPLETE
        if not self.mission_started:
            return MISSION_STATE_NOT_STARTED
        return MISSION_STATE_ACTIVE if self.mode is Mode.MISSION else MISSION_STATE_PAUSED

    def set_speed(self, speed: float) -> tuple[bool, str]:
        if not math.isfinite(speed) or (speed <= 0 and speed != -1):
            return False, f"invalid speed {speed}"
        self.speed_setpoint = None if speed == -1 else float(speed)
        return True, "speed set"

    def set_home(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[bool, str]:
        if not (math.isfinite(lat_deg) and math.isfinite(lon_deg) and math.isfinite(alt_m)):
            return False, "home must be finite"
        if not (-90 <= lat_deg <= 90 and -180 <= lon_deg <= 180):
            return False, "home out of range"
        self.home = Home(lat_deg, lon_deg, alt_m)
        return True, "home set"
