"""BoardFace: vehicle_sim playing a flight controller (ArduSub or PX4) with a DVL behind it, on one link.

`vehicle-sim --board ardusub|px4 --board-link LINK` serves this face instead of the HIL link (the simulator
loop polls it through the same methods as vehicle_sim.faces.px4_hil.HilServer: send_frame, poll, fds,
counters). What goes out, from the sensor models' samples (vehicle_sim.faces.board.messages):

- ardusub: HEARTBEAT 1 Hz (ArduPilot, submarine), SCALED_IMU2 (the latest IMU sample), SCALED_PRESSURE2 (the
  water pressure sensor, the Bar30), SCALED_PRESSURE (the enclosure: 1 atm + 20 hPa, sealed), ATTITUDE (the
  true attitude: the board's AHRS modelled as exact), GLOBAL_POSITION_INT (ArduSub's estimate, modelled as the
  latest navigation fix) with HOME_POSITION (the home: common.geo's default origin) and SYSTEM_TIME, each at
  the rate the client set (vehicle_sim.faces.board.streams: 1 Hz until asked);
- px4: HEARTBEAT (PX4), HIGHRES_IMU, SCALED_PRESSURE (the water sensor), ATTITUDE_QUATERNION, ODOMETRY (the
  navigation fix as PX4's estimate);
- the DVL (component 197, as the Water Linked driver; ardusub by default): at each navigation fix,
  VISION_POSITION_DELTA (its body velocity times the time since the last fix), GLOBAL_VISION_POSITION_ESTIMATE
  (the fix's position and attitude) and DISTANCE_SENSOR (the altitude over a flat bottom at `bottom_m`).

Time bases: the board's boot clock is sim time + `boot_s` (the board was up before the run), running fast by
`drift_ppm`; the DVL stamps its position estimates on its own clock (sim time + `dvl_clock_s`) and its
deltas not at all, as the Water Linked driver does. TIMESYNC requests are answered on the boot clock.

In: SET_MESSAGE_INTERVAL and (ardusub) REQUEST_DATA_STREAM set the rates (COMMAND_ACK; with
`message_interval=False` an old ArduSub answers UNSUPPORTED and only the data stream groups work);
RC_CHANNELS_OVERRIDE (ardusub, only from system `sysid_mygcs`, ArduSub's SYSID_MYGCS) holds each channel's
pulse for `rc_override_time_s` (ArduSub's RC_OVERRIDE_TIME, 3 s by default), then neutral;
MAV_CMD_DO_SET_ACTUATOR (px4) sets actuator set values that are held (PX4 has no timeout). Each thruster's
pulse becomes its command through its PwmSpec (the ESC's view: vehicles.model.PwmSpec.command), handed to
the loop as HIL-style controls (flags 0) on every poll while held, so the loop's own actuator timeout
never cuts a held override short.

Real time only (a board is a real-time agent); nothing here raises on bad input: junk, unknown ids and
refused commands are counted.

Framing is pymavlink's (ardupilotmega dialect), not the HIL face's compiled frames
(bridge.mavlink.hil_frames): a board streams ~120 messages per sim s (the autopilot's requested rates:
IMU 50 Hz, water pressure 20 Hz, attitude 10 Hz, the DVL's three at the 10 Hz fix, the rest 1-2 Hz) and only
in real time, where pymavlink's pack costs 3-5 us a message, 0.4-0.7 ms CPU per sim s of the process's
~95 ms; the compiled frames would save 0.2-0.4 ms of it (under 0.5 %), against a second set of plans and
wire-order builders (and the builders themselves, ~0.9 ms, would stay).
The HIL face's compiled path pays off because lockstep runs it ~250 times per sim s at up to 40x real time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm

from bridge.mavlink.codec import MavCodec
from bridge.mavlink.endpoint import Endpoint, open_server
from common.geo import DEFAULT_ORIGIN
from vehicle_sim.faces.board import messages as m
from vehicle_sim.faces.board.streams import StreamRates
from vehicle_sim.faces.face import SensorFace
from vehicle_sim.faces.px4_hil import ActuatorControls, HilCounters
from vehicle_sim.sensors.suite import SensorFrame
from vehicle_sim.sensors.truth import Truth

BOARD_SYSID, BOARD_COMPID, DVL_COMPID = 1, 1, 197
MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4 = 3, 12
ARDUSUB_MANUAL = 19  # custom_mode
MAV_CMD_SET_MESSAGE_INTERVAL, MAV_CMD_DO_SET_ACTUATOR = 511, 187
MAV_RESULT_ACCEPTED, MAV_RESULT_UNSUPPORTED, MAV_RESULT_DENIED = 0, 3, 2
RC_OVERRIDE_TIME_S = 3.0  # ArduPilot's RC_OVERRIDE_TIME default
SYSID_MYGCS = 255  # ArduPilot's default
ENCLOSURE_PA = 101325.0 + 2000.0  # sealed enclosure: about the pressure it was closed at, slightly warm
BOOT_S = 12.345  # the board booted this long before the run (s): its stamps are not sim time
DVL_CLOCK_S = 1000.0  # the DVL's clock at sim time 0 (s)
BOTTOM_M = 30.0  # depth of the flat bottom the DVL sees (m)
HOLD_RESEND_S = 0.1  # a held override is handed to the loop this often (s, well inside its 0.5 s timeout)
HEARTBEAT_US = 1_000_000
RC_CHANNELS = 18


@dataclass
class BoardCounters(HilCounters):
    """What the link did: the HIL server's counters (the status line's names) and the board's requests."""

    interval_requests: int = 0
    group_requests: int = 0
    timesyncs: int = 0
    by_type: dict = field(default_factory=dict)


class BoardFace(SensorFace):
    """The simulated flight controller on `endpoint` (module docstring). `pwm`: one vehicles.model.PwmSpec
    per thruster, in thruster order."""

    def __init__(
        self,
        endpoint: Endpoint,
        profile: str,
        pwm: list,
        dvl: bool | None = None,
        message_interval: bool = True,
        max_rate_hz: float = 0.0,
        boot_s: float = BOOT_S,
        drift_ppm: float = 0.0,
        dvl_clock_s: float = DVL_CLOCK_S,
        bottom_m: float = BOTTOM_M,
        rc_override_time_s: float = RC_OVERRIDE_TIME_S,
        wall=time.monotonic,
    ) -> None:
        self.endpoint = endpoint
        self.profile = profile
        self.rates = StreamRates(profile, max_rate_hz)
        self.pwm = list(pwm)
        self.n_controls = len(self.pwm)
        self.dvl = (profile == "ardusub") if dvl is None else bool(dvl)
        self.message_interval = message_interval
        self.boot_s, self.drift = float(boot_s), float(drift_ppm) * 1e-6
        self.dvl_clock_s, self.bottom_m = float(dvl_clock_s), float(bottom_m)
        self.rc_override_time_s = float(rc_override_time_s)
        self._wall = wall
        self._server = open_server(endpoint)
        self._codec = MavCodec(BOARD_SYSID, BOARD_COMPID, dialect=apm)  # the board's frames; what comes in
        self._dvl_codec = MavCodec(BOARD_SYSID, DVL_COMPID, dialect=apm)  # the DVL's frames
        self._counters = BoardCounters()
        self._next_us: dict[str, int] = {}
        self._hz_seen: dict[str, float] = {}
        self._next_hb_us = 0
        self._imu = self._pressure = self._fix = None
        # a stream goes out only with a sample taken since its last message: a sensor that drops out (the
        # fault board's dropout) drops out of the stream, as a dead I2C sensor leaves ArduPilot's
        self._imu_new = self._pressure_new = False
        self._truth: Truth | None = None
        self._last_fix_t: float | None = None
        self.t_us = 0
        # outputs: per RC channel (1..18) its pulse and wall time (ardusub), per thruster its held pulse (px4)
        self._override: dict[int, tuple[int, float]] = {}
        self._actuators: dict[int, int] = {}
        self._last_handed = -math.inf
        self._expired_sent = True
        self.leak = (
            False  # the loop's fault board sets it; a real ArduSub shows it in SYS_STATUS (not modelled)
        )
        self.unix0 = time.time()
        self.origin = DEFAULT_ORIGIN  # the home of GLOBAL_POSITION_INT / HOME_POSITION

    # -- state
    @property
    def address(self):
        return getattr(self._server, "address", (str(self.endpoint.host), self.endpoint.port))

    @property
    def connected(self) -> bool:
        return self._server.connected

    @property
    def counters(self) -> BoardCounters:
        c, k = self._counters, self._codec.counters
        c.bad_bytes, c.bad_frames, c.unknown_messages = k.bad_bytes, k.bad_frames, k.unknown_messages
        c.connections = getattr(self._server, "connections", c.connections)
        c.disconnects = getattr(self._server, "disconnects", c.disconnects)
        return c

    def board_time(self, t_s: float) -> float:
        """The board's boot clock (s) at sim time t_s."""
        return (t_s + self.boot_s) * (1.0 + self.drift)

    def fds(self) -> list:
        """What the loop selects on for inbound traffic (the transport's server says)."""
        return self._server.fds()

    # -- outbound
    def _due(self, name: str, t_us: int) -> bool:
        hz = self.rates.hz.get(name, 0.0)
        if hz <= 0:
            return False
        if self._hz_seen.get(name) != hz:  # a new rate: due now, then on its period
            self._hz_seen[name] = hz
            self._next_us[name] = t_us
        nxt = self._next_us[name]
        if t_us < nxt:
            return False
        period = max(1, round(1e6 / hz))
        self._next_us[name] = nxt + period * (1 + (t_us - nxt) // period)
        return True

    def send_frame(self, frame: SensorFrame, truth: Truth | None = None, hold: bool = False) -> bool:
        """One sim tick: the messages that fell due (module docstring). False when no client is connected."""
        t_us = self.t_us = frame.t_us
        if frame.imu is not None and frame.imu.fresh:
            self._imu, self._imu_new = frame.imu, True
        if frame.pressure is not None:
            self._pressure, self._pressure_new = frame.pressure, True
        if truth is not None:
            self._truth = truth
        msgs: list = []
        dvl_msgs: list = []
        if frame.navfix is not None:
            self._fix = frame.navfix
            if self.dvl:
                dvl_msgs += self._dvl_msgs(frame.navfix)
        tb = self.board_time(t_us * 1e-6)
        if t_us >= self._next_hb_us:
            self._next_hb_us = t_us + HEARTBEAT_US
            ap = MAV_AUTOPILOT_ARDUPILOTMEGA if self.profile == "ardusub" else MAV_AUTOPILOT_PX4
            msgs.append(m.heartbeat_msg(ap, ARDUSUB_MANUAL if self.profile == "ardusub" else 0))
        msgs += self._ardusub_msgs(t_us, tb) if self.profile == "ardusub" else self._px4_msgs(t_us, tb)
        if not self._server.connected:
            return False
        if not msgs and not dvl_msgs:
            return True
        board, dvl = self._codec.encode, self._dvl_codec.encode
        buf = b"".join([board(x) for x in msgs] + [dvl(x) for x in dvl_msgs])
        ok = self._server.send(buf)
        if ok:
            self._counters.sent_messages += len(msgs) + len(dvl_msgs)
        return ok

    def _ardusub_msgs(self, t_us: int, tb: float) -> list:
        out = []
        imu, p, truth = self._imu, self._pressure, self._truth
        if self._imu_new and self._due("SCALED_IMU2", t_us):
            self._imu_new = False
            out.append(m.scaled_imu_msg(apm.MAVLink_scaled_imu2_message, tb, imu.accel, imu.gyro, imu.mag))
        if self._pressure_new and self._due("SCALED_PRESSURE2", t_us):
            self._pressure_new = False
            out.append(m.scaled_pressure_msg(apm.MAVLink_scaled_pressure2_message, tb, p.abs_pressure_pa,
                                             p.temperature_c))  # fmt: skip
        if self._due("SCALED_PRESSURE", t_us):
            out.append(m.scaled_pressure_msg(apm.MAVLink_scaled_pressure_message, tb, ENCLOSURE_PA, 30.0))
        if truth is not None and self._due("ATTITUDE", t_us):
            out.append(m.attitude_msg(tb, truth.q_wxyz, truth.nu[3:6]))
        fix = self._fix
        if fix is not None and self._due("GLOBAL_POSITION_INT", t_us):  # ArduSub's estimate: the latest fix
            out.append(
                m.global_position_msg(tb, self.origin, fix.position_ned, fix.q_wxyz, fix.velocity_body)
            )
        if self._due("HOME_POSITION", t_us):
            out.append(m.home_position_msg(self.origin))
        if self._due("GPS_GLOBAL_ORIGIN", t_us):
            out.append(m.gps_origin_msg(self.origin))
        if self._due("SYSTEM_TIME", t_us):
            out.append(m.system_time_msg(tb, self.unix0 + t_us * 1e-6))
        return out

    def _px4_msgs(self, t_us: int, tb: float) -> list:
        out = []
        imu, p, truth, fix = self._imu, self._pressure, self._truth, self._fix
        if self._imu_new and self._due("HIGHRES_IMU", t_us):
            self._imu_new = False
            out.append(m.highres_imu_msg(tb, imu.accel, imu.gyro, imu.mag, True))
        if self._pressure_new and self._due("SCALED_PRESSURE", t_us):
            self._pressure_new = False
            out.append(m.scaled_pressure_msg(apm.MAVLink_scaled_pressure_message, tb, p.abs_pressure_pa,
                                             p.temperature_c))  # fmt: skip
        if truth is not None and self._due("ATTITUDE_QUATERNION", t_us):
            out.append(m.attitude_quaternion_msg(tb, truth.q_wxyz, truth.nu[3:6]))
        if fix is not None and self._due("ODOMETRY", t_us):
            out.append(m.odometry_msg(self.board_time(fix.t_s), fix.position_ned, fix.q_wxyz,
                                      fix.velocity_body, fix.rates_body))  # fmt: skip
        return out

    def _dvl_msgs(self, fix) -> list:
        last, self._last_fix_t = self._last_fix_t, fix.t_s
        out = []
        if last is not None and fix.t_s > last:
            dt = fix.t_s - last
            out.append(m.vision_position_delta_msg(dt, np.asarray(fix.velocity_body) * dt, 100.0))
        out.append(m.global_vision_position_msg(self.dvl_clock_s + fix.t_s, fix.position_ned, fix.q_wxyz))
        out.append(m.distance_sensor_msg(self.bottom_m - float(fix.position_ned[2])))
        return out

    def flush(self) -> bool:
        return False

    def resend_sensor(self, frame: SensorFrame) -> bool:
        return False

    # -- inbound
    def poll(self, timeout_s: float = 0.0) -> tuple[list, bool]:
        """Read what arrived within timeout_s; returns (thruster controls to apply, new client?)."""
        data, new = self._server.poll(timeout_s)
        if new:
            self._codec.reset_parser()  # a half frame of the old client must not be glued on
        for msg in self._codec.decode(data):  # junk, CRC failures and unknown ids: counted by the codec
            self._handle(msg)
        return self._controls(), new

    def _handle(self, msg) -> None:
        c = self._counters
        kind = msg.get_type()
        c.by_type[kind] = c.by_type.get(kind, 0) + 1
        if kind == "COMMAND_LONG":
            self._command(msg)
        elif kind == "REQUEST_DATA_STREAM" and self.profile == "ardusub":
            c.group_requests += 1
            self.rates.set_group(int(msg.req_stream_id), float(msg.req_message_rate), bool(msg.start_stop))
        elif kind == "RC_CHANNELS_OVERRIDE" and self.profile == "ardusub":
            self._rc_override(msg)
        elif kind == "TIMESYNC" and int(msg.tc1) == 0:
            c.timesyncs += 1
            tb_ns = round(self.board_time(self.t_us * 1e-6) * 1e9)
            self._reply(apm.MAVLink_timesync_message(tb_ns, int(msg.ts1)))
        else:
            c.other_messages += 1

    def _reply(self, msg) -> None:
        if self._server.connected and self._server.send(self._codec.encode(msg)):
            self._counters.sent_messages += 1

    def _ack(self, command: int, result: int) -> None:
        self._reply(apm.MAVLink_command_ack_message(command, result))

    def _command(self, msg) -> None:
        cmd = int(msg.command)
        if cmd == MAV_CMD_SET_MESSAGE_INTERVAL:
            self._counters.interval_requests += 1
            if not self.message_interval:
                self._ack(cmd, MAV_RESULT_UNSUPPORTED)
                return
            ok = self.rates.set_interval(int(msg.param1), float(msg.param2))
            self._ack(cmd, MAV_RESULT_ACCEPTED if ok else MAV_RESULT_DENIED)
        elif cmd == MAV_CMD_DO_SET_ACTUATOR and self.profile == "px4":
            self._set_actuator(msg)
            self._ack(cmd, MAV_RESULT_ACCEPTED)
        else:
            self._ack(cmd, MAV_RESULT_UNSUPPORTED)

    def _rc_override(self, msg) -> None:
        c = self._counters
        if msg.get_srcSystem() != SYSID_MYGCS or int(msg.target_system) not in (0, BOARD_SYSID):
            c.rejected_controls += 1
            return
        now = self._wall()
        for ch in range(1, RC_CHANNELS + 1):
            v = int(getattr(msg, f"chan{ch}_raw"))
            ignore = v == 65535 or (ch > 8 and v == 0)
            release = (ch <= 8 and v == 0) or (ch > 8 and v == 65534)
            if release:
                self._override.pop(ch, None)
            elif not ignore:
                self._override[ch] = (v, now)
        c.accepted_controls += 1
        self._last_handed = -math.inf  # hand the new pulses on at this poll

    def _set_actuator(self, msg) -> None:
        index = round(float(msg.param7))
        vals = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6]
        for k, spec in enumerate(self.pwm):
            set_index, slot = divmod(spec.channel - 1, 6)
            v = float(vals[slot]) if set_index == index else math.nan
            if math.isfinite(v):
                self._actuators[k] = round(spec.neutral_us + max(-1.0, min(1.0, v)) * spec.range_us)
        self._counters.accepted_controls += 1
        self._last_handed = -math.inf

    def pulses(self) -> list[int]:
        """Each thruster's output pulse now (us): the held override or actuator value, else neutral."""
        now = self._wall()
        out = []
        for k, spec in enumerate(self.pwm):
            if self.profile == "px4":
                out.append(self._actuators.get(k, spec.neutral_us))
                continue
            held = self._override.get(spec.channel)
            fresh = held is not None and now - held[1] <= self.rc_override_time_s
            out.append(held[0] if fresh else spec.neutral_us)
        return out

    def _controls(self) -> list:
        now = self._wall()
        held = bool(self._actuators) if self.profile == "px4" else any(
            now - t <= self.rc_override_time_s for _, t in self._override.values())  # fmt: skip
        if not held:
            if self._expired_sent:
                return []
            self._expired_sent = True  # the override timed out: neutral, once
        elif now - self._last_handed < HOLD_RESEND_S:
            return []
        else:
            self._expired_sent = False
        self._last_handed = now
        cmds = np.array([spec.command(p) for spec, p in zip(self.pwm, self.pulses())])
        return [ActuatorControls(0, cmds, 0, 0)]  # shaped as the HIL server's controls, no lockstep

    def close(self) -> None:
        self._server.close()
