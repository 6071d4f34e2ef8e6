"""Pure builders of a flight controller's and a DVL's MAVLink messages from the simulator's sensor samples.

Each `*_msg(...)` turns SI samples (vehicle_sim.sensors) into one pymavlink message (ardupilotmega dialect)
with the units and time bases the real senders use (the autopilot's side reads them in
autopilot.io.board.decode, which lists the units with their sources):

- ArduSub: SCALED_IMU2 (mG, mrad/s, mgauss, int16, time_boot_ms), SCALED_PRESSURE / SCALED_PRESSURE2 (hPa,
  cdegC), ATTITUDE (rad), SYSTEM_TIME, HEARTBEAT (MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_TYPE_SUBMARINE).
- PX4: HIGHRES_IMU (SI, time_usec, fields_updated), SCALED_PRESSURE, ATTITUDE_QUATERNION, ODOMETRY
  (LOCAL_NED / BODY_FRD), HEARTBEAT (MAV_AUTOPILOT_PX4).
- the Water Linked DVL driver: VISION_POSITION_DELTA (time_usec 0, as it sends),
  GLOBAL_VISION_POSITION_ESTIMATE (usec on the DVL's clock), VISION_SPEED_ESTIMATE (body velocity, as it
  sends), DISTANCE_SENSOR (cm, looking down, time_boot_ms 0).

Values beyond a field's range are clipped (int16 mG saturates at 32.767 g, as the board's would).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm

from common.frames import quat_to_euler, quat_to_rot

G0 = 9.80665  # ArduPilot's GRAVITY_MSS: the mG scale
HIGHRES_IMU_BITS = 0x1FF  # accel, gyro, mag (bits 0-8)
HIGHRES_IMU_NO_MAG_BITS = 0x3F
SENSOR_ROTATION_DOWN = 25  # MAV_SENSOR_ROTATION_PITCH_270
DISTANCE_SENSOR_ULTRASOUND = 1  # MAV_DISTANCE_SENSOR: a DVL's acoustic beams
DVL_MAX_RANGE_CM = 5000  # the Water Linked A50's 50 m altitude range


def _i16(x: float) -> int:
    return int(max(-32767, min(32767, round(x)))) if math.isfinite(x) else 0


def _ms(t_s: float) -> int:
    return int(t_s * 1000.0) & 0xFFFFFFFF


def heartbeat_msg(autopilot: int, custom_mode: int = 0) -> apm.MAVLink_heartbeat_message:
    """The board's HEARTBEAT: a submarine, disarmed (base_mode custom mode enabled), standby."""
    return apm.MAVLink_heartbeat_message(apm.MAV_TYPE_SUBMARINE, autopilot, 1, custom_mode, 3, 3)


def scaled_imu_msg(cls, t_board_s: float, accel, gyro, mag) -> object:
    """SCALED_IMU / SCALED_IMU2 / SCALED_IMU3 (`cls`): m/s^2, rad/s, gauss -> mG, mrad/s, mgauss (int16)."""
    k = 1000.0 / G0
    a, w, m = (np.asarray(v, dtype=float) for v in (accel, gyro, mag))
    return cls(
        _ms(t_board_s),
        _i16(a[0] * k), _i16(a[1] * k), _i16(a[2] * k),
        _i16(w[0] * 1e3), _i16(w[1] * 1e3), _i16(w[2] * 1e3),
        _i16(m[0] * 1e3), _i16(m[1] * 1e3), _i16(m[2] * 1e3),
        0,
    )  # fmt: skip


def scaled_pressure_msg(cls, t_board_s: float, pressure_pa: float, temperature_c: float) -> object:
    """SCALED_PRESSURE / 2 / 3 (`cls`): Pa -> hPa, degC -> cdegC."""
    return cls(_ms(t_board_s), pressure_pa / 100.0, 0.0, _i16(temperature_c * 100.0), 0)


def attitude_msg(t_board_s: float, q, rates) -> apm.MAVLink_attitude_message:
    """ATTITUDE: ZYX roll, pitch, yaw (rad) of q (body FRD -> NED) and the body rates (rad/s)."""
    r, p, y = quat_to_euler(np.asarray(q, dtype=float))
    w = [float(v) for v in rates]
    return apm.MAVLink_attitude_message(_ms(t_board_s), r, p, y, w[0], w[1], w[2])


def attitude_quaternion_msg(t_board_s: float, q, rates) -> apm.MAVLink_attitude_quaternion_message:
    """ATTITUDE_QUATERNION: q1..q4 = w, x, y, z, body rates (rad/s)."""
    qq, w = [float(v) for v in q], [float(v) for v in rates]
    return apm.MAVLink_attitude_quaternion_message(_ms(t_board_s), *qq, *w, [0.0, 0.0, 0.0, 0.0])


def global_position_msg(
    t_board_s: float, origin, pos, q, vel_body
) -> apm.MAVLink_global_position_int_message:
    """GLOBAL_POSITION_INT: lat/lon degE7 of the NED position from `origin` (common.geo.GeoOrigin, the
    home), alt mm AMSL, relative_alt mm above home, NED velocity cm/s (the body velocity rotated by q)."""
    v = quat_to_rot(np.asarray(q, dtype=float)) @ np.asarray(vel_body, dtype=float)
    n, e, dn = (float(x) for x in pos)
    lat, lon, alt = origin.to_geodetic(n, e, dn)
    vx, vy, vz = (round(float(x) * 100.0) for x in v)
    return apm.MAVLink_global_position_int_message(
        _ms(t_board_s),
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt * 1e3),
        round(-dn * 1e3),
        vx,
        vy,
        vz,
        65535,
    )


def gps_origin_msg(origin) -> apm.MAVLink_gps_global_origin_message:
    """GPS_GLOBAL_ORIGIN: the EKF origin (degE7, mm AMSL)."""
    return apm.MAVLink_gps_global_origin_message(
        round(origin.lat_deg * 1e7), round(origin.lon_deg * 1e7), round(origin.alt_m * 1e3), 0
    )


def home_position_msg(origin) -> apm.MAVLink_home_position_message:
    """HOME_POSITION: the home (degE7, mm AMSL), local position 0, identity attitude."""
    return apm.MAVLink_home_position_message(
        round(origin.lat_deg * 1e7), round(origin.lon_deg * 1e7), round(origin.alt_m * 1e3),
        0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
    )  # fmt: skip


def system_time_msg(t_board_s: float, unix_s: float) -> apm.MAVLink_system_time_message:
    return apm.MAVLink_system_time_message(int(unix_s * 1e6), _ms(t_board_s))


def highres_imu_msg(t_board_s: float, accel, gyro, mag, mag_fresh: bool) -> apm.MAVLink_highres_imu_message:
    """HIGHRES_IMU: SI values, time_usec on the board's boot clock; no pressure (SCALED_PRESSURE has it)."""
    a, w, m = ([float(x) for x in v] for v in (accel, gyro, mag))
    bits = HIGHRES_IMU_BITS if mag_fresh else HIGHRES_IMU_NO_MAG_BITS
    return apm.MAVLink_highres_imu_message(int(t_board_s * 1e6), *a, *w, *m, 0.0, 0.0, 0.0, 0.0, bits, 0)


def odometry_msg(t_board_s: float, pos, q, vel_body, rates) -> apm.MAVLink_odometry_message:
    """ODOMETRY (PX4's estimate): position LOCAL_NED, q, velocity and rates BODY_FRD; covariances unknown (NaN
    first element, as PX4 sends when it has none)."""
    p, v, w = ([float(x) for x in a] for a in (pos, vel_body, rates))
    cov = [math.nan] + [0.0] * 20
    return apm.MAVLink_odometry_message(
        int(t_board_s * 1e6), apm.MAV_FRAME_LOCAL_NED, apm.MAV_FRAME_BODY_FRD, *p, [float(x) for x in q],
        *v, *w, cov, cov, 0, apm.MAV_ESTIMATOR_TYPE_VIO, 100,
    )  # fmt: skip


def vision_position_delta_msg(
    dt_s: float, dpos_body, confidence: float
) -> apm.MAVLink_vision_position_delta_message:
    """VISION_POSITION_DELTA as the Water Linked driver sends it: time_usec 0, angle_delta 0."""
    d = [float(x) for x in dpos_body]
    return apm.MAVLink_vision_position_delta_message(
        0, int(dt_s * 1e6), [0.0, 0.0, 0.0], d, float(confidence)
    )


def global_vision_position_msg(t_dvl_s: float, pos, q) -> apm.MAVLink_global_vision_position_estimate_message:
    """GLOBAL_VISION_POSITION_ESTIMATE: NED position (m), roll, pitch, yaw (rad), usec on the DVL's clock."""
    r, p, y = quat_to_euler(np.asarray(q, dtype=float))
    x = [float(v) for v in pos]
    return apm.MAVLink_global_vision_position_estimate_message(int(t_dvl_s * 1e6), *x, r, p, y, [0.0] * 21, 0)


def vision_speed_msg(t_dvl_s: float, vel_body) -> apm.MAVLink_vision_speed_estimate_message:
    """VISION_SPEED_ESTIMATE with the body velocity, as the Water Linked driver sends it."""
    v = [float(x) for x in vel_body]
    return apm.MAVLink_vision_speed_estimate_message(int(t_dvl_s * 1e6), *v, [0.0] * 9, 0)


def distance_sensor_msg(altitude_m: float) -> apm.MAVLink_distance_sensor_message:
    """DISTANCE_SENSOR looking down (the DVL's altitude), cm, time_boot_ms 0 (as the driver sends it)."""
    cm = int(max(0, min(DVL_MAX_RANGE_CM, round(altitude_m * 100.0))))
    return apm.MAVLink_distance_sensor_message(
        0, 0, DVL_MAX_RANGE_CM, cm, DISTANCE_SENSOR_ULTRASOUND, 0, SENSOR_ROTATION_DOWN, 0
    )
