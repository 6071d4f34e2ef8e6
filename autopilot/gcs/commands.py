"""MAVLink command micro-service (vehicle side): COMMAND_LONG / COMMAND_INT -> state change + COMMAND_ACK.

Every command gets exactly one COMMAND_ACK. Unused params may be NaN; a NaN or out-of-range value in a used
param answers MAV_RESULT_DENIED and changes nothing. Unknown commands answer MAV_RESULT_UNSUPPORTED.
Pure: the handler returns the messages to send and one-line notices for STATUSTEXT.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.commander import FORCE_ARM_MAGIC, Commander
from autopilot.gcs.personality import Personality
from autopilot.gcs.telemetry import StreamScheduler
from autopilot.types import ACCEPTED, DENIED, FAILED, UNSUPPORTED, CommandResult, Mode

M = mavlink
CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
)
FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 255  # 0.1.0 release (FIRMWARE_VERSION_TYPE_OFFICIAL)


def _finite(*vals: float) -> bool:
    return all(isinstance(v, int | float) and math.isfinite(v) for v in vals)


class CommandHandler:
    """Executes commands against a Commander. `request_message(msg_id)` returns the messages answering a
    MAV_CMD_REQUEST_MESSAGE (None if that message cannot be produced)."""

    def __init__(
        self,
        commander: Commander,
        personality: Personality,
        scheduler: StreamScheduler,
        request_message: Callable[[int], list | None],
    ) -> None:
        self.commander = commander
        self.personality = personality
        self.scheduler = scheduler
        self.request_message = request_message
        self.counts: dict[int, int] = {}
        self.extra: dict[int, Callable[[list], CommandResult]] = {}

    def register(self, cmd: int, handler: Callable[[list], CommandResult]) -> None:
        """Answer MAV_CMD `cmd` with handler(params) (7 params: COMMAND_LONG param1..7, or COMMAND_INT
        param1..4, x, y, z); used for the vehicle-kind commands (take-off, land, payload release)."""
        self.extra[int(cmd)] = handler

    def handle(self, msg) -> tuple[list, str | None]:
        """Answer a COMMAND_LONG or COMMAND_INT: ([COMMAND_ACK, ...extra messages], notice or None)."""
        cmd = int(msg.command)
        self.counts[cmd] = self.counts.get(cmd, 0) + 1
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            p += [msg.x, msg.y, msg.z]  # x/y int (degE7 for global frames), z float
            is_int = True
        else:
            p += [msg.param5, msg.param6, msg.param7]
            is_int = False
        try:
            res = self._dispatch(cmd, p, is_int)
        except Exception as exc:  # a bug in one command must never kill the loop
            res = CommandResult(FAILED, notice=f"cmd {cmd} failed: {exc}")
        ack = M.MAVLink_command_ack_message(
            cmd, res.result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        return [ack, *res.messages], res.notice

    # --- dispatch ------------------------------------------------------------------------------------
    def _dispatch(self, cmd: int, p: list, is_int: bool) -> CommandResult:
        if cmd in self.extra:
            return self.extra[cmd](p)
        return self.builtin(cmd, p, is_int)

    def builtin(self, cmd: int, p: list, is_int: bool = False) -> CommandResult:
        """The vehicle-independent handling of `cmd` (a registered handler may fall back on it)."""
        c = self.commander
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if not _finite(p[0]) or p[0] not in (0.0, 1.0):
                return CommandResult(DENIED, notice="Arm: param1 must be 0 or 1")
            force = _finite(p[1]) and int(p[1]) == FORCE_ARM_MAGIC
            ok, why = c.arm(force) if p[0] == 1.0 else c.disarm(force)
            return CommandResult(ACCEPTED if ok else DENIED, notice=why if not ok or force else None)
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if not _finite(p[0]) or not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return CommandResult(DENIED, notice="Set mode: custom mode flag missing")
            mode = self.personality.decode_command(p[1], p[2])
            return self._set_mode(mode)
        if cmd == M.MAV_CMD_MISSION_START:
            first = None
            if _finite(p[0]) and p[0] != 0:
                if p[0] < 0 or not float(p[0]).is_integer():
                    return CommandResult(DENIED, notice="Mission start: bad first item")
                first = int(p[0])
            ok, why = c.start_mission(first)
            return CommandResult(ACCEPTED if ok else DENIED, notice=None if ok else why)
        if cmd == M.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not _finite(p[0]) or p[0] < 0 or not float(p[0]).is_integer():
                return CommandResult(DENIED, notice="Set current: bad item")
            ok, why = c.set_mission_current(int(p[0]))
            return CommandResult(
                ACCEPTED if ok else DENIED,
                notice=None if ok else why,
                messages=self.request_message(M.MAVLINK_MSG_ID_MISSION_CURRENT) or [],
            )
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            if not _finite(p[0]) or p[0] < 0 or not float(p[0]).is_integer():
                return CommandResult(DENIED)
            msgs = self.request_message(int(p[0]))
            if msgs is None:
                return CommandResult(UNSUPPORTED)
            return CommandResult(ACCEPTED, messages=msgs)
        if cmd == M.MAV_CMD_GET_HOME_POSITION:  # deprecated, but MAVProxy and older QGC still send it
            msgs = self.request_message(M.MAVLINK_MSG_ID_HOME_POSITION)
            if not msgs:
                return CommandResult(FAILED)  # no home yet: quiet, clients poll for it
            return CommandResult(ACCEPTED, messages=msgs)
        if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            msgs = self.request_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) or []
            return CommandResult(ACCEPTED, messages=msgs)
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not _finite(p[0], p[1]) or p[0] < 0:
                return CommandResult(DENIED)
            if int(p[0]) == M.MAVLINK_MSG_ID_HEARTBEAT and (p[1] < 0 or p[1] > 1e6):
                # a vehicle without heartbeat looks lost to every GCS (their link-loss failsafes fire)
                return CommandResult(DENIED, notice="HEARTBEAT cannot be slower than 1 Hz")
            ok = self.scheduler.set_interval_us(int(p[0]), p[1])
            return CommandResult(ACCEPTED if ok else DENIED)
        if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            if not _finite(p[0]) or not 0 <= p[0] <= 0xFFFF:  # MESSAGE_INTERVAL.message_id is uint16
                return CommandResult(DENIED)
            mid = int(p[0])
            return CommandResult(
                ACCEPTED, messages=[M.MAVLink_message_interval_message(mid, self.scheduler.interval_us(mid))]
            )
        if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            if not _finite(p[1]):
                return CommandResult(DENIED, notice="Change speed: speed must be finite")
            ok, why = c.set_speed(float(p[1]))
            return CommandResult(ACCEPTED if ok else DENIED, notice=None if ok else why)
        if cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._set_mode(Mode.RTL)
        if cmd == M.MAV_CMD_DO_SET_HOME:
            return self._set_home(p, is_int)
        return CommandResult(UNSUPPORTED)

    def _set_mode(self, mode: Mode | None) -> CommandResult:
        if mode is None:
            return CommandResult(DENIED, notice="Set mode: unknown mode")
        ok, why = self.commander.set_mode(mode)
        return CommandResult(ACCEPTED if ok else DENIED, notice=None if ok else why)

    def _set_home(self, p: list, is_int: bool) -> CommandResult:
        if not _finite(p[0]):
            return CommandResult(DENIED)
        if p[0] == 1:
            return CommandResult(DENIED, notice="Set home: current position not supported here")
        if not _finite(p[4], p[5], p[6]):
            return CommandResult(DENIED, notice="Set home: position must be finite")
        lat, lon = (p[4] * 1e-7, p[5] * 1e-7) if is_int else (p[4], p[5])
        ok, why = self.commander.set_home(lat, lon, p[6])
        return CommandResult(ACCEPTED if ok else DENIED, notice=None if ok else why)

    def set_mode_message(self, msg) -> str | None:
        """Old SET_MODE message (no ACK in the protocol; PX4/ArduPilot answer via the next HEARTBEAT)."""
        if not msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return "Set mode: custom mode flag missing"
        mode = self.personality.decode(msg.custom_mode)
        if mode is None:
            return f"Set mode: unknown custom mode {msg.custom_mode}"
        ok, why = self.commander.set_mode(mode)
        return None if ok else why
