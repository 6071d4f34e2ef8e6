import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.commander import Commander
from autopilot.gcs.commands import CommandHandler
from autopilot.gcs.personality import get_personality
from autopilot.gcs.telemetry import StreamScheduler
from autopilot.guidance.mission_items import MissionItem
from autopilot.types import Mode
from tests.autopilot.gcs._gcs_wire import wire


def make(personality="px4"):
    c = Commander()
    sched = StreamScheduler()
    h = CommandHandler(c, get_personality(personality), sched, lambda mid: [] if mid == 148 else None)
    return c, h, sched


def cmd(h, command, *p):
    p = list(p) + [0.0] * (7 - len(p))
    replies, notice = h.handle(wire(M.MAVLink_command_long_message(1, 1, command, 0, *p)))
    ack = replies[0]
    assert ack.get_type() == "COMMAND_ACK" and ack.command == command
    assert ack.target_system == 255 and ack.target_component == 190
    return ack.result, notice


def test_arm_with_prearm_checks_and_force():
    c, h, _ = make()
    c.add_pre_arm_check("nav", lambda: "no navigation fix")
    res, notice = cmd(h, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert res == M.MAV_RESULT_DENIED and "no navigation fix" in notice and not c.armed
    res, _ = cmd(h, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
    assert res == M.MAV_RESULT_ACCEPTED and c.armed
    assert cmd(h, M.MAV_CMD_COMPONENT_ARM_DISARM, 0)[0] == M.MAV_RESULT_ACCEPTED and not c.armed


@pytest.mark.parametrize("p1", [math.nan, 2.0, -1.0, math.inf])
def test_arm_bad_param_denied(p1):
    c, h, _ = make()
    assert cmd(h, M.MAV_CMD_COMPONENT_ARM_DISARM, p1)[0] == M.MAV_RESULT_DENIED
    assert not c.armed


def test_set_mode_px4_and_ardusub():
    c, h, _ = make("px4")
    assert cmd(h, M.MAV_CMD_DO_SET_MODE, 1, 2, math.nan)[0] == M.MAV_RESULT_ACCEPTED
    assert c.mode is Mode.DEPTH_HOLD
    assert cmd(h, M.MAV_CMD_DO_SET_MODE, 1, 4, 4)[0] == M.MAV_RESULT_DENIED  # no mission yet
    assert cmd(h, M.MAV_CMD_DO_SET_MODE, 0, 3, 0)[0] == M.MAV_RESULT_DENIED  # custom flag missing
    assert cmd(h, M.MAV_CMD_DO_SET_MODE, 1, math.nan, 0)[0] == M.MAV_RESULT_DENIED
    assert c.mode is Mode.DEPTH_HOLD
    c2, h2, _ = make("ardusub")
    assert cmd(h2, M.MAV_CMD_DO_SET_MODE, 1, 16)[0] == M.MAV_RESULT_ACCEPTED and c2.mode is Mode.POSITION_HOLD
    assert (
        h2.set_mode_message(wire(M.MAVLink_set_mode_message(1, 1, 2))) is None and c2.mode is Mode.DEPTH_HOLD
    )
    assert "unknown" in h2.set_mode_message(wire(M.MAVLink_set_mode_message(1, 1, 5)))


def test_mission_start_and_current():
    c, h, _ = make()
    assert cmd(h, M.MAV_CMD_MISSION_START)[0] == M.MAV_RESULT_DENIED
    c.replace_mission([MissionItem(i, 6, 16, x=int(63e7), y=int(10e7), z=-2.0) for i in range(3)])
    assert cmd(h, M.MAV_CMD_DO_SET_MISSION_CURRENT, 5)[0] == M.MAV_RESULT_DENIED
    assert cmd(h, M.MAV_CMD_DO_SET_MISSION_CURRENT, 2)[0] == M.MAV_RESULT_ACCEPTED and c.mission_current == 2
    assert cmd(h, M.MAV_CMD_MISSION_START, 1)[0] == M.MAV_RESULT_ACCEPTED
    assert c.mode is Mode.MISSION and c.mission_current == 1 and c.mission_state() == 3


def test_message_interval_and_request_message():
    _, h, sched = make()
    mid = M.MAVLINK_MSG_ID_ATTITUDE
    assert cmd(h, M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 200000)[0] == M.MAV_RESULT_ACCEPTED
    assert sched.interval_us(mid) == 200000
    assert cmd(h, M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1)[0] == M.MAV_RESULT_ACCEPTED
    assert sched.interval_us(mid) == -1
    assert cmd(h, M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, math.nan)[0] == M.MAV_RESULT_DENIED
    assert sched.interval_us(mid) == -1
    assert cmd(h, M.MAV_CMD_REQUEST_MESSAGE, 148)[0] == M.MAV_RESULT_ACCEPTED
    assert cmd(h, M.MAV_CMD_REQUEST_MESSAGE, 9999)[0] == M.MAV_RESULT_UNSUPPORTED


def test_speed_and_unknown_and_command_int():
    c, h, _ = make()
    assert cmd(h, M.MAV_CMD_DO_CHANGE_SPEED, 1, 0.75)[0] == M.MAV_RESULT_ACCEPTED and c.speed_setpoint == 0.75
    assert cmd(h, M.MAV_CMD_DO_CHANGE_SPEED, 1, math.nan)[0] == M.MAV_RESULT_DENIED
    assert cmd(h, M.MAV_CMD_DO_CHANGE_SPEED, 1, -5)[0] == M.MAV_RESULT_DENIED
    assert c.speed_setpoint == 0.75
    assert cmd(h, 31000)[0] == M.MAV_RESULT_UNSUPPORTED
    msg = wire(
        M.MAVLink_command_int_message(
            1, 1, 0, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0, 0, int(63.5e7), int(10.4e7), -1.0
        )
    )
    replies, _ = h.handle(msg)
    assert replies[0].result == M.MAV_RESULT_ACCEPTED
    assert c.home.lat_deg == pytest.approx(63.5) and c.home.lon_deg == pytest.approx(10.4)
    assert cmd(h, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)[0] == M.MAV_RESULT_ACCEPTED and c.mode is Mode.RTL


def test_get_home_position_answers_home_or_fails():
    c = Commander()
    home = ["HOME"]
    h = CommandHandler(
        c, get_personality("ardusub"), StreamScheduler(), lambda mid: home if mid == 242 and c.home else None
    )
    res, notice = cmd(h, M.MAV_CMD_GET_HOME_POSITION)
    assert res == M.MAV_RESULT_FAILED and notice is None  # clients poll: no STATUSTEXT spam
    c.set_home(63.0, 10.0, 0.0)
    replies, _ = h.handle(
        wire(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_GET_HOME_POSITION, 0, *[0.0] * 7))
    )
    assert replies[0].result == M.MAV_RESULT_ACCEPTED and replies[1:] == home
