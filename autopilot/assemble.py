"""Building the autopilot process's parts from its AppConfig: the vehicle and its kind profile, the core, the
GCS face with its parameters and pre-arm checks, the CAN port with the ESC feedback, the sensor source and
the actuator sinks. autopilot.app runs the loop over what `assemble` returns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import vehicles
from autopilot.commander import Commander
from autopilot.control.registry import (
    controller_of_ctrl_type,
    ctrl_type_doc,
    ctrl_type_of,
    default_controller,
    next_free_ctrl_type,
)
from autopilot.core import CoreConfig, default_rate_hz
from autopilot.failsafe.monitor import param_specs
from autopilot.gcs.server import GcsConfig, GcsServer
from autopilot.guidance.mission import HEADING_PARAM
from autopilot.io.board.link import BoardLink
from autopilot.io.board.profiles import profile as board_profile
from autopilot.io.board.source import BoardSource, parse_sensors
from autopilot.io.esc_feedback import EscFeedback
from autopilot.io.hil_client import HilClient
from autopilot.io.hil_source import HilSource
from autopilot.io.pwm_sink import ArduSubOverrideSink, Px4ActuatorSink
from autopilot.io.sink import HilActuatorSink, RawCommandSink
from autopilot.kinds.profile import KindParts
from autopilot.kinds.registry import profile_class
from autopilot.types import CommandResult, ParamSpec
from bridge.dronecan.port import DroneCanPort, RawCommandPublisher
from common.geo import DEFAULT_ORIGIN


@dataclass
class Parts:
    """The autopilot process's parts (see the module docstring). `sinks` take each control step's commands;
    `answer` then tells the source which sensor time they belong to (and carries the sinks' flags)."""

    vehicle: object
    profile: object
    commander: Commander
    core: object
    gcs: GcsServer
    can_port: DroneCanPort | None
    esc: EscFeedback | None
    source: object  # a SensorSource (autopilot.io.source): HilSource or BoardSource
    sinks: list
    answer: object  # an ActuatorSink: HilActuatorSink, or NoAnswer (a board is answered by nobody)


class NoAnswer:
    """The answer sink of a source nobody answers (a flight controller's streams): sends nothing."""

    def send(self, time_usec: int, commands, flags: int) -> int:
        return flags


def assemble(config) -> Parts:
    """Parts for an AppConfig; fills config.controller and config.loop_rate_hz with the kind's defaults."""
    vehicle = vehicles.load(config.vehicle)
    kind = vehicle.kind
    profile_cls = profile_class(kind)
    config.controller = config.controller or default_controller(kind)
    config.loop_rate_hz = config.loop_rate_hz or default_rate_hz(kind)
    commander = Commander()
    core_config = CoreConfig(
        controller=config.controller,
        loop_rate_hz=config.loop_rate_hz,
        origin=DEFAULT_ORIGIN,
        item0_is_home=config.personality == "ardusub",
    )
    core = profile_cls.core_class(vehicle, commander, core_config)
    commander.home = None
    gcs = GcsServer(
        GcsConfig(
            endpoints=list(config.gcs),
            personality=config.personality,
            param_file=config.param_file,
            signing_key_file=config.signing_key_file,
            clock=config.gcs_clock,
            mav_type=profile_cls.mav_type,
            vehicle_kind=kind,
        ),
        commander=commander,
    )
    units = getattr(vehicle, "thrusters", None) or vehicle.rotors
    esc_indices = [u.esc_index for u in units]  # per allocator output, its ESC slot on the bus
    can_port = esc = None
    sinks: list = []
    if config.bus != "none":
        can_port = DroneCanPort(config.bus, node_id=config.node_id, name="org.hilstack.autopilot")
        raw = RawCommandPublisher(can_port)
        esc = EscFeedback(can_port, esc_indices, commanded=config.output == "can")
        if config.output == "can":
            sinks.append(RawCommandSink(raw, esc_indices))
    profile = profile_cls(KindParts(vehicle, commander, core, gcs.statustext, can_port, esc))
    register_params(gcs.params, core, profile)
    register_kind_commands(gcs.commands, profile.commands())
    if getattr(config, "sensors", "hil") != "hil":
        source, answer = board_parts(config, vehicle, core, commander, sinks)
    else:
        if config.output == "pwm":
            raise ValueError("--thrusters pwm drives the flight controller's outputs: give --sensors fc:LINK")
        client = HilClient(config.hil)
        source, answer = HilSource(client), HilActuatorSink(client)
    return Parts(vehicle, profile, commander, core, gcs, can_port, esc, source, sinks, answer)


def board_parts(config, vehicle, core, commander, sinks: list) -> tuple:
    """(BoardSource, NoAnswer) for --sensors fc:LINK (autopilot.io.board), its pre-arm check on the
    Commander, and with --thrusters pwm the board's PWM sink appended to `sinks`. The loop runs on its own
    clock (no phase lock, no lockstep: a board streams at its own rates in real time)."""
    if config.lockstep:
        raise ValueError("--lockstep needs the simulator's HIL link; a flight controller runs in real time")
    if config.output == "mavlink":
        raise ValueError("--thrusters mavlink answers the HIL link; with --sensors fc: use can or pwm")
    link_spec, opts = parse_sensors(config.sensors)
    prof = board_profile(
        opts.get("profile", "ardusub"),
        opts.get("imu", ""),
        int(opts.get("baro", 0) or 0),
        opts.get("nav", ""),
    )
    config.phase_lock = False
    source = BoardSource(
        BoardLink(link_spec),
        prof,
        attitude_from_board=opts.get("attitude") == "board",
        depth_of=lambda: float(core.estimator.estimate()[0][2]),
    )
    commander.add_pre_arm_check("board", source.pre_arm)
    if config.output == "pwm":
        specs = [t.pwm for t in vehicle.thrusters]
        sink_cls = ArduSubOverrideSink if prof.name == "ardusub" else Px4ActuatorSink
        sinks.append(sink_cls(source.link, specs, lambda: source.board_sysid))
    return source, NoAnswer()


def register_params(reg, core, profile) -> None:
    """The GCS face's parameters: controller choice, guidance, the kind's, declination, failsafes, offboard,
    the controller's gains."""
    reg.add(
        ParamSpec(
            "CTRL_TYPE",
            float(ctrl_type_of(core.config.controller)),
            0,
            next_free_ctrl_type() - 1,
            "",
            "controller: " + ctrl_type_doc(),
        ),
        getter=lambda: float(ctrl_type_of(core.config.controller)),
        setter=lambda v: set_ctrl_type(reg, core, v),
    )
    reg.add(
        ParamSpec("WPNAV_SPEED", core.guidance.cruise_speed, 0.01, 5.0, "m/s", "mission cruise speed"),
        getter=lambda: core.guidance.cruise_speed,
        setter=lambda v: core.guidance.set_speed(v),
    )
    reg.add(
        ParamSpec("WPNAV_RADIUS", core.guidance.acceptance_radius, 0.05, 20.0, "m", "acceptance radius"),
        getter=lambda: core.guidance.acceptance_radius,
        setter=lambda v: setattr(core.guidance, "acceptance_radius", float(v)),
    )
    reg.add(  # the mission heading mode (autopilot.guidance.mission)
        HEADING_PARAM,
        getter=lambda: float(core.guidance.heading_mode),
        setter=lambda v: core.guidance.set_heading_mode(v),
    )
    for spec, getter, setter in profile.kind_params():
        reg.add(spec, getter=getter, setter=setter)
    reg.add(
        ParamSpec(
            "COMPASS_DEC",
            core.estimator.declination,
            -math.pi,
            math.pi,
            "rad",
            "magnetic declination, east of true north (ArduPilot's name)",
        ),
        getter=lambda: core.estimator.declination,
        setter=lambda v: setattr(core.estimator, "declination", float(v)),
    )
    for spec, getter, setter in param_specs(profile.monitor.params):
        reg.add(spec, getter=getter, setter=setter)
    ofb = core.offboard
    reg.add(
        ParamSpec("OFB_TIMEOUT", ofb.timeout_s, 0.05, 60.0, "s", "offboard set-point loss -> HOLD after"),
        getter=lambda: ofb.timeout_s,
        setter=lambda v: setattr(ofb, "timeout_s", float(v)),
    )
    reg.add(
        ParamSpec("OFB_STAMPED", 0.0, 0.0, 1.0, "", "1: set-points apply at their time_boot_ms"),
        getter=lambda: float(ofb.stamped),
        setter=lambda v: setattr(ofb, "stamped", bool(round(v))),
    )
    reg.add_controller(core.controller)


def set_ctrl_type(reg, core, value: float) -> None:
    """CTRL_TYPE written: switch the core's controller and register the new one's gains."""
    name = controller_of_ctrl_type(round(value))
    if name == core.config.controller:
        return
    ctrl = core.set_controller(name)
    for spec in ctrl.params():
        if spec.name not in reg:
            reg.add(
                spec,
                getter=lambda n=spec.name: core.controller.get_param(n),
                setter=lambda v, n=spec.name: core.controller.set_param(n, v),
            )


def register_kind_commands(handler, commands: dict) -> None:
    """A kind's commands (autopilot.kinds.profile.KindCommand by MAV_CMD id) on the GCS command handler: an
    answer becomes the COMMAND_ACK (its notice a STATUSTEXT); None leaves the command to the generic one."""
    for cmd, fn in commands.items():

        def handle(p: list, cmd=cmd, fn=fn) -> CommandResult:
            res = fn(p)
            if res is None:
                return handler.builtin(cmd, p)
            return CommandResult(res[0], notice=res[1])

        handler.register(cmd, handle)
