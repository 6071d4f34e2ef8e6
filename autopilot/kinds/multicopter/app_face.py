"""The autopilot process's multicopter face: PX4 parameters, the take-off / land / payload commands and the
mission's release items, wired onto an AutopilotApp whose core is a MulticopterCore.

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
"""

from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.commander import FORCE_ARM_MAGIC
from autopilot.failsafe.multicopter import MulticopterFailsafe, MulticopterObservation
from autopilot.types import ACCEPTED, DENIED, UNSUPPORTED, CommandResult, Mode, ParamSpec

GRIPPER_ACTION_RELEASE, GRIPPER_ACTION_GRAB = 0, 1
SERVO_OPEN_PWM, SERVO_CLOSED_PWM = 1700.0, 1300.0


def register_params(app) -> None:
    """PX4 names MAVSDK reads and writes (action.set_takeoff_altitude, set_return_to_launch_altitude,
    set_maximum_speed) plus the release servo."""
    reg, g = app.gcs.params, app.core.guidance

    def attr(obj, name):
        return (lambda: float(getattr(obj, name))), (lambda v: setattr(obj, name, float(v)))

    specs = [
        (ParamSpec("MIS_TAKEOFF_ALT", g.takeoff_alt_m, 0.5, 100.0, "m", "take-off alt."), g, "takeoff_alt_m"),
        (ParamSpec("RTL_RETURN_ALT", g.rtl_alt_m, 0.5, 200.0, "m", "RTL alt. above home"), g, "rtl_alt_m"),
        (ParamSpec("MPC_LAND_SPEED", g.land_speed, 0.1, 3.0, "m/s", "landing speed"), g, "land_speed"),
        (ParamSpec("PLD_SERVO", app.release_servo, 1, 16, "", "release servo channel"), app, "release_servo"),
    ]  # fmt: skip
    for spec, obj, name in specs:
        get, set_ = attr(obj, name)
        reg.add(spec, getter=get, setter=set_)
    reg.add(
        ParamSpec("MPC_XY_CRUISE", app.core.guidance.cruise_speed, 0.1, 5.0, "m/s", "mission cruise speed"),
        getter=lambda: app.core.guidance.cruise_speed,
        setter=lambda v: app.core.guidance.set_speed(v),
    )
    fp = _failsafe(app).params
    acts = "0 off 1 warn 2 RTL 3 land"
    for spec, name in [
        (ParamSpec("NAV_DLL_ACT", fp.nav_dll_act, 0, 3, "", f"GCS loss: {acts}"), "nav_dll_act"),
        (ParamSpec("COM_DL_LOSS_T", fp.com_dl_loss_t, 1.0, 300.0, "s", "GCS loss timeout"), "com_dl_loss_t"),
        (ParamSpec("FS_BARO_ACT", fp.fs_baro_act, 0, 3, "", f"baro loss: {acts}"), "fs_baro_act"),
        (ParamSpec("COM_LOW_BAT_ACT", fp.com_low_bat_act, 0, 3, "", f"battery: {acts}"), "com_low_bat_act"),
        (ParamSpec("BAT_CRIT_V", fp.bat_crit_v, 0.0, 100.0, "V", "critical pack voltage"), "bat_crit_v"),
    ]:  # fmt: skip
        get, set_ = attr(fp, name)
        if name.endswith("_act"):
            set_ = (lambda n: lambda v: setattr(fp, n, round(v)))(name)
        reg.add(spec, getter=get, setter=set_)


def _failsafe(app) -> MulticopterFailsafe:
    fs = getattr(app, "mc_failsafe", None)
    if fs is None:
        fs = app.mc_failsafe = MulticopterFailsafe()
    return fs


def failsafe_step(app, t: float) -> None:
    """Feed the multicopter failsafe (autopilot.failsafe.multicopter) at loop time t and apply its decision:
    STATUSTEXTs (and the console), the degraded flag, RTL / LAND through Commander.failsafe_set_mode."""
    volt = None
    if app.esc_listener is not None:
        for idx in app.esc_indices:
            st = app.esc_listener.get(idx)
            if st is not None and st.voltage > 0:
                volt = float(st.voltage)
                break
    c = app.commander
    obs = MulticopterObservation(
        t=t,
        wall=time.monotonic(),
        armed=c.armed,
        in_air=not app.core.landed,
        gcs_last=app.gcs.gcs_heartbeat_t,
        pressure_last=app.sensor_last.get("pressure"),
        battery_v=volt,
    )
    d = _failsafe(app).update(obs)
    app.announce_failsafe(t, d.texts)
    c.degraded = bool(d.active)
    if d.mode is not None:
        c.failsafe_set_mode(d.mode, d.reason)


def _finite(*vals) -> bool:
    return all(isinstance(v, int | float) and math.isfinite(v) for v in vals)


def register_commands(app) -> None:
    """Take-off, land and release handlers on the app's GCS command handler."""
    handler, commander, core = app.gcs.commands, app.commander, app.core

    def takeoff(p: list) -> CommandResult:
        if not commander.armed:
            return CommandResult(DENIED, notice="Takeoff denied: arm first")
        alt = None
        if _finite(p[6]):
            home = commander.home.alt_m if commander.home else core.config.origin.alt_m
            alt = float(p[6]) - home
            if not 0.5 <= alt <= 500.0:
                return CommandResult(DENIED, notice=f"Takeoff denied: altitude {alt:.1f} m above home")
        core.request_takeoff(alt)
        ok, why = commander.set_mode(Mode.TAKEOFF)
        return CommandResult(ACCEPTED if ok else DENIED, notice=None if ok else why)

    def land(p: list) -> CommandResult:
        ok, why = commander.set_mode(Mode.LAND)
        return CommandResult(ACCEPTED if ok else DENIED, notice=None if ok else why)

    def gripper(p: list) -> CommandResult:
        if not _finite(p[1]) or p[1] not in (GRIPPER_ACTION_RELEASE, GRIPPER_ACTION_GRAB):
            return CommandResult(DENIED, notice="Gripper: param2 must be 0 (release) or 1 (grab)")
        if p[1] == GRIPPER_ACTION_GRAB:
            return CommandResult(
                DENIED, notice="Gripper: grab not supported (loads are put on on the ground)"
            )
        return _release_result(app)

    def servo(p: list) -> CommandResult:
        if not _finite(p[0], p[1]):
            return CommandResult(DENIED, notice="Set servo: servo and PWM must be finite")
        if round(p[0]) != round(app.release_servo):
            return CommandResult(UNSUPPORTED, notice=f"Set servo: servo {p[0]:g} is not mapped (PLD_SERVO)")
        if p[1] >= SERVO_OPEN_PWM:
            return _release_result(app)
        return CommandResult(ACCEPTED if p[1] <= SERVO_CLOSED_PWM else DENIED)

    def arm_disarm(p: list) -> CommandResult:
        forced = _finite(p[1]) and int(p[1]) == FORCE_ARM_MAGIC
        if _finite(p[0]) and p[0] == 0.0 and commander.armed and not core.landed and not forced:
            return CommandResult(DENIED, notice="Disarm denied: in air (land first, or force it)")
        return handler.builtin(M.MAV_CMD_COMPONENT_ARM_DISARM, p)

    handler.register(M.MAV_CMD_COMPONENT_ARM_DISARM, arm_disarm)
    handler.register(M.MAV_CMD_NAV_TAKEOFF, takeoff)
    handler.register(M.MAV_CMD_NAV_LAND, land)
    handler.register(M.MAV_CMD_DO_GRIPPER, gripper)
    handler.register(M.MAV_CMD_DO_SET_SERVO, servo)


def release(app) -> tuple[bool, str]:
    """Release the next payload now: (ok, one-line notice). Tells the controller (stsmc's notify_release)."""
    if app.payload is None:
        return False, "Release denied: no payload gripper (no CAN bus)"
    ok, text = app.payload.release()
    if ok and hasattr(app.core.controller, "notify_release"):
        app.core.controller.notify_release()
    return ok, text


def _release_result(app) -> CommandResult:
    ok, text = release(app)
    if ok:
        app.gcs.statustext(M.MAV_SEVERITY_INFO, text)
    return CommandResult(ACCEPTED if ok else DENIED, notice=None if ok else text)


def run_actions(app, actions: list) -> None:
    """Mission action items that came due (DO_GRIPPER, DO_SET_SERVO): a refusal is a STATUSTEXT, the mission
    goes on."""
    for it in actions:
        p = [it.param1, it.param2, it.param3, it.param4, 0.0, 0.0, 0.0]
        fn = app.gcs.commands.extra.get(int(it.command))
        if fn is None:
            res = CommandResult(UNSUPPORTED, notice="unsupported")
        else:
            res = fn(p)
        if res.notice:
            sev = M.MAV_SEVERITY_WARNING if res.result != ACCEPTED else M.MAV_SEVERITY_INFO
            app.gcs.statustext(sev, f"Mission item {it.seq}: {res.notice}")
