"""The autopilot process: AutopilotCore between the HIL link, the thruster CAN bus and the GCS face.

    HIL link (TCP 4560)  --HIL_SENSOR/ODOMETRY/HIL_GPS-->  AutopilotCore  --RawCommand-->  CAN bus (ESCs)
                         <--HIL_ACTUATOR_CONTROLS--                        <--esc.Status--
    GCS UDP 14550/14540  <-> GcsServer (Commander, params, missions, telemetry)

Timing:
- lockstep: the simulator's HIL_SENSOR.time_usec is the clock. Every HIL_SENSOR is answered with
  HIL_ACTUATOR_CONTROLS(time_usec echoed, LOCKSTEP); on control periods (every 1/loop_rate of sensor time)
  the core steps first and one RawCommand is broadcast, flagged CAN_SENT (bridge.mavlink.lockstep).
- real time: a deadline-based fixed-rate loop on the monotonic clock (FixedRateScheduler semantics, but
  waiting in select() so sensor and GCS traffic is served while waiting). Each control step also sends
  HIL_ACTUATOR_CONTROLS (no LOCKSTEP bit) carrying the time_usec of the newest sensor sample used, so the
  simulator can measure sensor-to-command latency and can take the commands when told to.
"""

from __future__ import annotations

import gc
import json
import math
import select
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

import vehicles
from autopilot.commander import Commander
from autopilot.control.registry import (
    controller_of_ctrl_type,
    ctrl_type_doc,
    ctrl_type_of,
    default_controller,
    next_free_ctrl_type,
)
from autopilot.core import AutopilotCore, CoreConfig, default_rate_hz
from autopilot.estimation.air import gps_kwargs
from autopilot.failsafe.monitor import (
    S_GEOFENCE,
    S_PROPULSION,
    S_XY_CONTROL,
    S_Z_CONTROL,
    SX_LEAK,
    Decision,
    EscObservation,
    FailsafeMonitor,
    Observation,
    param_specs,
)
from autopilot.gcs.server import GcsConfig, GcsServer
from autopilot.gcs.view import EscTelemetry, VehicleView
from autopilot.io.hil_client import HilClient
from autopilot.kinds.multicopter import app_face as multicopter_app
from autopilot.timing import SensorPhaseLock, TickStats
from autopilot.types import ParamSpec, StepOutput
from bridge.mavlink.lockstep import CAN_SENT, LOCKSTEP
from common.geo import DEFAULT_ORIGIN

HIL_SENSOR_ACCEL_BITS = 0b111
HIL_SENSOR_GYRO_BITS = 0b111000
HIL_SENSOR_MAG_BITS = 0b111000000
HIL_SENSOR_ABS_PRESSURE = 1 << 9
MAV_FRAME_BODY_FRD = 12
# MAV_SYS_STATUS_SENSOR bits
SENSOR_3D_GYRO, SENSOR_3D_ACCEL, SENSOR_3D_MAG, SENSOR_ABS_PRESSURE = 1, 2, 4, 8
SENSOR_GPS, SENSOR_MOTOR_OUTPUTS, SENSOR_AHRS, SENSOR_BATTERY = 32, 1 << 15, 1 << 21, 1 << 25
SENSOR_VISION_POSITION = 1 << 7  # external position (our ODOMETRY navfix: DVL/USBL-style)
SENSOR_PREARM_CHECK = 1 << 28  # healthy when every pre-arm check passes (or armed), as ArduPilot reports it
SYS_STATUS_EXTENSION_USED = 1 << 31  # the *_extended SYS_STATUS fields carry bits (the leak probe)
MAV_SEVERITY_WARNING, MAV_SEVERITY_INFO = 4, 6
GCS_POLL_PERIOD_S = 0.004
VIEW_MAX_AGE_S = 0.1  # rebuild the GCS view at least this often (s) even when no stream is due
# real time: GCS and CAN servicing (view, telemetry, ESC Status decoding: up to a few ms in bursts) is
# deferred while the next control tick is this close, so it runs after the tick instead of delaying it
SERVICE_GUARD_S = 0.002
CAN_POLL_PERIOD_S = 0.004  # the bus is read this often (only ESC telemetry comes back: GCS streams <= 5 Hz)
CAN_RX_BUDGET_S = 0.001  # and for at most this long per read: a flooded bus costs the loop <= 25 % of a core
# lockstep: the bus is read once per HIL_SENSOR, on its sensor time, at most this many frames (a frame count,
# not a wall-clock budget: what the autopilot sees at step k depends on sim time only)
LOCKSTEP_CAN_MAX_FRAMES = 2048
LIVE_STATS_PERIOD_S = 1.0  # --stats-file: the live figures are rewritten (atomically) this often, wall s


@dataclass
class AppConfig:
    """Command-line settings of the autopilot process."""

    vehicle: str = "bluerov2-heavy"
    hil: str = "tcp:127.0.0.1:4560"
    bus: str = "mcast:0"  # 'none' = HIL_ACTUATOR_CONTROLS only
    output: str = "can"  # can | mavlink (thruster commands path)
    lockstep: bool = False
    # None: the vehicle kind's rate and baseline (autopilot.control.registry, autopilot.core)
    loop_rate_hz: float | None = None
    controller: str | None = None
    personality: str = "px4"
    gcs: list[str] = field(default_factory=lambda: ["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540"])
    param_file: str | None = None
    node_id: int = 10  # the autopilot's DroneCAN node id (ArduPilot's default too)
    status_every_s: float = 0.0  # print a status line this often (wall s); 0 = never
    duration_s: float | None = None  # stop after this much loop time (s)
    connect_timeout_s: float = 30.0  # give up when the simulator is not reachable for this long (0 = never)
    phase_lock: bool = True  # real time: lock control ticks just after HIL_SENSOR arrivals (autopilot.timing)
    lockstep_every: int = 1  # lockstep: 1 = answer every HIL_SENSOR (PX4 protocol); > 1 = the simulator
    # waits only every N steps (vehicle-sim --lockstep-every N): answer control steps only
    stats_file: str | None = None  # at exit write the loop's timing figures (JSON) here
    signing_key_file: str | None = None  # MAVLink 2 signing key (hex, base64 or passphrase); see gcs.signing


class AutopilotApp:
    """Owns the sockets; everything numerical is in AutopilotCore."""

    def __init__(self, config: AppConfig) -> None:
        self.config = config
        self.vehicle = vehicles.load(config.vehicle)
        kind = self.vehicle.kind
        self.air = kind == "multicopter"
        config.controller = config.controller or default_controller(kind)
        config.loop_rate_hz = config.loop_rate_hz or default_rate_hz(kind)
        self.commander = Commander()
        core_class = AutopilotCore
        if self.air:
            from autopilot.kinds.multicopter.core import MulticopterCore as core_class
        # autopilot.failsafe.monitor (underwater vehicles; the multicopter has none yet, see
        # docs/failsafes.md)
        self.failsafe = FailsafeMonitor(
            b_matrix=None if self.air else self.vehicle.b_matrix,
            n_thrusters=len(self.vehicle.rotors) if self.air else None,
        )
        self.core = core_class(
            self.vehicle,
            self.commander,
            CoreConfig(
                controller=config.controller,
                loop_rate_hz=config.loop_rate_hz,
                origin=DEFAULT_ORIGIN,
                item0_is_home=config.personality == "ardusub",
            ),
        )
        self.commander.home = None
        self.gcs = GcsServer(
            GcsConfig(
                endpoints=list(config.gcs),
                personality=config.personality,
                param_file=config.param_file,
                signing_key_file=config.signing_key_file,
                mav_type=mavlink.MAV_TYPE_QUADROTOR if self.air else mavlink.MAV_TYPE_SUBMARINE,
                vehicle_kind=kind,
            ),
            commander=self.commander,
        )
        self.pos_source = "gps" if self.air else "navfix"  # the position fix that gives home and AHRS health
        self.payload = (
            None  # multicopter: autopilot.kinds.multicopter.payload.CanPayloadRelease when on a CAN bus
        )
        self.release_servo = 9.0  # PLD_SERVO
        self.gcs.setpoint_handler = lambda msg: self.core.offboard.on_message(msg, self.loop_time())
        self._register_params()
        for name, check in self._pre_arm_checks():
            self.commander.add_pre_arm_check(name, check)
        self.hil = HilClient(config.hil)
        self.can_port = self.raw_pub = self.esc_listener = self.node_monitor = None
        # failsafes (autopilot.failsafe.monitor): arrival times of each source on the loop clock (sensor time
        # in
        # lockstep, monotonic since start in real time), ESC Status arrivals per node, the leak probe
        self.failsafe_decision = Decision(thrusters=np.ones(self.failsafe.n, dtype=bool))
        self._loop_start = time.monotonic()
        self.sensor_last: dict[str, float] = {}
        self._esc_arrivals: dict[int, int] = {}
        self._esc_seen: list[tuple[int, float | None]] = [(0, None)] * self.failsafe.n
        self.leak = False
        if config.bus != "none":
            from bridge.dronecan.port import (
                ESC_STATUS,
                DroneCanPort,
                EscStatusListener,
                NodeMonitor,
                RawCommandPublisher,
            )

            self.can_port = DroneCanPort(config.bus, node_id=config.node_id, name="org.hilstack.autopilot")
            self.raw_pub = RawCommandPublisher(self.can_port)
            # ESC telemetry feeds the GCS (streams <= 5 Hz) and the thruster failsafes (rpm against command):
            # each ESC's Status decoded at most every 0.05 s (20 Hz, the ESCs' Status rate)
            self.esc_listener = EscStatusListener(self.can_port, decode_period_s=0.05)
            # failsafe: every esc.Status counted per sending node (not decoded) and NodeStatus health
            self.node_monitor = NodeMonitor(self.can_port, query_info=False)
            self.can_port.subscribe(ESC_STATUS, self._on_esc_status_arrival, lazy=True)
            if self.air:
                from autopilot.kinds.multicopter.payload import CanPayloadRelease

                self.payload = CanPayloadRelease(self.can_port, len(self.vehicle.payloads))
        if self.air:
            multicopter_app.register_commands(self)
        units = getattr(self.vehicle, "thrusters", None) or self.vehicle.rotors
        self.esc_indices = [u.esc_index for u in units]  # per allocator output, its ESC slot on the bus
        self._stop = False
        self._t0 = time.monotonic()
        self.last_sensor_us = 0
        self.last_sensor_t = math.nan
        self.sensor_seen: set[str] = set()
        self.overruns = 0
        self.tick_stats = TickStats(1.0 / config.loop_rate_hz, skip=round(2.0 * config.loop_rate_hz))
        self.phase_lock = SensorPhaseLock() if config.phase_lock and not config.lockstep else None
        self._last_step: StepOutput | None = None
        self._last_gcs = -math.inf
        self._last_can = -math.inf
        self._last_view = -math.inf
        self._last_status = time.monotonic()
        self._last_live_stats = -math.inf
        self.hil_bad_values = 0
        # lockstep: the CAN socket is to be read at the next HIL_SENSOR (none since our last answer)
        self._can_read_due = True
        self._home_ned: tuple | None = None  # ((home lat, lon, alt, origin), its NED) for _home_distance

    # -- parameters --------------------------------------------------------------------------------
    def _register_params(self) -> None:
        reg = self.gcs.params
        reg.add(
            ParamSpec(
                "CTRL_TYPE",
                float(ctrl_type_of(self.config.controller)),
                0,
                next_free_ctrl_type() - 1,
                "",
                "controller: " + ctrl_type_doc(),
            ),
            getter=lambda: float(ctrl_type_of(self.core.config.controller)),
            setter=self._set_ctrl_type,
        )
        reg.add(
            ParamSpec(
                "WPNAV_SPEED", self.core.guidance.cruise_speed, 0.01, 5.0, "m/s", "mission cruise speed"
            ),
            getter=lambda: self.core.guidance.cruise_speed,
            setter=lambda v: self.core.guidance.set_speed(v),
        )
        reg.add(
            ParamSpec(
                "WPNAV_RADIUS", self.core.guidance.acceptance_radius, 0.05, 20.0, "m", "acceptance radius"
            ),
            getter=lambda: self.core.guidance.acceptance_radius,
            setter=self._set_radius,
        )
        if self.air:
            multicopter_app.register_params(self)
        else:
            reg.add(
                ParamSpec(
                    "WATER_RHO", self.core.estimator.rho, 900.0, 1100.0, "kg/m^3", "water density for depth"
                ),
                getter=lambda: self.core.estimator.rho,
                setter=self._set_rho,
            )
        reg.add(
            ParamSpec(
                "COMPASS_DEC",
                self.core.estimator.declination,
                -math.pi,
                math.pi,
                "rad",
                "magnetic declination, east of true north (ArduPilot's name)",
            ),
            getter=lambda: self.core.estimator.declination,
            setter=self._set_declination,
        )
        for spec, getter, setter in param_specs(self.failsafe.params):
            reg.add(spec, getter=getter, setter=setter)
        ofb = self.core.offboard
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
        reg.add_controller(self.core.controller)

    def loop_time(self) -> float:
        """The autopilot's clock (s), the one its time_boot_ms reports and control steps run on: the
        simulator's sensor time in lockstep, monotonic time since start-up in real time."""
        if self.config.lockstep:
            return self.last_sensor_t if math.isfinite(self.last_sensor_t) else 0.0
        return time.monotonic() - self._t0

    def _set_ctrl_type(self, value: float) -> None:
        name = controller_of_ctrl_type(round(value))
        if name == self.core.config.controller:
            return
        ctrl = self.core.set_controller(name)
        reg = self.gcs.params
        for spec in ctrl.params():
            if spec.name not in reg:
                reg.add(
                    spec,
                    getter=lambda n=spec.name: self.core.controller.get_param(n),
                    setter=lambda v, n=spec.name: self.core.controller.set_param(n, v),
                )

    def _set_radius(self, v: float) -> None:
        self.core.guidance.acceptance_radius = float(v)

    def _set_declination(self, v: float) -> None:
        self.core.estimator.declination = float(v)

    def _set_rho(self, v: float) -> None:
        self.core.estimator.rho = float(v)

    def _pre_arm_checks(self):
        est = self.core.estimator

        def health(name: str, what: str):
            return lambda: None if est.health.get(name, False) else f"no {what}"

        return [
            ("imu", health("imu", "IMU data")),
            ("pressure", health("pressure", "pressure sensor data")),
            ("gps", health("gps", "GPS fix")) if self.air else ("navfix", health("navfix", "navigation fix")),
            ("leak", lambda: "leak detected" if self.leak else None),
        ]

    # -- HIL messages ---------------------------------------------------------------------------------
    def _on_hil(self, msg) -> None:
        kind = msg.get_type()
        try:
            if kind == "HIL_SENSOR":
                self._on_hil_sensor(msg)
            elif kind == "ODOMETRY":
                t = msg.time_usec * 1e-6
                q = list(msg.q)
                vel = np.array([msg.vx, msg.vy, msg.vz])
                self.core.on_navfix(t, np.array([msg.x, msg.y, msg.z]), vel, q if any(q) else None)
                self.sensor_seen.add("navfix")
                self._stamp("nav", t)
            elif kind == "NAMED_VALUE_INT":
                name = msg.name.decode(errors="replace") if isinstance(msg.name, bytes) else str(msg.name)
                if name.split("\x00")[0] == "LEAK":
                    self.leak = int(msg.value) == 1
                    self.sensor_seen.add("leak")
            elif kind == "HIL_GPS":
                if msg.fix_type >= 3:
                    kw = gps_kwargs(msg.eph, msg.epv, msg.vn, msg.ve, msg.vd) if self.air else {}
                    t = msg.time_usec * 1e-6
                    self.core.on_gps(t, msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3, **kw)
                    self.sensor_seen.add("gps")
        except ValueError:
            self.hil_bad_values += 1  # NaN/inf or malformed values: the estimator refused them

    def _on_hil_sensor(self, msg) -> None:
        t = msg.time_usec * 1e-6
        if self.config.lockstep and self.can_port is not None:
            # lockstep: the CAN bus is read here, on sensor time, before this step's sensors and control.
            # The simulator sends step k's esc.Status before HIL_SENSOR k+1 (vehicle_sim.simulator
            # _run_lockstep) and is blocked until we answer, so this read sees exactly the frames of the steps
            # before; read on the wall clock (_service) the frames would land at a step, and with an arrival
            # stamp, that depend on the machine's timing.
            # The simulator puts CAN frames on the bus only between receiving an answer of ours and sending
            # the next HIL_SENSOR (with lockstep_every > 1 it sends nothing on CAN between waited steps, and
            # each HIL_SENSOR may arrive alone, while it steps the next tick), so the socket is read at the
            # first HIL_SENSOR after each answer only, whatever the TCP reads' grouping; the later ones
            # dispatch what is queued and run the tickers (a read there would take frames of later steps
            # or not, as the two processes' timing has it).
            wire = "once" if self._can_read_due else "none"
            self._can_read_due = False
            self.can_port.poll(t, max_frames=LOCKSTEP_CAN_MAX_FRAMES, wire=wire)
        bits = int(msg.fields_updated)
        if bits & (HIL_SENSOR_ACCEL_BITS | HIL_SENSOR_GYRO_BITS):
            # float64 arrays of 3: the estimator's one-call path (lists would take its general one)
            mag = np.array((msg.xmag, msg.ymag, msg.zmag)) if bits & HIL_SENSOR_MAG_BITS else None
            acc, gyr = np.array((msg.xacc, msg.yacc, msg.zacc)), np.array((msg.xgyro, msg.ygyro, msg.zgyro))
            try:
                self.core.on_imu(t, acc, gyr, mag)
                self.sensor_seen.add("imu")
                self._stamp("imu", t)
            except ValueError:
                self.hil_bad_values += 1
        if bits & HIL_SENSOR_ABS_PRESSURE:
            try:
                self.core.on_pressure(t, float(msg.abs_pressure) * 100.0)
                self.sensor_seen.add("pressure")
                self._stamp("pressure", t)
            except ValueError:
                self.hil_bad_values += 1
        self.last_sensor_us = int(msg.time_usec)
        self.last_sensor_t = t
        if self.phase_lock is not None:
            self.phase_lock.on_sensor(self.last_sensor_us, time.monotonic())
        if self.config.lockstep:
            flags = LOCKSTEP
            due = self.core.control_due(t)
            if due:
                flags |= self._control_step(t)
            if due or self.config.lockstep_every <= 1:
                out = self._last_step.commands if self._last_step is not None else []
                self.hil.send_actuators(msg.time_usec, out, flags)
                self._can_read_due = True

    # -- failsafes -----------------------------------------------------------------------------------
    def _stamp(self, source: str, t_sample: float) -> None:
        """A sample of `source` arrived: its time on the loop clock (lockstep: the sample's sensor time)."""
        t = t_sample if self.config.lockstep else time.monotonic() - self._loop_start
        if math.isfinite(t):
            self.sensor_last[source] = t

    def _on_esc_status_arrival(self, p, now: float) -> None:
        self._esc_arrivals[p.source_node_id] = self._esc_arrivals.get(p.source_node_id, 0) + 1

    def _esc_observations(self, t: float) -> list[EscObservation] | None:
        if self.esc_listener is None or self.config.output != "can":
            return None
        out = []
        last = self._last_step.commands if self._last_step is not None else None
        n_last = 0 if last is None else len(last)
        arrivals, seen_at = self._esc_arrivals, self._esc_seen
        latest = self.esc_listener.latest  # EscStatusListener.get(i) is latest.get(i)
        nodes = self.node_monitor.nodes if self.node_monitor is not None else {}
        for i, th in enumerate(self.vehicle.thrusters):
            n = arrivals.get(th.node_id, 0)
            count, seen = seen_at[i]
            if n != count:
                seen_at[i] = (n, t)
                seen = t
            st = latest.get(th.esc_index)
            node = nodes.get(th.node_id)
            cmd = float(last[i]) if i < n_last else None
            if st is None:
                out.append(EscObservation(seen, None, None if node is None else node.health, cmd))
            else:
                out.append(
                    EscObservation(
                        seen, st.error_count, None if node is None else node.health, cmd, float(st.rpm), st.t
                    )
                )
        return out

    def _home_distance(self, eta: np.ndarray) -> float | None:
        h = self.commander.home
        if h is None or not (math.isfinite(eta[0]) and math.isfinite(eta[1])):
            return None
        key = (h.lat_deg, h.lon_deg, h.alt_m, self.core.config.origin)
        if self._home_ned is None or self._home_ned[0] != key:  # home or origin moved: convert once
            self._home_ned = (key, self.core.config.origin.to_ned(h.lat_deg, h.lon_deg, h.alt_m))
        n, e, _ = self._home_ned[1]
        return float(math.hypot(eta[0] - n, eta[1] - e))

    def announce_failsafe(self, t: float, texts: list[tuple[int, str]]) -> None:
        """A failsafe decision's (MAV_SEVERITY, text) pairs as STATUSTEXT and on the console (t: loop s)."""
        for sev, text in texts:
            print(f"autopilot: t={t:.2f}s {text}", flush=True)
            self.gcs.statustext(sev, text)

    def _failsafe_step(self, t: float) -> None:
        """Feed the failsafe monitor and apply its decision (before the core steps at loop time t)."""
        if self.air:  # the multicopter's own (RTL / LAND, no surfacing): autopilot.failsafe.multicopter
            multicopter_app.failsafe_step(self, t)
            return
        eta, _ = self.core.estimator.estimate()
        c = self.commander
        gcs_t = self.gcs.gcs_heartbeat_t
        obs = Observation(
            t=t,
            wall=time.monotonic(),
            armed=c.armed,
            mode=c.mode,
            gcs_last=gcs_t,
            imu_last=self.sensor_last.get("imu"),
            pressure_last=self.sensor_last.get("pressure"),
            nav_last=self.sensor_last.get("nav"),
            escs=self._esc_observations(t),
            leak=self.leak,
            depth_m=float(eta[2]),
            home_distance_m=self._home_distance(eta),
            overruns=self.overruns,
        )
        d = self.failsafe.update(obs)
        self.failsafe_decision = d
        self.announce_failsafe(t, d.texts)
        c.degraded = bool(d.active)
        c.position_lost = d.position_lost
        if d.mode is not None and c.failsafe_set_mode(d.mode, d.reason):
            self.gcs.statustext(MAV_SEVERITY_WARNING, f"Failsafe mode {d.mode.value}: {d.reason}")
        self.core.set_thrusters_enabled(d.thrusters)
        self.core.set_axes(d.axes)

    # -- control -----------------------------------------------------------------------------------
    def _control_step(self, t: float) -> int:
        """Run the core at loop time t and publish; returns CAN_SENT if a RawCommand went out."""
        self._failsafe_step(t)
        step = self.core.step(t)
        self._last_step = step
        for seq in step.reached:
            self.gcs.mission_item_reached(seq)
        if step.finished:
            self.gcs.statustext(MAV_SEVERITY_INFO, "Mission finished")
        name = self.core.config.controller
        for text in step.warnings:  # e.g. an adaptive state held by its projection
            self.gcs.statustext(
                MAV_SEVERITY_WARNING, text if text.startswith(f"{name}:") else f"{name}: {text}"
            )
        for text in step.notices:  # e.g. offboard set-points lost
            self.gcs.statustext(MAV_SEVERITY_WARNING, text)
        if self.air:
            multicopter_app.run_actions(self, step.actions)
            while self.core.events:
                self.gcs.statustext(MAV_SEVERITY_INFO, self.core.events.pop(0))
        elif step.actions:
            self.gcs.statustext(MAV_SEVERITY_WARNING, "Mission: no payload release on this vehicle")
        flags = 0
        if self.raw_pub is not None and self.config.output == "can":
            cmds = [0.0] * (max(self.esc_indices) + 1)
            out = step.commands.tolist() if hasattr(step.commands, "tolist") else step.commands
            for idx, c in zip(self.esc_indices, out):
                cmds[idx] = float(c)
            self.raw_pub.publish(cmds)
            flags = CAN_SENT
        return flags

    def _view(self) -> VehicleView:
        step = self._last_step
        eta, nu = self.core.estimator.estimate()
        if not np.all(np.isfinite(eta)):
            eta = np.zeros(6)
        if not np.all(np.isfinite(nu)):
            nu = np.zeros(6)
        lat, lon, alt = self.core.config.origin.to_geodetic(float(eta[0]), float(eta[1]), float(eta[2]))
        health = self.core.estimator.health
        present = SENSOR_3D_GYRO | SENSOR_3D_ACCEL | SENSOR_3D_MAG | SENSOR_ABS_PRESSURE | SENSOR_AHRS
        present |= SENSOR_MOTOR_OUTPUTS | SENSOR_BATTERY | SENSOR_VISION_POSITION
        ok = SENSOR_MOTOR_OUTPUTS | SENSOR_BATTERY
        if health.get("imu"):
            ok |= SENSOR_3D_GYRO | SENSOR_3D_ACCEL | SENSOR_3D_MAG
        if health.get("navfix"):
            ok |= SENSOR_VISION_POSITION
        if health.get("imu") and health.get(self.pos_source):
            ok |= SENSOR_AHRS  # attitude and position estimate
        present |= SENSOR_PREARM_CHECK
        if self.commander.armed or not self.commander.failing_checks():
            ok |= SENSOR_PREARM_CHECK
        if health.get("pressure"):
            ok |= SENSOR_ABS_PRESSURE
        if "gps" in self.sensor_seen:
            present |= SENSOR_GPS
            if health.get("gps"):
                ok |= SENSOR_GPS
        # failsafe view: control functions, fence, propulsion, leak probe; lost sources reported unhealthy
        fs = self.failsafe_decision
        p = self.failsafe.params
        present |= S_XY_CONTROL | S_Z_CONTROL | S_PROPULSION | SYS_STATUS_EXTENSION_USED
        ok |= S_XY_CONTROL | S_Z_CONTROL | S_PROPULSION | SYS_STATUS_EXTENSION_USED
        enabled = present
        if p.fence_enable or p.depth_max_m > 0:
            present |= S_GEOFENCE
            enabled |= S_GEOFENCE
            ok |= S_GEOFENCE
        ok &= ~fs.unhealthy
        enabled &= ~fs.disabled
        present_ext = SX_LEAK if "leak" in self.sensor_seen else 0
        health_ext = present_ext & ~fs.unhealthy_ext
        escs = []
        if self.esc_listener is not None:
            for idx in self.esc_indices:
                st = self.esc_listener.get(idx)
                escs.append(
                    EscTelemetry()
                    if st is None
                    else EscTelemetry(st.rpm, st.voltage, st.current, st.temperature_k - 273.15)
                )
        volt = next((e.voltage for e in escs if e.voltage > 0), 16.0)
        amps = sum(e.current for e in escs)
        tele = dict(self.core.controller.telemetry())
        if self.payload is not None:  # payloads released, as the gripper reports (-1: not heard yet)
            rel = self.payload.counter.reported
            tele["pld_rel"] = float(-1 if rel is None else rel)
        return VehicleView(
            time_boot_ms=int(self.loop_time() * 1000),
            eta=eta,
            nu=nu,
            lat_deg=lat,
            lon_deg=lon,
            alt_m=alt,
            battery_voltage=volt,
            battery_current=amps,
            esc=escs,
            actuators=[] if step is None else [float(c) for c in step.commands],
            sensors_present=present,
            sensors_enabled=enabled,
            sensors_health=ok,
            sensors_present_ext=present_ext,
            sensors_enabled_ext=present_ext,
            sensors_health_ext=health_ext,
            pressure_hpa=self.core.estimator.pressure_pa(float(eta[2])) / 100.0,
            gps_fix_type=3 if health.get("gps") else 0,
            controller_telemetry=tele,
            landed_state=getattr(self.core, "landed_state", 0),
        )

    # -- main loop ------------------------------------------------------------------------------------------
    def request_stop(self, *_args) -> None:
        self._stop = True

    def _fds(self, gcs: bool = True) -> list[int]:
        """Descriptors to wait on: the HIL link, the CAN bus (real time only), (gcs=True) the GCS sockets."""
        fds = [self.hil.fileno()] + ([e.sock.fileno() for e in self.gcs.link.endpoints] if gcs else [])
        # lockstep reads the bus only on HIL_SENSOR time (_on_hil_sensor): its traffic need not wake the loop
        if self.can_port is not None and not self.config.lockstep:
            fd = self.can_port.fileno() if hasattr(self.can_port, "fileno") else -1
            if fd >= 0:
                fds.append(fd)
        return [fd for fd in fds if fd >= 0]

    def _service(self, now: float) -> None:
        if (
            self.can_port is not None
            and not self.config.lockstep
            and now - self._last_can >= CAN_POLL_PERIOD_S
        ):
            self._last_can = now
            self.can_port.poll(now, deadline=time.monotonic() + CAN_RX_BUDGET_S)
        if now - self._last_gcs >= GCS_POLL_PERIOD_S:
            self._last_gcs = now
            if self.commander.home is None and self.pos_source in self.sensor_seen:
                o = self.core.config.origin
                self.commander.set_home(o.lat_deg, o.lon_deg, o.alt_m)
            # the view (estimator, ESC telemetry, controller figures) only when a stream goes out now or the
            # last one is stale: most 4 ms polls only receive, and REQUEST_MESSAGE answers use the last view
            fresh = self._gcs_stream_due(now) or now - self._last_view >= VIEW_MAX_AGE_S
            if fresh:
                self._last_view = now
            self.gcs.poll(now, self._view() if fresh else None)
        if self.config.status_every_s and now - self._last_status >= self.config.status_every_s:
            self._last_status = now
            print(self.status_line(), flush=True)
        if self.config.stats_file and now - self._last_live_stats >= LIVE_STATS_PERIOD_S:
            self._last_live_stats = now
            self._write_stats(self.live_stats(now), fsync=False)

    def _gcs_stream_due(self, now: float) -> bool:
        """True when the GCS stream scheduler will send some message at `now` (s), without consuming it."""
        sch = self.gcs.scheduler
        nxt = sch.next_due
        for mid, iv in sch.interval.items():
            if iv > 0:
                t = nxt.get(mid)
                if t is None or now >= t:
                    return True
        return False

    def status_line(self) -> str:
        eta, _ = self.core.estimator.estimate()
        c = self.commander
        depth = eta[2] if np.all(np.isfinite(eta)) else math.nan
        return (
            f"autopilot: t={self.last_sensor_t:8.2f}s mode={c.mode.value} armed={int(c.armed)} "
            f"depth={depth:6.2f}m steps={self.core.steps} overruns={self.overruns} "
            f"tick_late_p99={self.tick_stats.recent_p99_ms():.2f}ms "
            f"hil_msgs={self.hil.counters.messages} "
            f"hil_bad={self.hil.counters.bad_bytes + self.hil_bad_values} "
            f"mission={c.mission_current}/{len(c.mission)} "
            f"failsafe={','.join(self.failsafe_decision.active) or '-'}"
        )

    def _connect_first(self) -> None:
        """Connect to the simulator, serving the GCS face meanwhile (a GCS sees the vehicle, unhealthy, while
        the simulator is not up yet). Gives up with HilLinkError after `connect_timeout_s` (0 = never)."""
        start = time.monotonic()
        said = False
        while not self._stop:
            try:
                self.hil.connect(timeout_s=0.5)
                return
            except RuntimeError:
                waited = time.monotonic() - start
                if self.config.connect_timeout_s and waited >= self.config.connect_timeout_s:
                    raise
                if not said:
                    print(f"autopilot: waiting for the simulator at {self.hil.endpoint}", flush=True)
                    said = True
                self._service(time.monotonic())

    def run(self) -> int:
        self._connect_first()
        if self._stop:
            self.close()
            return 0
        mode = "lockstep" if self.config.lockstep else f"real time {self.config.loop_rate_hz:g} Hz"
        print(
            f"autopilot: vehicle {self.vehicle.name}, controller {self.core.config.controller}, {mode}",
            flush=True,
        )
        print(
            f"autopilot: HIL {self.hil.endpoint}; CAN {self.config.bus} (node {self.config.node_id}); "
            f"GCS {', '.join(self.config.gcs)}; personality {self.config.personality}",
            flush=True,
        )
        print("autopilot: READY", flush=True)
        gc.collect()
        gc.freeze()  # startup objects leave the collector's scans: shorter GC pauses inside the loop
        self._cpu0 = time.process_time()
        period = 1.0 / self.config.loop_rate_hz
        next_tick = time.monotonic() + period
        start = self._loop_start = time.monotonic()
        while not self._stop:
            now = time.monotonic()
            if self.config.duration_s is not None and now - start >= self.config.duration_s:
                break
            if not self.hil.connected:
                try:
                    self.hil.connect(timeout_s=1.0)
                    self.hil.counters.reconnects += 1
                    self._can_read_due = True
                except Exception:
                    self._service(now)
                    continue
            timeout = 0.02 if self.config.lockstep else max(0.0, min(next_tick - now, GCS_POLL_PERIOD_S))
            guarded = not self.config.lockstep and next_tick - now <= SERVICE_GUARD_S
            # GCS sockets wake us only when their poll is due: a flood must not spin this loop in between
            gcs_wait = self._last_gcs + GCS_POLL_PERIOD_S - now
            if gcs_wait > 0:
                timeout = min(timeout, gcs_wait)
            try:  # just before a tick only the HIL link wakes us (the rest waits until after the tick)
                fds = [self.hil.fileno()] if guarded else self._fds(gcs=gcs_wait <= 0)
                select.select(fds, [], [], timeout)
            except (OSError, ValueError):
                time.sleep(0.001)
            for msg in self.hil.poll():
                self._on_hil(msg)
            now = time.monotonic()
            if not self.config.lockstep and now >= next_tick:
                scheduled = next_tick
                lateness = self.tick_stats.tick(now, scheduled)
                if lateness >= period:
                    self.overruns += 1
                    next_tick += period * math.floor(lateness / period)
                t = now - self._t0  # = loop_time(): the clock of time_boot_ms and of stamped set-points
                flags = self._control_step(t)
                if self.hil.connected and self._last_step is not None:
                    self.hil.send_actuators(self.last_sensor_us, self._last_step.commands, flags)
                self.tick_stats.work(control_s=time.monotonic() - now)
                next_tick += period
                if self.phase_lock is not None:
                    next_tick += self.phase_lock.correction(scheduled)
                now = time.monotonic()
            if self.config.lockstep or next_tick - now > SERVICE_GUARD_S:
                self._service(now)
                if not self.config.lockstep:
                    self.tick_stats.work(service_s=time.monotonic() - now)
        self._report_timing()
        self.close()
        return 0

    def timing_stats(self) -> dict:
        """Real-time loop figures: ticks, overruns, tick lateness and interval deviation (ms)."""
        out = self.tick_stats.summary()
        out["mode"] = "lockstep" if self.config.lockstep else "realtime"
        out["phase_lock"] = self.phase_lock is not None
        out["cpu_s"] = time.process_time() - getattr(self, "_cpu0", 0.0)
        if self.phase_lock is not None:
            out["phase_error_ms"] = self.phase_lock.last_error_s * 1e3
        return out

    def live_stats(self, now: float) -> dict:
        """Cheap running figures (no percentiles), rewritten into the stats file every LIVE_STATS_PERIOD_S so
        a crash loses at most that much: wall s since start, control steps, real-time ticks and overruns,
        link and bus error counters (HIL bad bytes/values, GCS bad packets, CAN decoder and bus counters)."""
        link = self.gcs.link.stats
        out = {
            "final": False,
            "wall_s": now - self._t0,
            "loop_t_s": self.last_sensor_t if math.isfinite(self.last_sensor_t) else None,
            "steps": self.core.steps,
            "ticks": self.tick_stats.ticks,
            "overruns": self.tick_stats.overruns,
            "armed": bool(self.commander.armed),
            "mode": self.commander.mode.value,
            "hil_messages": self.hil.counters.messages,
            "hil_bad_bytes": self.hil.counters.bad_bytes,
            "hil_bad_values": self.hil_bad_values,
            "hil_reconnects": self.hil.counters.reconnects,
            "gcs_rx_packets": link.rx_packets,
            "gcs_rx_messages": link.rx_messages,
            "gcs_rx_bad": link.rx_bad,
            "gcs_rx_unknown": link.rx_unknown,
            "gcs_handler_errors": self.gcs.stats.handler_errors,
        }
        if self.can_port is not None:
            out["can_decoder"] = dict(self.can_port.counters)
            out["can_bus"] = dict(self.can_port.bus.counters)
        return out

    def _write_stats(self, stats: dict, fsync: bool = True) -> None:
        from autopilot.gcs.params import write_json_atomic

        try:
            write_json_atomic(Path(self.config.stats_file), stats, fsync=fsync)
        except (OSError, ValueError) as e:
            print(f"autopilot: cannot write {self.config.stats_file}: {e}", flush=True)

    def _report_timing(self) -> None:
        """One line `autopilot: timing {json}` on stdout (and the stats file if configured)."""
        stats = self.timing_stats()
        print(f"autopilot: timing {json.dumps(stats)}", flush=True)
        print(f"autopilot: offboard {json.dumps(self.core.offboard.counters())}", flush=True)
        if self.config.stats_file:
            self._write_stats({**self.live_stats(time.monotonic()), **stats, "final": True})

    def close(self) -> None:
        self.hil.close()
        self.gcs.close()
        if self.can_port is not None:
            self.can_port.close()


def install_signal_handlers(app: AutopilotApp) -> None:
    signal.signal(signal.SIGTERM, app.request_stop)
    signal.signal(signal.SIGINT, app.request_stop)


def default_param_file(vehicle: str) -> str:
    base = Path.home() / ".local" / "state" / "hil-stack"
    return str(base / f"autopilot-{vehicle}.params.json")
