"""Telemetry streams: which message is due when, and how each is built from a VehicleView.

SI inside, MAVLink units at the wire (degE7, mm, cm/s, cdeg, hPa, mV, cA). Pure: builders take the view, the
commander and the personality and return pymavlink message objects.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.commander import Commander
from autopilot.gcs import esc_messages
from autopilot.gcs.personality import Personality
from autopilot.gcs.view import VehicleView
from autopilot.types import Mode
from common.frames import euler_to_quat, rot_nb

M = mavlink

# Default rates in Hz (0 = not streamed unless asked for).
DEFAULT_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "ATTITUDE": 20.0,
    "ATTITUDE_QUATERNION": 10.0,
    "GLOBAL_POSITION_INT": 10.0,
    "LOCAL_POSITION_NED": 10.0,
    "VFR_HUD": 4.0,
    "SCALED_PRESSURE": 2.0,
    "BATTERY_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "HOME_POSITION": 0.5,
    "GPS_RAW_INT": 2.0,
    "SERVO_OUTPUT_RAW": 5.0,
    "ESC_TELEMETRY_1_TO_4": 5.0,
    "ESC_STATUS": 5.0,
    "ESC_INFO": 1.0,
    "MISSION_CURRENT": 1.0,
    "NAMED_VALUE_FLOAT": 5.0,
    "NAMED_VALUE_INT": 1.0,  # the CAN bus fault counters, sent only once there is one (VehicleView)
}
AUTO_MODES = frozenset(
    {Mode.MISSION, Mode.GUIDED, Mode.RTL, Mode.HOLD, Mode.SURFACE, Mode.CIRCLE, Mode.TAKEOFF, Mode.LAND}
)
ARDUPILOT_ONLY = {"ESC_TELEMETRY_1_TO_4"}
PX4_ONLY = {"ESC_STATUS", "ESC_INFO"}  # common.xml ESC messages, hand-encoded (autopilot.gcs.esc_messages)
HAND_ENCODED_IDS = {
    "ESC_STATUS": esc_messages.MAVLINK_MSG_ID_ESC_STATUS,
    "ESC_INFO": esc_messages.MAVLINK_MSG_ID_ESC_INFO,
}


def msg_id(name: str) -> int:
    if name in HAND_ENCODED_IDS:
        return HAND_ENCODED_IDS[name]
    return getattr(M, f"MAVLINK_MSG_ID_{name}")


MSG_NAMES: dict[int, str] = {msg_id(n): n for n in DEFAULT_RATES_HZ}


class StreamScheduler:
    """Per-message intervals (SET_MESSAGE_INTERVAL semantics) and the due list at a time `now` (s)."""

    def __init__(self, rates_hz: dict[str, float] | None = None) -> None:
        self.defaults = {
            msg_id(n): (1.0 / r if r > 0 else 0.0) for n, r in (rates_hz or DEFAULT_RATES_HZ).items()
        }
        self.interval = dict(self.defaults)  # s, 0 = off
        self.next_due: dict[int, float] = {}

    def set_interval_us(self, mid: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 off, 0 default, > 0 interval in us. False if not streamable."""
        if mid not in MSG_NAMES or not math.isfinite(interval_us):
            return False
        if interval_us == -1:
            self.interval[mid] = 0.0
        elif interval_us == 0:
            self.interval[mid] = self.defaults[mid]
        elif interval_us > 0:
            self.interval[mid] = max(interval_us * 1e-6, 0.001)
        else:
            return False
        self.next_due.pop(mid, None)
        return True

    def interval_us(self, mid: int) -> int:
        """Current interval in us (-1 off), as MESSAGE_INTERVAL reports it."""
        iv = self.interval.get(mid, 0.0)
        return round(iv * 1e6) if iv > 0 else -1

    def any_due(self, now: float) -> bool:
        """True when due(now) would list a message (nothing is consumed)."""
        nxt = self.next_due
        for mid, iv in self.interval.items():
            if iv > 0:
                t = nxt.get(mid)
                if t is None or now >= t:
                    return True
        return False

    def due(self, now: float) -> list[int]:
        out = []
        for mid, iv in self.interval.items():
            if iv <= 0:
                continue
            t = self.next_due.get(mid)
            if t is None or now >= t:
                out.append(mid)
                # keep the phase, but never try to catch up on a backlog
                self.next_due[mid] = now + iv if t is None or now - t > iv else t + iv
        return out


#: SYS_STATUS.errors_comm ("communication errors (UART, I2C, SPI, CAN)"): the CAN counters it sums
COMM_ERROR_COUNTERS = ("CAN_TXERR", "CAN_ERRFR", "CAN_RXERR")


def _i(v: float, lo: int, hi: int) -> int:
    """Round and clip to an integer wire field (NaN -> 0)."""
    if not math.isfinite(v):
        return 0
    return int(min(max(round(v), lo), hi))


class TelemetryBuilder:
    """Builds streamed messages from a VehicleView."""

    def __init__(
        self,
        personality: Personality,
        commander: Commander,
        mav_type: int = M.MAV_TYPE_SUBMARINE,
    ) -> None:
        self.personality = personality
        self.commander = commander
        self.mav_type = mav_type
        self.esc_info_counter = 0  # ESC_INFO.counter: ESC_INFO messages built so far

    def build(self, name: str, v: VehicleView) -> list:
        is_apm = self.personality.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
        if (name in ARDUPILOT_ONLY and not is_apm) or (name in PX4_ONLY and is_apm):
            return []
        fn = getattr(self, "_" + name.lower(), None)
        return fn(v) if fn is not None else []

    # --- builders (one per message) -------------------------------------------------------------------
    def heartbeat(self) -> object:
        c = self.commander
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if c.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if c.mode in (Mode.MANUAL, Mode.STABILIZE, Mode.ACRO, Mode.DEPTH_HOLD, Mode.POSITION_HOLD):
            base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if c.mode is not Mode.MANUAL:
            base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if c.mode in AUTO_MODES:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_AUTO_ENABLED
        status = c.system_state()  # EMERGENCY / CRITICAL under a failsafe (autopilot.failsafe.monitor)
        return M.MAVLink_heartbeat_message(
            self.mav_type, self.personality.autopilot, base, self.personality.encode(c.mode), status, 3
        )

    def _heartbeat(self, v: VehicleView) -> list:
        return [self.heartbeat()]

    def _sys_status(self, v: VehicleView) -> list:
        return [
            M.MAVLink_sys_status_message(
                v.sensors_present,
                v.sensors_enabled,
                v.sensors_health,
                _i(v.cpu_load * 1000, 0, 1000),
                _i(v.battery_voltage * 1000, 0, 65535),
                _i(v.battery_current * 100, -1, 32767),
                _i(v.battery_remaining, -1, 100),
                0,
                _i(sum(v.can_counters.get(k, 0) for k in COMM_ERROR_COUNTERS), 0, 65535),  # errors_comm
                0,
                0,
                0,
                0,
                v.sensors_present_ext,
                v.sensors_enabled_ext,
                v.sensors_health_ext,
            )
        ]

    def _attitude(self, v: VehicleView) -> list:
        e, n = v.eta, v.nu
        return [M.MAVLink_attitude_message(v.time_boot_ms, e[3], e[4], e[5], n[3], n[4], n[5])]

    def _attitude_quaternion(self, v: VehicleView) -> list:
        e, n = v.eta, v.nu
        q = euler_to_quat(e[3], e[4], e[5]).tolist()
        return [M.MAVLink_attitude_quaternion_message(v.time_boot_ms, *q, n[3], n[4], n[5], [0.0] * 4)]

    def _ned_velocity(self, v: VehicleView) -> np.ndarray:
        return rot_nb(v.eta[3], v.eta[4], v.eta[5]) @ np.asarray(v.nu[:3], dtype=float)

    def _global_position_int(self, v: VehicleView) -> list:
        vel = self._ned_velocity(v)
        home_alt = self.commander.home.alt_m if self.commander.home else 0.0
        hdg = _i(math.degrees(v.eta[5]) % 360 * 100, 0, 35999)
        return [
            M.MAVLink_global_position_int_message(
                v.time_boot_ms,
                _i(v.lat_deg * 1e7, -(2**31), 2**31 - 1),
                _i(v.lon_deg * 1e7, -(2**31), 2**31 - 1),
                _i(v.alt_m * 1000, -(2**31), 2**31 - 1),
                _i((v.alt_m - home_alt) * 1000, -(2**31), 2**31 - 1),
                _i(vel[0] * 100, -32768, 32767),
                _i(vel[1] * 100, -32768, 32767),
                _i(vel[2] * 100, -32768, 32767),
                hdg,
            )
        ]

    def _local_position_ned(self, v: VehicleView) -> list:
        vel = self._ned_velocity(v)
        return [M.MAVLink_local_position_ned_message(v.time_boot_ms, v.eta[0], v.eta[1], v.eta[2], *vel)]

    def _vfr_hud(self, v: VehicleView) -> list:
        vel = self._ned_velocity(v)
        thr = max((abs(c) for c in v.actuators), default=0.0) * 100
        hdg = _i(math.degrees(v.eta[5]) % 360, 0, 359)
        return [
            M.MAVLink_vfr_hud_message(
                float(np.hypot(v.nu[0], v.nu[1])),
                float(np.hypot(vel[0], vel[1])),
                hdg,
                _i(thr, 0, 100),
                v.alt_m,
                -vel[2],
            )
        ]

    def _scaled_pressure(self, v: VehicleView) -> list:
        return [
            M.MAVLink_scaled_pressure_message(
                v.time_boot_ms, v.pressure_hpa, 0.0, _i(v.water_temp_c * 100, -32768, 32767), 0
            )
        ]

    def _battery_status(self, v: VehicleView) -> list:
        mv = _i(v.battery_voltage * 1000, 0, 65534)
        return [
            M.MAVLink_battery_status_message(
                0,
                M.MAV_BATTERY_FUNCTION_ALL,
                M.MAV_BATTERY_TYPE_LIPO,
                32767,
                [mv] + [65535] * 9,
                _i(v.battery_current * 100, -1, 32767),
                _i(v.battery_consumed_mah, -1, 2**31 - 1),
                -1,
                _i(v.battery_remaining, -1, 100),
                0,
                0,
                [0] * 4,
                0,
                0,
            )
        ]

    def _extended_sys_state(self, v: VehicleView) -> list:
        return [M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, v.landed_state)]

    def home_position(self) -> list:
        h = self.commander.home
        if h is None:
            return []
        return [
            M.MAVLink_home_position_message(
                _i(h.lat_deg * 1e7, -(2**31), 2**31 - 1),
                _i(h.lon_deg * 1e7, -(2**31), 2**31 - 1),
                _i(h.alt_m * 1000, -(2**31), 2**31 - 1),
                0.0,
                0.0,
                0.0,
                [1.0, 0.0, 0.0, 0.0],
                0.0,
                0.0,
                0.0,
                0,
            )
        ]

    def _home_position(self, v: VehicleView) -> list:
        return self.home_position()

    def _gps_raw_int(self, v: VehicleView) -> list:
        vel = self._ned_velocity(v)
        fix = v.gps_fix_type
        cog = _i(math.degrees(math.atan2(vel[1], vel[0])) % 360 * 100, 0, 35999)
        return [
            M.MAVLink_gps_raw_int_message(
                v.time_boot_ms * 1000,
                fix,
                _i(v.lat_deg * 1e7, -(2**31), 2**31 - 1) if fix else 0,
                _i(v.lon_deg * 1e7, -(2**31), 2**31 - 1) if fix else 0,
                _i(v.alt_m * 1000, -(2**31), 2**31 - 1),
                100 if fix else 65535,
                150 if fix else 65535,
                _i(float(np.hypot(vel[0], vel[1])) * 100, 0, 65534),
                cog,
                v.satellites if fix else 255,
            )
        ]

    def _servo_output_raw(self, v: VehicleView) -> list:
        pwm = [_i(1500 + 400 * max(-1.0, min(1.0, c)), 1100, 1900) for c in v.actuators[:16]]
        pwm += [0] * (16 - len(pwm))
        return [M.MAVLink_servo_output_raw_message(v.time_boot_ms * 1000 % 2**32, 0, *pwm)]

    def _esc_telemetry_1_to_4(self, v: VehicleView) -> list:
        out = []
        for g in range(0, min(len(v.esc), 12), 4):
            group = v.esc[g : g + 4]
            group = group + [type(group[0])()] * (4 - len(group))
            kw = dict(
                temperature=[_i(e.temperature, 0, 255) for e in group],
                voltage=[_i(e.voltage * 100, 0, 65535) for e in group],
                current=[_i(abs(e.current) * 100, 0, 65535) for e in group],
                totalcurrent=[0] * 4,
                rpm=[_i(abs(e.rpm), 0, 65535) for e in group],
                count=[0] * 4,
            )
            cls = getattr(M, f"MAVLink_esc_telemetry_{g + 1}_to_{g + 4}_message")
            out.append(cls(**kw))
        return out

    def _esc_status(self, v: VehicleView) -> list:
        """ESC_STATUS per group of 4 ESCs: signed rpm, V, A (NaN-free: non-finite values sent as 0)."""
        out = []
        for g in range(0, len(v.esc), 4):
            group = v.esc[g : g + 4]
            group = group + [type(group[0])()] * (4 - len(group))
            out.append(
                esc_messages.MAVLink_esc_status_message(
                    g,
                    v.time_boot_ms * 1000,
                    [_i(e.rpm, -(2**31), 2**31 - 1) for e in group],
                    [e.voltage if math.isfinite(e.voltage) else 0.0 for e in group],
                    [e.current if math.isfinite(e.current) else 0.0 for e in group],
                )
            )
        return out

    def _esc_info(self, v: VehicleView) -> list:
        """ESC_INFO per group of 4: an ESC counts as online once it reported (voltage > 0); cdegC."""
        out = []
        for g in range(0, len(v.esc), 4):
            group = v.esc[g : g + 4]
            online = sum(1 << i for i, e in enumerate(group) if e.voltage > 0)
            group = group + [type(group[0])()] * (4 - len(group))
            out.append(
                esc_messages.MAVLink_esc_info_message(
                    g,
                    v.time_boot_ms * 1000,
                    self.esc_info_counter,
                    len(v.esc),
                    esc_messages.ESC_CONNECTION_TYPE_DRONECAN,
                    online,
                    [0] * 4,
                    [0] * 4,
                    [_i(e.temperature * 100, -32768, 32767) for e in group],
                )
            )
            self.esc_info_counter = (self.esc_info_counter + 1) & 0xFFFF
        return out

    def _mission_current(self, v: VehicleView) -> list:
        c = self.commander
        return [M.MAVLink_mission_current_message(c.mission_current, len(c.mission), c.mission_state(), 0)]

    def _named_value_int(self, v: VehicleView) -> list:
        return [
            M.MAVLink_named_value_int_message(v.time_boot_ms, name[:10].encode(), _i(n, -(2**31), 2**31 - 1))
            for name, n in v.can_counters.items()
        ]

    def _named_value_float(self, v: VehicleView) -> list:
        out = []
        for name, value in list(v.controller_telemetry.items())[:32]:
            try:
                f = float(value)
            except (TypeError, ValueError):
                continue
            out.append(M.MAVLink_named_value_float_message(v.time_boot_ms, str(name)[:10].encode(), f))
        return out
