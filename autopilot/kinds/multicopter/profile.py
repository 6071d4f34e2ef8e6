"""The multicopter kind (vehicle file kind = "multicopter"), PX4 behaviour: MulticopterCore, the multicopter
failsafes (autopilot.failsafe.multicopter: GCS, barometer and battery loss -> RTL / LAND), PX4 parameters,
the take-off / land / payload commands and the mission's release items.

Commands (COMMAND_LONG / COMMAND_INT, one COMMAND_ACK each, as PX4 answers them):
- MAV_CMD_COMPONENT_ARM_DISARM: disarming in the air is DENIED unless forced (param2 21196), as PX4.
- MAV_CMD_NAV_TAKEOFF: armed only; param7 = altitude AMSL (m; NaN = MIS_TAKEOFF_ALT above the launch
  point, what MAVSDK's action.takeoff sends) -> TAKEOFF mode.
- MAV_CMD_NAV_LAND: LAND mode (param4 yaw ignored, MAVSDK's action.land). MAV_CMD_NAV_RETURN_TO_LAUNCH and
  DO_SET_MODE AUTO.RTL stay with the generic handler (RTL mode: climb, fly home, land, disarm).
- MAV_CMD_DO_GRIPPER: param2 = GRIPPER_ACTION_RELEASE (0) releases the next payload; GRAB (1) is refused.
- MAV_CMD_DO_SET_SERVO: servo PLD_SERVO with PWM >= 1700 us releases the next payload, <= 1300 us is the
  closed position (accepted, nothing to do); other servos: UNSUPPORTED.
A release with no payload left (or no CAN bus) answers DENIED with a STATUSTEXT; as a mission item the
refusal is a STATUSTEXT and the mission goes on.

The underwater FailsafeMonitor is kept for its parameters (FS_*, FENCE_*, on the GCS face of both kinds) and
the SYS_STATUS bits its (never updated) decision reports; the multicopter's own failsafe steers.
"""

from __future__ import annotations

import math
import time

import numpy as np

from autopilot.commander import FORCE_ARM_MAGIC
from autopilot.failsafe.monitor import Decision, FailsafeMonitor
from autopilot.failsafe.multicopter import MulticopterFailsafe, MulticopterObservation
from autopilot.guidance.mission import MAV_CMD_DO_GRIPPER, MAV_CMD_DO_SET_SERVO
from autopilot.kinds.multicopter.core import MulticopterCore
from autopilot.kinds.multicopter.payload import CanPayloadRelease
from autopilot.kinds.profile import (
    ACCEPTED,
    DENIED,
    MAV_SEVERITY_INFO,
    MAV_SEVERITY_WARNING,
    UNSUPPORTED,
    KindParts,
    LoopFacts,
    announce,
)
from autopilot.kinds.underwater import health_check
from autopilot.types import Mode, ParamSpec

# MAVLink ids (common.xml)
MAV_TYPE_QUADROTOR = 2
MAV_CMD_NAV_LAND, MAV_CMD_NAV_TAKEOFF, MAV_CMD_COMPONENT_ARM_DISARM = 21, 22, 400
GRIPPER_ACTION_RELEASE, GRIPPER_ACTION_GRAB = 0, 1
SERVO_OPEN_PWM, SERVO_CLOSED_PWM = 1700.0, 1300.0
DEFAULT_RELEASE_SERVO = 9.0  # PLD_SERVO


def _finite(*vals) -> bool:
    return all(isinstance(v, int | float) and math.isfinite(v) for v in vals)


def _attr(obj, name):
    return (lambda: float(getattr(obj, name))), (lambda v: setattr(obj, name, float(v)))


class MulticopterProfile:
    """KindProfile of a multicopter (autopilot.kinds.profile); see the module docstring."""

    kind = "multicopter"
    core_class = MulticopterCore
    mav_type = MAV_TYPE_QUADROTOR
    position_source = "gps"

    def __init__(self, parts: KindParts) -> None:
        self.parts = parts
        self.core = parts.core
        self.commander = parts.commander
        self.monitor = FailsafeMonitor(b_matrix=None, n_thrusters=len(parts.vehicle.rotors))
        self.decision = Decision(thrusters=np.ones(self.monitor.n, dtype=bool))
        self.failsafe = MulticopterFailsafe()
        self.release_servo = DEFAULT_RELEASE_SERVO
        self.payload = (
            None if parts.can_port is None else CanPayloadRelease(parts.can_port, len(parts.vehicle.payloads))
        )

    # -- parameters --------------------------------------------------------------------------------
    def kind_params(self) -> list:
        """PX4 names MAVSDK reads and writes (action.set_takeoff_altitude, set_return_to_launch_altitude,
        set_maximum_speed), the release servo and the multicopter failsafes'."""
        g, P = self.core.guidance, ParamSpec
        out = []
        specs = [
            (P("MIS_TAKEOFF_ALT", g.takeoff_alt_m, 0.5, 100.0, "m", "take-off alt."), g, "takeoff_alt_m"),
            (P("RTL_RETURN_ALT", g.rtl_alt_m, 0.5, 200.0, "m", "RTL alt. above home"), g, "rtl_alt_m"),
            (P("MPC_LAND_SPEED", g.land_speed, 0.1, 3.0, "m/s", "landing speed"), g, "land_speed"),
            (P("PLD_SERVO", self.release_servo, 1, 16, "", "release servo channel"), self, "release_servo"),
        ]  # fmt: skip
        for spec, obj, name in specs:
            out.append((spec, *_attr(obj, name)))
        core = self.core
        out.append(
            (
                ParamSpec("MPC_XY_CRUISE", g.cruise_speed, 0.1, 5.0, "m/s", "mission cruise speed"),
                lambda: core.guidance.cruise_speed,
                lambda v: core.guidance.set_speed(v),
            )
        )
        fp = self.failsafe.params
        acts = "0 off 1 warn 2 RTL 3 land"
        for spec, name in [
            (P("NAV_DLL_ACT", fp.nav_dll_act, 0, 3, "", f"GCS loss: {acts}"), "nav_dll_act"),
            (P("COM_DL_LOSS_T", fp.com_dl_loss_t, 1.0, 300.0, "s", "GCS loss timeout"), "com_dl_loss_t"),
            (P("FS_BARO_ACT", fp.fs_baro_act, 0, 3, "", f"baro loss: {acts}"), "fs_baro_act"),
            (P("COM_LOW_BAT_ACT", fp.com_low_bat_act, 0, 3, "", f"battery: {acts}"), "com_low_bat_act"),
            (P("BAT_CRIT_V", fp.bat_crit_v, 0.0, 100.0, "V", "critical pack voltage"), "bat_crit_v"),
        ]:  # fmt: skip
            get, set_ = _attr(fp, name)
            if name.endswith("_act"):
                set_ = (lambda n: lambda v: setattr(fp, n, round(v)))(name)
            out.append((spec, get, set_))
        return out

    def pre_arm_checks(self, leak) -> list:
        est = self.core.estimator
        return [
            ("imu", health_check(est, "imu", "IMU data")),
            ("pressure", health_check(est, "pressure", "pressure sensor data")),
            ("gps", health_check(est, "gps", "GPS fix")),
            ("leak", lambda: "leak detected" if leak() else None),
        ]

    def gps_kwargs(self, sample) -> dict:
        return sample.accuracy_kwargs()

    # -- commands ----------------------------------------------------------------------------------
    def commands(self) -> dict:
        """Take-off, land, release and the in-air disarm guard (KindCommand each)."""
        return {
            MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            MAV_CMD_NAV_TAKEOFF: self._takeoff,
            MAV_CMD_NAV_LAND: self._land,
            MAV_CMD_DO_GRIPPER: self._gripper,
            MAV_CMD_DO_SET_SERVO: self._servo,
        }

    def _takeoff(self, p: list) -> tuple[int, str | None]:
        commander, core = self.commander, self.core
        if not commander.armed:
            return DENIED, "Takeoff denied: arm first"
        alt = None
        if _finite(p[6]):
            home = commander.home.alt_m if commander.home else core.config.origin.alt_m
            alt = float(p[6]) - home
            if not 0.5 <= alt <= 500.0:
                return DENIED, f"Takeoff denied: altitude {alt:.1f} m above home"
        core.request_takeoff(alt)
        ok, why = commander.set_mode(Mode.TAKEOFF)
        return (ACCEPTED, None) if ok else (DENIED, why)

    def _land(self, p: list) -> tuple[int, str | None]:
        ok, why = self.commander.set_mode(Mode.LAND)
        return (ACCEPTED, None) if ok else (DENIED, why)

    def _gripper(self, p: list) -> tuple[int, str | None]:
        if not _finite(p[1]) or p[1] not in (GRIPPER_ACTION_RELEASE, GRIPPER_ACTION_GRAB):
            return DENIED, "Gripper: param2 must be 0 (release) or 1 (grab)"
        if p[1] == GRIPPER_ACTION_GRAB:
            return DENIED, "Gripper: grab not supported (loads are put on on the ground)"
        return self._release_result()

    def _servo(self, p: list) -> tuple[int, str | None]:
        if not _finite(p[0], p[1]):
            return DENIED, "Set servo: servo and PWM must be finite"
        if round(p[0]) != round(self.release_servo):
            return UNSUPPORTED, f"Set servo: servo {p[0]:g} is not mapped (PLD_SERVO)"
        if p[1] >= SERVO_OPEN_PWM:
            return self._release_result()
        return (ACCEPTED if p[1] <= SERVO_CLOSED_PWM else DENIED), None

    def _arm_disarm(self, p: list) -> tuple[int, str | None] | None:
        """Disarming in the air is refused unless forced; the rest is the generic handler's (None)."""
        forced = _finite(p[1]) and int(p[1]) == FORCE_ARM_MAGIC
        if _finite(p[0]) and p[0] == 0.0 and self.commander.armed and not self.core.landed and not forced:
            return DENIED, "Disarm denied: in air (land first, or force it)"
        return None

    def release(self) -> tuple[bool, str]:
        """Release the next payload now: (ok, one-line notice). Tells the controller (stsmc's
        notify_release)."""
        if self.payload is None:
            return False, "Release denied: no payload gripper (no CAN bus)"
        ok, text = self.payload.release()
        if ok and hasattr(self.core.controller, "notify_release"):
            self.core.controller.notify_release()
        return ok, text

    def _release_result(self) -> tuple[int, str | None]:
        ok, text = self.release()
        if ok:
            self.parts.statustext(MAV_SEVERITY_INFO, text)
        return (ACCEPTED, None) if ok else (DENIED, text)

    def run_actions(self, actions: list) -> None:
        """Mission action items that came due (guidance.mission.ACTION_COMMANDS: DO_GRIPPER, DO_SET_SERVO): a
        refusal is a STATUSTEXT, the mission goes on."""
        table = self.commands()
        for it in actions:
            p = [it.param1, it.param2, it.param3, it.param4, 0.0, 0.0, 0.0]
            fn = table.get(int(it.command))
            result, notice = (UNSUPPORTED, "unsupported") if fn is None else fn(p)
            if notice:
                sev = MAV_SEVERITY_WARNING if result != ACCEPTED else MAV_SEVERITY_INFO
                self.parts.statustext(sev, f"Mission item {it.seq}: {notice}")

    # -- the loop's hooks --------------------------------------------------------------------------
    def failsafe_step(self, t: float, facts: LoopFacts) -> None:
        """Feed the multicopter failsafe at loop time t and apply its decision: STATUSTEXTs (and the console),
        the degraded flag, RTL / LAND through Commander.failsafe_set_mode."""
        esc = self.parts.esc
        c = self.commander
        obs = MulticopterObservation(
            t=t,
            wall=time.monotonic(),
            armed=c.armed,
            in_air=not self.core.landed,
            gcs_last=facts.gcs_last,
            pressure_last=facts.sensor_last.get("pressure"),
            battery_v=None if esc is None else esc.battery_voltage(),
        )
        d = self.failsafe.update(obs)
        announce(self.parts.statustext, t, d.texts)
        c.degraded = bool(d.active)
        if d.mode is not None:
            c.failsafe_set_mode(d.mode, d.reason)

    def after_step(self, step) -> None:
        self.run_actions(step.actions)
        events = self.core.events
        while events:
            self.parts.statustext(MAV_SEVERITY_INFO, events.pop(0))

    def telemetry(self, tele: dict) -> dict:
        if self.payload is not None:  # payloads released, as the gripper reports (-1: not heard yet)
            rel = self.payload.counter.reported
            tele["pld_rel"] = float(-1 if rel is None else rel)
        return tele

    def landed_state(self) -> int:
        return self.core.landed_state
