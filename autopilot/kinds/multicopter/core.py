"""MulticopterCore: AutopilotCore for a multicopter (vehicle file kind = "multicopter"), PX4 behaviour.

The pipeline of AutopilotCore with the air pieces: AirNavigationEstimator (barometer + GPS + IMU),
AirGuidance (take-off, landing, RTL), the rotor mixer as allocator
(autopilot.allocation.quad_mixer.MixerAllocator) and
the flight phases PX4 has:

- armed on the ground (landed) in any mode but TAKEOFF or an unfinished MISSION: rotors at idle
  (IDLE_COMMAND), controller held in reset; after `DISARM_PREFLIGHT_S` of that, disarm (PX4
  COM_DISARM_PRFLT). Arming records the launch point and the home position.
- TAKEOFF: vertical climb to the requested altitude (MAV_CMD_NAV_TAKEOFF param7, AMSL) or MIS_TAKEOFF_ALT,
  then HOLD (PX4 goes to AUTO.LOITER). MISSION started on the ground climbs first (AirGuidance).
- liftoff: the estimate rises 0.3 m above the launch point.
- LAND, RTL's last phase, a NAV_LAND item: the descent runs until the LandDetector sees the touchdown; then
  the vehicle disarms (PX4's auto-disarm on landing) and a NAV_LAND item counts as reached (the mission is
  complete if it was the last one).
- `landed_state` follows PX4's EXTENDED_SYS_STATE: ON_GROUND while landed, TAKEOFF / LANDING while flying a
  take-off / landing target, IN_AIR otherwise.

No I/O, no clock: times come with step(t) (s).
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.allocation.quad_mixer import MixerAllocator
from autopilot.commander import Commander
from autopilot.core import AutopilotCore, CoreConfig
from autopilot.estimation.air import AirNavigationEstimator
from autopilot.guidance.air import AirGuidance
from autopilot.kinds.multicopter.land_detector import (
    IDLE_COMMAND,
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    LANDED_TAKEOFF,
    LandDetector,
)
from autopilot.types import Mode, StepOutput

LIFTOFF_M = 0.3  # m above the launch point: airborne
WARNING_REPEAT_S = 5.0  # the same controller warning at most this often (s)
DISARM_PREFLIGHT_S = 10.0  # armed on the ground without taking off: disarm after this long (s)


class MulticopterCore(AutopilotCore):
    """AutopilotCore for a vehicles.multicopter.MulticopterModel (see the module docstring)."""

    def __init__(self, vehicle, commander: Commander | None = None, config: CoreConfig | None = None) -> None:
        super().__init__(vehicle, commander, config)
        self.land_detector = LandDetector()
        self.landed = True
        self.landed_state = LANDED_ON_GROUND
        self._ground_z = 0.0
        self._idle_since: float | None = None
        self._takeoff_alt: float | None = None  # m above home, from the last NAV_TAKEOFF command
        self.events: list[str] = []  # one-line notices for the GCS (STATUSTEXT), drained by the caller
        self._warned: dict[str, float] = {}  # controller warning -> when last passed on (s)

    def _new_estimator(self) -> AirNavigationEstimator:
        c = self.config
        return AirNavigationEstimator(origin=c.origin, mag_declination_rad=c.mag_declination_rad)

    def _new_allocator(self) -> MixerAllocator:
        return MixerAllocator(self.vehicle)

    def _new_guidance(self) -> AirGuidance:
        g = AirGuidance(self.config.origin, item0_is_home=self.config.item0_is_home)
        old = getattr(self, "guidance", None)
        if old is not None:  # keep the tunables (params) across a reload
            for k in ("cruise_speed", "acceptance_radius", "takeoff_alt_m", "rtl_alt_m", "land_speed"):
                setattr(g, k, getattr(old, k))
        return g

    # -- requests from the GCS face -------------------------------------------------------------------
    def request_takeoff(self, alt_m: float | None) -> None:
        """MAV_CMD_NAV_TAKEOFF: climb to alt_m (m above home; None: MIS_TAKEOFF_ALT) in TAKEOFF mode (the
        caller sets the mode). Re-plans even when already in TAKEOFF."""
        self._takeoff_alt = alt_m
        self._last_mode = None

    # -- step -----------------------------------------------------------------------------------------
    def step(self, t: float) -> StepOutput:
        cmd = self.commander
        out = super().step(t)
        if hasattr(self.controller, "pop_status"):
            out.warnings += list(self.controller.pop_status())
        out.warnings = [w for w in out.warnings if self._new_warning(t, w)]
        if not np.all(np.isfinite(out.eta)):
            return out
        if not cmd.armed:
            self.landed, self.landed_state, self._idle_since = True, LANDED_ON_GROUND, None
            self.land_detector.reset()
            return out
        if hasattr(self.controller, "rotor_momentum"):
            self.controller.rotor_momentum = self.allocator.rotor_momentum()
        g, eta = self.guidance, out.eta
        kind = g.current_kind
        vel = self.estimator.ned_velocity()
        climbing = cmd.mode is Mode.TAKEOFF or (cmd.mode is Mode.MISSION and kind not in (None, "land"))
        if self.landed and climbing and (eta[2] < self._ground_z - LIFTOFF_M):
            self.landed = False
        if self.landed and not climbing:
            self._idle(t, out)
        elif self.landed:
            self._idle_since = None
        elif kind == "land" and out.ref is not None:
            if self.land_detector.update(t, vel, float(eta[2]), float(out.ref.eta_r[2])):
                self._touchdown(out)
        else:
            self.land_detector.reset()
        if cmd.armed and cmd.mode is Mode.TAKEOFF and g.finished:
            cmd.set_mode(Mode.HOLD)  # PX4: AUTO.TAKEOFF -> AUTO.LOITER at the take-off altitude
        kind = g.current_kind
        if self.landed:
            self.landed_state = LANDED_ON_GROUND
        else:
            self.landed_state = {"takeoff": LANDED_TAKEOFF, "land": LANDED_LANDING}.get(kind, LANDED_IN_AIR)
        if hasattr(self.controller, "rotor_thrusts") and len(out.commands) == self.allocator.n:
            self.controller.rotor_thrusts = self.allocator.thrusts_of(out.commands)  # what goes to the ESCs
        return out

    def _new_warning(self, t: float, text: str) -> bool:
        """False for a text already passed on less than WARNING_REPEAT_S ago (a clamp held for seconds
        would otherwise flood the GCS with one STATUSTEXT per step)."""
        last = self._warned.get(text)
        if last is not None and t - last < WARNING_REPEAT_S:
            return False
        self._warned[text] = t
        return True

    def _idle(self, t: float, out: StepOutput) -> None:
        """Armed on the ground: idle spin, controller reset, disarm after DISARM_PREFLIGHT_S."""
        out.commands = np.full(self.n_thrusters, IDLE_COMMAND)
        out.tau = np.zeros(6)
        self.controller.reset()
        self._next_ctrl_update_t = -math.inf
        if self._idle_since is None:
            self._idle_since = t
        elif t - self._idle_since >= DISARM_PREFLIGHT_S:
            self.commander.disarm()
            self.events.append(f"Disarmed: {DISARM_PREFLIGHT_S:g} s on the ground without take-off")
            out.commands = np.zeros(self.n_thrusters)

    def _touchdown(self, out: StepOutput) -> None:
        cmd = self.commander
        seq = self.guidance.complete_landing()
        out.actions += self.guidance.pop_actions()
        cmd.disarm()
        self.landed, self._idle_since = True, None
        self.land_detector.reset()
        out.commands = np.zeros(self.n_thrusters)
        self.events.append("Landing detected, disarmed")
        if cmd.mode is Mode.MISSION and seq >= 0:
            out.reached.append(seq)
            cmd.mission_current = seq
            if self.guidance.finished and not cmd.mission_complete:
                cmd.mission_complete = True
                out.finished = True

    def _on_mode_change(self, t: float, eta: np.ndarray, mode: Mode, armed: bool) -> None:
        if armed and not self._last_armed:  # arming: launch point and home here
            self._ground_z = float(eta[2])
            self.landed, self._idle_since = True, None
            self.guidance.launch_point = eta[:3].copy()
            lat, lon, alt = self.config.origin.to_geodetic(float(eta[0]), float(eta[1]), float(eta[2]))
            self.commander.set_home(lat, lon, alt)
        super()._on_mode_change(t, eta, mode, armed)
        g = self.guidance
        if mode is Mode.TAKEOFF:
            g.takeoff(eta, self._takeoff_alt)
        elif mode is Mode.LAND:
            g.land(eta)
        elif mode is Mode.MISSION and self.landed:
            g.prepend_takeoff(eta)
