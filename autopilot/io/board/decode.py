"""Pure decoders of a flight controller's and a DVL's MAVLink messages: message -> records in SI units.

Each decoder reads one message's fields (any object with the MAVLink field names: a pymavlink message, or a
test's namespace) and returns records stamped with `t`, the message's time already on the host clock
(autopilot.io.board.clock). `board_stamp(msg)` gives the stamp to map (s on the sender's time base) or None
when the message carries none (the Water Linked driver sends time_usec = 0 and time_boot_ms = 0): those are
stamped with their arrival.

Units at the wire and here (MAVLink common.xml and ArduPilot's GCS_Common.cpp):
- SCALED_IMU / SCALED_IMU2 / SCALED_IMU3: accel mG (ArduPilot: m/s^2 * 1000 / 9.80665), gyro mrad/s, mag
  mgauss, time_boot_ms. RAW_IMU: ArduPilot fills it with the same scaled units (its first IMU), so it is
  decoded the same way, and only for an ArduPilot board: PX4's RAW_IMU carries raw ADC counts of unknown
  scale and is refused (`imu_scale_known`).
- HIGHRES_IMU (PX4): m/s^2, rad/s, gauss, time_usec; `fields_updated` bits 0-2 accel, 3-5 gyro, 6-8 mag.
- SCALED_PRESSURE / 2 / 3: press_abs hPa, temperature cdegC, time_boot_ms.
- ATTITUDE: roll, pitch, yaw rad (ZYX); ATTITUDE_QUATERNION q1..q4 = w, x, y, z; AHRS2 roll, pitch, yaw rad.
- ODOMETRY (PX4's estimate): position in frame_id (LOCAL_NED 1 or LOCAL_FRD 20), velocity in child_frame_id
  (BODY_FRD 12, or LOCAL_NED 1: rotated into the body with q), q body -> frame.
- VISION_POSITION_DELTA: position_delta m in the current body FRD frame over time_delta_usec, angle_delta
  rad, confidence 0..100.
- GLOBAL_VISION_POSITION_ESTIMATE: x, y, z m in the local NED frame, roll, pitch, yaw rad; usec.
- VISION_SPEED_ESTIMATE: x, y, z m/s. The Water Linked driver puts the DVL's own (body) velocity in it, not
  a NED one as common.xml says; we read it as body FRD, as that driver sends it.
- DISTANCE_SENSOR: current_distance, min/max_distance cm, orientation (MAV_SENSOR_ROTATION_PITCH_270 = 25:
  looking down), covariance cm^2 (0 or UINT8_MAX: unknown), signal_quality (MAVLink 2 extension: 0 unknown,
  1 invalid, 100 perfect).
- SYSTEM_TIME: time_boot_ms (the board's time base), time_unix_usec.
- GLOBAL_POSITION_INT (nav=board): the board's own estimate, lat/lon degE7, relative_alt mm above home,
  vx, vy, vz cm/s NED; HOME_POSITION / GPS_GLOBAL_ORIGIN: its home, degE7 and mm AMSL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.io.samples import ImuSample, NavFixSample, PressureSample
from common.frames import euler_to_quat, quat_to_rot

G0 = 9.80665  # m/s^2 per g: ArduPilot's GRAVITY_MSS, the mG scale of SCALED_IMU
HIGHRES_ACCEL_BITS, HIGHRES_GYRO_BITS, HIGHRES_MAG_BITS = 0x7, 0x38, 0x1C0
MAV_FRAME_LOCAL_NED, MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_FRD = 1, 12, 20
SENSOR_ROTATION_DOWN = 25  # MAV_SENSOR_ROTATION_PITCH_270: a down-looking range sensor (altitude)
UINT16_UNKNOWN = 65535
UINT8_UNKNOWN = 255
SIGNAL_INVALID = 1  # DISTANCE_SENSOR.signal_quality: 1 = invalid signal (0 = unknown, 100 = perfect)
# the 1-sigma (m) of a range whose covariance is not given: above the 0.06 m that the field's cm^2 range
# tops out at in common.xml ("max standard deviation is 6 cm"), the Water Linked driver sends 0 (unknown)
RANGE_SIGMA_UNKNOWN_M = 0.1


# ------------------------------------------------------------------------------------------- records
@dataclass(slots=True)
class Attitude:
    """The board's (or the DVL's) attitude estimate: q [w, x, y, z] body FRD -> NED."""

    t: float
    q: np.ndarray


@dataclass(slots=True)
class DvlDelta:
    """VISION_POSITION_DELTA: displacement (m) in the current body FRD over dt_s, confidence 0..100."""

    t: float
    dt_s: float
    dpos_body: np.ndarray
    confidence: float


@dataclass(slots=True)
class DvlPosition:
    """GLOBAL_VISION_POSITION_ESTIMATE: NED position (m) and the sender's attitude q (None when all 0)."""

    t: float
    pos_ned: np.ndarray
    q: np.ndarray | None


@dataclass(slots=True)
class DvlSpeed:
    """VISION_SPEED_ESTIMATE as the Water Linked driver sends it: body FRD velocity (m/s)."""

    t: float
    vel_body: np.ndarray


@dataclass(slots=True)
class Range:
    """DISTANCE_SENSOR: distance (m) along `orientation` (MAV_SENSOR_ORIENTATION), its 1-sigma (m)."""

    t: float
    distance_m: float
    orientation: int
    sigma_m: float = RANGE_SIGMA_UNKNOWN_M


@dataclass(slots=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT: the board's own estimate: lat, lon (deg), altitude above home (m), NED velocity
    (m/s)."""

    t: float
    lat_deg: float
    lon_deg: float
    rel_alt_m: float
    vel_ned: np.ndarray


@dataclass(slots=True)
class Home:
    """HOME_POSITION or GPS_GLOBAL_ORIGIN: the board's home (deg, deg, m AMSL), its NED origin."""

    t: float
    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(slots=True)
class Enclosure:
    """The board's internal barometer (the electronics enclosure): absolute pressure (Pa)."""

    t: float
    pressure_pa: float


# ------------------------------------------------------------------------------------------- stamps
def stamp_ms(msg) -> float | None:
    """time_boot_ms in s (None when 0: not stamped)."""
    v = int(msg.time_boot_ms)
    return v * 1e-3 if v else None


def stamp_us(msg) -> float | None:
    """time_usec in s (None when 0)."""
    v = int(msg.time_usec)
    return v * 1e-6 if v else None


def stamp_usec(msg) -> float | None:
    """usec (the vision messages' field) in s (None when 0)."""
    v = int(msg.usec)
    return v * 1e-6 if v else None


# ------------------------------------------------------------------------------------------- decoders
def scaled_imu(msg, t: float) -> list:
    """SCALED_IMU* (and ArduPilot's RAW_IMU): mG, mrad/s, mgauss -> m/s^2, rad/s, gauss."""
    k = G0 * 1e-3
    acc = np.array((msg.xacc * k, msg.yacc * k, msg.zacc * k))
    gyr = np.array((msg.xgyro * 1e-3, msg.ygyro * 1e-3, msg.zgyro * 1e-3))
    mx, my, mz = int(msg.xmag), int(msg.ymag), int(msg.zmag)
    mag = np.array((mx * 1e-3, my * 1e-3, mz * 1e-3)) if (mx or my or mz) else None
    return [ImuSample(t, acc, gyr, mag)]


def highres_imu(msg, t: float) -> list:
    """HIGHRES_IMU: SI already; an ImuSample when its accel and gyro bits are set."""
    bits = int(msg.fields_updated)
    if (bits & (HIGHRES_ACCEL_BITS | HIGHRES_GYRO_BITS)) != (HIGHRES_ACCEL_BITS | HIGHRES_GYRO_BITS):
        return []
    mag = np.array((msg.xmag, msg.ymag, msg.zmag), dtype=float) if bits & HIGHRES_MAG_BITS else None
    acc = np.array((msg.xacc, msg.yacc, msg.zacc), dtype=float)
    gyr = np.array((msg.xgyro, msg.ygyro, msg.zgyro), dtype=float)
    return [ImuSample(t, acc, gyr, mag)]


def water_pressure(msg, t: float) -> list:
    """SCALED_PRESSURE* from the water sensor (the Bar30): hPa -> Pa."""
    p = float(msg.press_abs) * 100.0
    return [PressureSample(t, p)] if math.isfinite(p) and p > 0.0 else []


def enclosure_pressure(msg, t: float) -> list:
    """SCALED_PRESSURE* from the board's own barometer: hPa -> Pa (kept for the status, not estimated on)."""
    return [Enclosure(t, float(msg.press_abs) * 100.0)]


def attitude_euler(msg, t: float) -> list:
    """ATTITUDE or AHRS2: ZYX roll, pitch, yaw (rad) -> q."""
    r, p, y = float(msg.roll), float(msg.pitch), float(msg.yaw)
    if not all(map(math.isfinite, (r, p, y))):
        return []
    return [Attitude(t, euler_to_quat(r, p, y))]


def attitude_quaternion(msg, t: float) -> list:
    """ATTITUDE_QUATERNION: q1..q4 = w, x, y, z (normalised; a zero quaternion is dropped)."""
    q = np.array((msg.q1, msg.q2, msg.q3, msg.q4), dtype=float)
    n = float(np.linalg.norm(q))
    return [Attitude(t, q / n)] if math.isfinite(n) and n > 0.5 else []


def odometry(msg, t: float) -> list:
    """ODOMETRY (PX4's estimate) -> NavFixSample: position NED, velocity body FRD, q (None when all 0)."""
    if int(msg.frame_id) not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD):
        return []
    q = np.array(msg.q, dtype=float)
    has_q = bool(np.any(q)) and float(np.linalg.norm(q)) > 0.5
    pos = np.array((msg.x, msg.y, msg.z), dtype=float)
    vel = np.array((msg.vx, msg.vy, msg.vz), dtype=float)
    child = int(msg.child_frame_id)
    if child in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD):
        if not has_q:
            vel = None
        else:
            vel = quat_to_rot(q / np.linalg.norm(q)).T @ vel
    elif child != MAV_FRAME_BODY_FRD:
        vel = None
    if not np.all(np.isfinite(pos)):
        return []
    if vel is not None and not np.all(np.isfinite(vel)):
        vel = None
    return [NavFixSample(t, pos, vel, q / np.linalg.norm(q) if has_q else None)]  # arrays: the one-call path


def global_position(msg, t: float) -> list:
    """GLOBAL_POSITION_INT -> GlobalPosition (ArduSub's EKF: its DVL or GPS fused): degE7, mm, cm/s."""
    lat, lon = int(msg.lat) * 1e-7, int(msg.lon) * 1e-7
    if lat == 0.0 and lon == 0.0:  # no position yet
        return []
    vel = np.array((msg.vx, msg.vy, msg.vz), dtype=float) * 0.01
    return [GlobalPosition(t, lat, lon, int(msg.relative_alt) * 1e-3, vel)]


def home_position(msg, t: float) -> list:
    """HOME_POSITION / GPS_GLOBAL_ORIGIN -> Home: degE7, mm AMSL."""
    lat, lon = int(msg.latitude) * 1e-7, int(msg.longitude) * 1e-7
    return [Home(t, lat, lon, int(msg.altitude) * 1e-3)] if (lat or lon) else []


def vision_position_delta(msg, t: float) -> list:
    """VISION_POSITION_DELTA -> DvlDelta (dt us -> s)."""
    d = np.array(msg.position_delta, dtype=float)
    dt = int(msg.time_delta_usec) * 1e-6
    if not np.all(np.isfinite(d)) or dt <= 0.0:
        return []
    return [DvlDelta(t, dt, d, float(msg.confidence))]


def global_vision_position(msg, t: float) -> list:
    """GLOBAL_VISION_POSITION_ESTIMATE -> DvlPosition (q from roll, pitch, yaw unless all three are 0)."""
    pos = np.array((msg.x, msg.y, msg.z), dtype=float)
    rpy = (float(msg.roll), float(msg.pitch), float(msg.yaw))
    if not np.all(np.isfinite(pos)):
        return []
    q = euler_to_quat(*rpy) if all(map(math.isfinite, rpy)) and any(rpy) else None
    return [DvlPosition(t, pos, q)]


def vision_speed(msg, t: float) -> list:
    """VISION_SPEED_ESTIMATE -> DvlSpeed (body FRD, as the Water Linked driver sends it)."""
    v = np.array((msg.x, msg.y, msg.z), dtype=float)
    return [DvlSpeed(t, v)] if np.all(np.isfinite(v)) else []


def distance_sensor(msg, t: float) -> list:
    """DISTANCE_SENSOR -> Range (cm -> m, covariance cm^2 -> sigma m); outside [min, max] (the sensor's "no
    reading"), 0 cm, or an invalid signal_quality: dropped."""
    d = int(msg.current_distance)
    lo, hi = int(msg.min_distance), int(msg.max_distance)
    if d == UINT16_UNKNOWN or d <= 0 or d < lo or (hi and d > hi):
        return []
    if int(getattr(msg, "signal_quality", 0) or 0) == SIGNAL_INVALID:
        return []
    cov = int(msg.covariance)
    sigma = RANGE_SIGMA_UNKNOWN_M if cov in (0, UINT8_UNKNOWN) else math.sqrt(cov) * 0.01
    return [Range(t, d * 0.01, int(msg.orientation), sigma)]


def imu_scale_known(msg_name: str, autopilot: int | None) -> bool:
    """Whether an IMU message's units are known: RAW_IMU only from an ArduPilot board (module docstring)."""
    return msg_name != "RAW_IMU" or autopilot == 3  # MAV_AUTOPILOT_ARDUPILOTMEGA
