"""Vehicle state machine: armed state, mode, pre-arm checks, home and mission progress.

The GCS face asks it to arm, disarm and change modes; the main loop reads it each step (armed, mode,
mission_current, mission_state, speed setpoint) and reports mission progress back. Every request returns
(ok, reason) and leaves the state unchanged when refused. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from autopilot.gcs.personality import Mode
from autopilot.mission_items import MissionItem

FORCE_ARM_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that skips pre-arm checks (PX4 / ArduPilot)

# MISSION_STATE (MAVLink common)
MISSION_STATE_NO_MISSION = 1
MISSION_STATE_NOT_STARTED = 2
MISSION_STATE_ACTIVE = 3
MISSION_STATE_PAUSED = 4
MISSION_STATE_COMPLETE = 5

PreArmCheck = Callable[[], str | None]
"""A pre-arm check returns None when fine, else a one-line reason (e.g. 'no navigation fix')."""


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
    modes_need_mission: frozenset[Mode] = frozenset({Mode.MISSION})
    modes_need_home: frozenset[Mode] = frozenset({Mode.RTL})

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
        return True, "Disarmed"

    # --- modes --------------------------------------------------------------------------------------
    def set_mode(self, mode: Mode) -> tuple[bool, str]:
        if mode in self.modes_need_mission and not self.mission:
            return False, f"{mode.value} denied: no mission"
        if mode in self.modes_need_home and self.home is None:
            return False, f"{mode.value} denied: no home position"
        if mode is Mode.MISSION and self.mode is not Mode.MISSION:
            if self.mission_complete:
                self.mission_current = 0
                self.mission_complete = False
            self.mission_started = True
        self.mode = mode
        return True, f"Mode {mode.value}"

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
