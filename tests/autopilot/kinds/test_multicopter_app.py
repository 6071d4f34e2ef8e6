"""The multicopter profile's command handlers (autopilot.kinds.multicopter.profile) and the payload release on
an in-process CAN bus: a second DroneCAN node plays the gripper (receives the ArrayCommand, answers
actuator.Status)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import dronecan
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.assemble import register_kind_commands
from autopilot.commander import Commander
from autopilot.core import CoreConfig
from autopilot.gcs.commands import CommandHandler
from autopilot.gcs.personality import get_personality
from autopilot.gcs.telemetry import StreamScheduler
from autopilot.guidance.mission_items import MissionItem
from autopilot.kinds.multicopter.core import MulticopterCore
from autopilot.kinds.multicopter.payload import ARRAY_COMMAND
from autopilot.kinds.multicopter.profile import MulticopterProfile
from autopilot.kinds.profile import KindParts
from autopilot.types import Mode
from bridge.can import open_bus
from bridge.dronecan.port import DroneCanPort
from tests.autopilot.gcs._gcs_wire import wire
from vehicles.multicopter import load_multicopter

STATUS = dronecan.uavcan.equipment.actuator.Status


class _Gcs:
    def __init__(self, commander: Commander) -> None:
        self.commands = CommandHandler(
            commander, get_personality("px4", "multicopter"), StreamScheduler(), lambda mid: None
        )
        self.texts: list[tuple[int, str]] = []

    def statustext(self, sev: int, text: str) -> None:
        self.texts.append((sev, text))


@pytest.fixture
def rig():
    bus = open_bus(f"virtual:mc-app-{id(object())}")
    ap_port = DroneCanPort(bus, node_id=10)
    grip = DroneCanPort(bus, node_id=30)
    got: list[tuple[int, int, float]] = []

    def on_cmd(tr, now):
        for c in tr.payload.commands:
            got.append((int(c.actuator_id), int(c.command_type), float(c.command_value)))

    grip.subscribe(ARRAY_COMMAND, on_cmd)
    model = load_multicopter("quad-x")
    commander = Commander()
    core = MulticopterCore(model, commander, CoreConfig(controller="quad_pid", loop_rate_hz=250.0))
    gcs = _Gcs(commander)
    profile = MulticopterProfile(KindParts(model, commander, core, gcs.statustext, ap_port, None))
    register_kind_commands(gcs.commands, profile.commands())
    app = SimpleNamespace(gcs=gcs, commander=commander, core=core, profile=profile, payload=profile.payload)
    yield app, ap_port, grip, got
    ap_port.close()
    grip.close()
    bus.close()


def send(app, command, *p):
    p = list(p) + [0.0] * (7 - len(p))
    replies, notice = app.gcs.commands.handle(wire(M.MAVLink_command_long_message(1, 1, command, 0, *p)))
    return replies[0].result, notice


def test_release_wire_then_denied_when_empty(rig):
    app, ap, grip, got = rig
    assert send(app, M.MAV_CMD_DO_GRIPPER, 1, M.GRIPPER_ACTION_RELEASE)[0] == M.MAV_RESULT_ACCEPTED
    grip.poll(0.0)
    unitless = dronecan.uavcan.equipment.actuator.Command().COMMAND_TYPE_UNITLESS
    assert got == [(0, unitless, 1.0)]
    ap.poll(0.1)
    grip.poll(0.1)
    assert got[-1] == (0, unitless, 1.0)  # the pulse lasts RELEASE_PULSE_S
    ap.poll(0.25)
    grip.poll(0.25)
    assert got[-1] == (0, unitless, 0.0)
    st = STATUS()
    st.actuator_id, st.position = 0, 3.0  # the gripper says all three are gone (e.g. released elsewhere)
    grip.broadcast(st)
    ap.poll(0.3)
    assert app.payload.counter.remaining == 0
    res, notice = send(app, M.MAV_CMD_DO_SET_SERVO, 9, 1900)
    assert res == M.MAV_RESULT_DENIED and "no payload left" in notice
    grip.poll(0.4)
    assert [v for _, _, v in got] == [1.0, 0.0]  # nothing sent for the refused release


@pytest.mark.parametrize(
    "params, result",
    [
        ((1, math.nan), M.MAV_RESULT_DENIED),
        ((1, 3.0), M.MAV_RESULT_DENIED),
        ((1, M.GRIPPER_ACTION_GRAB), M.MAV_RESULT_DENIED),
    ],
)
def test_gripper_bad_params_change_nothing(rig, params, result):
    app, *_ = rig
    assert send(app, M.MAV_CMD_DO_GRIPPER, *params)[0] == result
    assert app.payload.counter.remaining == 3


def test_servo_mapping(rig):
    app, *_ = rig
    assert send(app, M.MAV_CMD_DO_SET_SERVO, 5, 1900)[0] == M.MAV_RESULT_UNSUPPORTED
    assert send(app, M.MAV_CMD_DO_SET_SERVO, 9, 1100)[0] == M.MAV_RESULT_ACCEPTED
    assert send(app, M.MAV_CMD_DO_SET_SERVO, 9, 1500)[0] == M.MAV_RESULT_DENIED  # neither open nor closed
    assert send(app, M.MAV_CMD_DO_SET_SERVO, 9, math.inf)[0] == M.MAV_RESULT_DENIED
    assert app.payload.counter.remaining == 3
    assert send(app, M.MAV_CMD_DO_SET_SERVO, 9, 2000)[0] == M.MAV_RESULT_ACCEPTED
    assert app.payload.counter.remaining == 2


def test_takeoff_needs_arming_and_a_sane_altitude(rig):
    app, *_ = rig
    res, notice = send(app, M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7)
    assert res == M.MAV_RESULT_DENIED and "arm" in notice and app.commander.mode is Mode.MANUAL
    app.commander.arm(force=True)
    assert (
        send(app, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, -20.0)[0]
        == M.MAV_RESULT_DENIED
    )
    assert send(app, M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, 7.0)[0] == M.MAV_RESULT_ACCEPTED
    assert app.commander.mode is Mode.TAKEOFF and app.core._takeoff_alt == pytest.approx(7.0)
    assert send(app, M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan)[0] == M.MAV_RESULT_ACCEPTED
    assert app.commander.mode is Mode.LAND


def test_mission_release_item_refused_keeps_going(rig):
    app, *_ = rig
    app.payload.counter.sent = 3
    item = MissionItem(5, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_GRIPPER, param1=1, param2=0)
    app.profile.run_actions([item])
    sev, text = app.gcs.texts[-1]
    assert sev == M.MAV_SEVERITY_WARNING and text.startswith("Mission item 5:") and "no payload left" in text


def test_disarm_in_air_needs_force(rig):
    app, *_ = rig
    app.commander.arm(force=True)
    app.core.landed = False
    res, notice = send(app, M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert res == M.MAV_RESULT_DENIED and "in air" in notice and app.commander.armed
    assert send(app, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)[0] == M.MAV_RESULT_ACCEPTED
    assert not app.commander.armed
    app.commander.arm(force=True)
    app.core.landed = True
    assert send(app, M.MAV_CMD_COMPONENT_ARM_DISARM, 0)[0] == M.MAV_RESULT_ACCEPTED
    assert not app.commander.armed
    assert send(app, M.MAV_CMD_COMPONENT_ARM_DISARM, math.nan)[0] == M.MAV_RESULT_DENIED


def test_repeated_controller_warnings_are_rate_limited(rig):
    app, *_ = rig
    core = app.core
    assert core._new_warning(0.0, "stsmc: mass estimate clamped")
    assert not core._new_warning(4.9, "stsmc: mass estimate clamped")
    assert core._new_warning(1.0, "another line")
    assert core._new_warning(5.1, "stsmc: mass estimate clamped")
