"""AutopilotCore: estimate -> guide -> control -> allocate, with no I/O and no clock.

The same core runs behind the HIL link (autopilot.app, real time or lockstep) and in-process for scenario
sweeps (no transport). Sensor samples go in through `on_imu`, `on_pressure`, `on_navfix`, `on_gps` with
their own timestamps (s); `step(t)` runs one control period at loop time `t` (s) and returns the normalised
thruster commands. The vehicle's modes, arming and mission live in the Commander (autopilot.commander),
which the GCS face changes; the core reads it every step.

Modes (autopilot.types.Mode) and what the core does in each while armed:
- MISSION: follow the mission (MissionGuidance); on completion the mission is marked complete and the
  vehicle holds its last point (PX4 goes to AUTO.LOITER).
- GUIDED (PX4 OFFBOARD, ArduSub GUIDED): follow the GCS's set-points (autopilot.guidance.offboard); the pose
at
  entry until the first one; a lost set-point stream switches to HOLD.
- HOLD, POSITION_HOLD, DEPTH_HOLD, STABILIZE, CIRCLE: hold the pose captured at mode entry
  (STABILIZE/DEPTH_HOLD hold depth and attitude; without pilot input holding the point too is the safe
  choice). MANUAL, ACRO: no pilot input source yet, so zero thrust.
- RTL: back to the launch point at the surface; SURFACE: straight up.
Disarmed: zero thrust, controller reset, references re-captured on arming.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from autopilot.allocation.base import Allocator
from autopilot.allocation.thrusters import ThrustAllocator
from autopilot.commander import Commander
from autopilot.control.base import Controller
from autopilot.control.registry import controlled_dofs, make_controller
from autopilot.estimation.navigation import NavigationEstimator
from autopilot.guidance.limits import controller_limits
from autopilot.guidance.mission import MissionGuidance, unflyable_reason
from autopilot.guidance.offboard import OffboardSetpoints
from autopilot.types import Mode, StepOutput
from common.checks import all_finite
from common.geo import DEFAULT_ORIGIN, GeoOrigin, declination_rad

HOLD_MODES = frozenset(
    {Mode.HOLD, Mode.POSITION_HOLD, Mode.DEPTH_HOLD, Mode.STABILIZE, Mode.GUIDED, Mode.CIRCLE}
)
# a tuple, not a set: `in` finds a member by identity, where a set hashes it through Enum's Python __hash__
ZERO_THRUST_MODES = (Mode.MANUAL, Mode.ACRO)


# Control loop rate (Hz) of each vehicle kind: 50 underwater, 250 for a multicopter (its controllers' h: 4 ms)
DEFAULT_RATE_HZ = {"underwater": 50.0, "multicopter": 250.0}


def default_rate_hz(kind: str) -> float:
    """The control loop rate (Hz) of a vehicle kind ('underwater' or 'multicopter')."""
    return DEFAULT_RATE_HZ[kind]


@dataclass
class CoreConfig:
    """Settings of the core. Rates in Hz, speeds in m/s, distances in m, density kg/m^3."""

    controller: str = "pid"
    loop_rate_hz: float = 50.0
    origin: GeoOrigin = DEFAULT_ORIGIN
    water_density: float = 997.0
    cruise_speed: float = 0.25  # seed 000's cruise speed
    acceptance_radius: float = 0.3
    item0_is_home: bool = False  # ArduPilot convention (mission item 0 = home); PX4: item 0 is a waypoint
    mag_declination_rad: float = field(default_factory=declination_rad)  # east of true north, at the home


class AutopilotCore:
    """The autopilot's pure pipeline. Owns estimator, guidance, controller and allocator."""

    def __init__(self, vehicle, commander: Commander | None = None, config: CoreConfig | None = None) -> None:
        self.vehicle = vehicle
        self.config = config or CoreConfig()
        self.commander = commander or Commander()
        self.period = 1.0 / float(self.config.loop_rate_hz)
        self.estimator = self._new_estimator()
        self.allocator: Allocator = self._new_allocator()
        self.guidance = self._new_guidance()
        self.offboard = (
            OffboardSetpoints()
        )  # GUIDED (PX4 OFFBOARD): the GCS set-points, autopilot.guidance.offboard
        self.controller: Controller = make_controller(self.config.controller, vehicle)
        self.commander.mission_check = self.mission_problem
        self.n_thrusters = self.allocator.n
        self._next_control_t: float | None = None
        self._next_ctrl_update_t = -math.inf
        self._tau = np.zeros(6)
        self._last_mode: Mode | None = None
        self._last_armed = False
        self._mission_version = -1
        self._hold_eta: np.ndarray | None = None
        self.last: StepOutput | None = None
        self.steps = 0
        self.axes = np.ones(6)  # failsafe degradation: 1 = this tau component is controlled (X Y Z K M N)
        self._hooks: tuple = (None, None, None)  # (controller, warnings, notify_saturation): _hooks_of

    # -- failsafe degradations (autopilot.failsafe.monitor)
    # ----------------------------------------------------
    def set_thrusters_enabled(self, mask) -> bool:
        """Allocate over the thrusters where mask is true (a lost ESC's column removed from the
        pseudo-inverse); True when the mask changed."""
        m = np.asarray(mask, dtype=bool).reshape(-1)
        if m.shape == self.allocator.enabled.shape and np.array_equal(m, self.allocator.enabled):
            return False
        self.allocator.set_enabled(m)
        return True

    def set_axes(self, axes) -> bool:
        """Keep only the tau components where axes is true (nav fix lost: no X/Y; IMU lost: Z only). A hold
        captured before is re-captured at the current estimate so the lost axes do not wind up. True when the
        axes changed."""
        a = np.asarray(axes, dtype=float).reshape(6)
        if np.array_equal(a, self.axes):
            return False
        self.axes = a
        if self._hold_eta is not None and self.commander.mode in HOLD_MODES:
            eta, _ = self.estimator.estimate()
            if np.all(np.isfinite(eta)):
                self._hold_eta = eta.copy()
                self.guidance.hold(eta)
        return True

    def mission_problem(self, items) -> str | None:
        """Why this controller cannot fly `items` (the Commander's mission check), or None."""
        return unflyable_reason(self.guidance, controlled_dofs(self.controller), self.controller.name, items)

    def _new_estimator(self) -> NavigationEstimator:
        return NavigationEstimator(
            water_density=self.config.water_density,
            origin=self.config.origin,
            mag_declination_rad=self.config.mag_declination_rad,
        )

    def _new_allocator(self) -> Allocator:
        return ThrustAllocator(self.vehicle)

    def _new_guidance(self) -> MissionGuidance:
        return MissionGuidance(
            self.config.origin,
            cruise_speed=self.config.cruise_speed,
            acceptance_radius=self.config.acceptance_radius,
            item0_is_home=self.config.item0_is_home,
            limits=controller_limits(self.vehicle, self.config.controller),
        )

    # -- configuration ------------------------------------------------------------------------------
    def set_controller(self, name: str) -> Controller:
        """Swap the controller (CTRL_TYPE). Raises ValueError (one line) for unknown names or a controller
        that does not fit this vehicle (e.g. a multicopter law on a submarine); the old one stays."""
        try:
            new = make_controller(name, self.vehicle)
        except ValueError:
            raise
        except Exception as exc:
            raise ValueError(
                f"controller {name!r} does not fit vehicle {self.vehicle.name!r}: {exc}"
            ) from None
        self.controller = new
        self.config.controller = name
        self._next_ctrl_update_t = -math.inf
        if getattr(self.vehicle, "kind", "underwater") == "underwater":  # limits follow the law
            self.guidance.limits = controller_limits(self.vehicle, name)  # from the next stop on
        return new

    # -- sensor inputs (timestamps in s, sim/sensor clock) ------------------------------------------------
    def on_imu(self, t: float, accel_frd, gyro_frd, mag_frd_gauss=None) -> None:
        self.estimator.update_imu(t, accel_frd, gyro_frd, mag_frd_gauss)

    def on_pressure(self, t: float, abs_pressure_pa: float) -> None:
        self.estimator.update_pressure(t, abs_pressure_pa)

    def on_imu_pressure(self, t: float, accel_frd, gyro_frd, mag_frd_gauss, abs_pressure_pa: float) -> bool:
        """on_imu then on_pressure of one instant in one estimator call where it can (True); False: nothing
        was done, make the two calls (autopilot.estimation.navigation.update_imu_pressure)."""
        return self.estimator.update_imu_pressure(t, accel_frd, gyro_frd, mag_frd_gauss, abs_pressure_pa)

    def on_imu_pressure_run(self, run, k: int, stop: int) -> int:
        """Instants k.. (< stop) of a SensorRun as on_imu_pressure each, as many as the estimator takes in
        one call; returns that count (autopilot.estimation.navigation.update_imu_pressure_run)."""
        return self.estimator.update_imu_pressure_run(run, k, stop)

    def on_navfix(self, t: float, pos_ned, vel_body, quat=None) -> None:
        self.estimator.update_navfix(t, pos_ned, vel_body, quat)

    def on_gps(self, t: float, lat_deg: float, lon_deg: float, alt_m: float, **kw) -> None:
        self.estimator.update_gps(t, lat_deg, lon_deg, alt_m, **kw)

    def on_range(self, t: float, range_m: float, sigma_m: float) -> None:
        self.estimator.update_range_down(t, range_m, sigma_m)

    # -- control ----------------------------------------------------------------------------------------
    def control_due(self, t: float) -> bool:
        """True when a control period starts at or before t (fixed grid from the first call, no drift)."""
        if self._next_control_t is None:
            self._next_control_t = t
        return t + 1e-9 >= self._next_control_t

    def control_step_may_be_due(self, t: float) -> bool:
        """What control_due(t) would say, without its side effect; True while the grid has not started (the
        first control_due starts it)."""
        nxt = self._next_control_t
        return nxt is None or t + 1e-9 >= nxt

    def _hooks_of(self, ctrl: Controller) -> tuple:
        """(ctrl, its `warnings` method or None, its `notify_saturation` or None): the optional hooks looked
        up once per controller object (set_controller or an assignment swaps it), not on every step."""
        hooks = self._hooks
        if hooks[0] is not ctrl:
            hooks = self._hooks = (
                ctrl,
                getattr(ctrl, "warnings", None),
                getattr(ctrl, "notify_saturation", None),
            )
        return hooks

    def step(self, t: float) -> StepOutput:
        """One control period at time t (s). Never raises for bad sensor data: it holds zero thrust."""
        if self._next_control_t is None:
            self._next_control_t = t
        # advance the grid past t (skip missed periods rather than bursting)
        while self._next_control_t <= t + 1e-9:
            self._next_control_t += self.period
        self.steps += 1
        eta, nu = self.estimator.estimate()  # fresh flat float64 arrays of 6
        finite = all_finite(eta) and all_finite(nu)
        cmd = self.commander
        if cmd.mission_version != self._mission_version:
            self._sync_mission(eta)
        if not finite:
            out = StepOutput(t, np.zeros(self.n_thrusters), np.zeros(6), 1.0, eta, nu, None)
            self.last = out
            return out
        mode = cmd.mode
        armed = cmd.armed
        if armed != self._last_armed or mode != self._last_mode:
            self._on_mode_change(t, eta, mode, armed)
            self._last_mode, self._last_armed = mode, armed
        if not armed or mode in ZERO_THRUST_MODES:
            out = StepOutput(t, np.zeros(self.n_thrusters), np.zeros(6), 1.0, eta, nu, None)
            self.last = out
            return out
        if cmd.speed_setpoint is not None and cmd.speed_setpoint != self.guidance.cruise_speed:
            try:
                self.guidance.set_speed(cmd.speed_setpoint)
            except ValueError:
                cmd.speed_setpoint = None
        offboard_notice = None
        if mode is Mode.GUIDED:
            ref = self.offboard.reference(t, eta)
            if self.offboard.lost:  # set-point stream lost: hold here (PX4's offboard-loss failsafe)
                cmd.set_mode(Mode.HOLD)
                offboard_notice = f"offboard set-points lost for {self.offboard.timeout_s:g} s: holding"
        else:
            ref = self.guidance.reference(t, eta)
        reached = self.guidance.pop_reached()
        finished = False
        if mode is Mode.MISSION:
            if reached:
                cmd.mission_current = min(max(reached) + 1, max(len(cmd.mission) - 1, 0))
            else:
                cur = self.guidance.current_seq
                if cur >= 0:
                    cmd.mission_current = cur
            if self.guidance.finished and not cmd.mission_complete:
                cmd.mission_complete = True
                finished = True
        ran = False
        ctrl, warn, notify = self._hooks_of(self.controller)
        if t + 1e-9 >= self._next_ctrl_update_t:
            tau = np.asarray(ctrl.update(t, eta, nu, ref), dtype=float)  # the controller's own array
            if not all_finite(tau):
                tau = np.zeros(6)
                ctrl.reset()
            self._tau = tau
            h = float(getattr(ctrl, "h", self.period) or self.period)
            self._next_ctrl_update_t = (
                t if self._next_ctrl_update_t == -math.inf else self._next_ctrl_update_t
            ) + h
            if self._next_ctrl_update_t <= t:
                self._next_ctrl_update_t = t + h
            ran = True
        warnings = list(warn()) if ran and warn is not None else []
        commands, scale = self.allocator.tau_to_commands(self._tau, self.axes)
        if notify is not None:
            notify(scale)
        actions = self.guidance.pop_actions()
        out = StepOutput(
            t, commands, self._tau.copy(), scale, eta, nu, ref, reached, finished, ran, warnings, actions
        )
        if offboard_notice:
            out.notices.append(offboard_notice)
        self.last = out
        return out

    def _sync_mission(self, eta: np.ndarray) -> None:
        cmd = self.commander
        if cmd.mission_version == self._mission_version:
            return
        self._mission_version = cmd.mission_version
        if not np.all(np.isfinite(eta)):
            return
        try:
            self.guidance.load(cmd.mission, eta)
            if cmd.mission_current:
                self.guidance.set_current(cmd.mission_current)
        except ValueError:
            # the mission protocol validated the items; if guidance still refuses, keep holding
            self.guidance = self._new_guidance()
        if cmd.mode is not Mode.MISSION:
            self.guidance.hold(self._hold_eta if self._hold_eta is not None else eta)

    def _on_mode_change(self, t: float, eta: np.ndarray, mode: Mode, armed: bool) -> None:
        if armed and not self._last_armed:
            self.controller.reset()
            self._next_ctrl_update_t = -math.inf
        g = self.guidance
        if mode is Mode.GUIDED:
            self.offboard.engage(t, eta)
        else:
            self.offboard.disengage()
        if mode is Mode.MISSION:
            if self._last_mode is not Mode.MISSION:
                if not self.commander.mission_started or self.commander.mission_current == 0:
                    g.load(self.commander.mission, eta)
                    if self.commander.mission_current:
                        g.set_current(self.commander.mission_current)
                else:
                    g.resume()
        elif mode is Mode.RTL:
            g.return_to_launch()
        elif mode is Mode.SURFACE:
            g.surface()
        else:
            self._hold_eta = eta.copy()
            g.hold(eta)
