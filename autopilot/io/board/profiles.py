"""Board profiles: which of a flight controller's streams the autopilot reads, at what rates, and for what.

`profile(name, imu=..., baro=...)` gives a BoardProfile: its streams (message, MAVLink id, the rate we ask
for, the rate below which pre-arm refuses, its role and decoder), the HEARTBEAT it expects and, for older
ArduSub that ignores SET_MESSAGE_INTERVAL, the REQUEST_DATA_STREAM groups that carry the same messages.
The DVL's
messages (`DVL_STREAMS`) are not requested: the DVL driver pushes them at the DVL's rate.

Rates (requested; pre-arm minimum = half of it: at half rate the estimator still gets a sample every other
control step, below it the board or the link is not delivering):
- IMU 50 Hz: one fresh sample per control step of the 50 Hz loop (autopilot.core's underwater rate); the
  Mahony filter integrates the gyro at that rate (ArduSub streams at most ~50 Hz per message on a 115200
  baud USB link with the rest of its traffic).
- water pressure 20 Hz: the Bar30 (MS5837-30BA) at its highest resolution converts in ~18 ms per channel,
  two channels per reading, so ~25 Hz is its ceiling; depth control has ~1 Hz bandwidth.
- attitude 10 Hz (only used with attitude=board or for DVL dead reckoning), SYSTEM_TIME 1 Hz (reboot and
  time base), the enclosure barometer 2 Hz (status only).
- nav=board (ardusub): GLOBAL_POSITION_INT 10 Hz, ArduSub's own estimate (with a DVL wired to ArduSub, the
  BlueOS default, it is the DVL's fused position), taken relative to its EKF origin (GPS_GLOBAL_ORIGIN 1 Hz;
  its first HOME_POSITION until then); PX4's ODOMETRY 10 Hz: the navigation fix rate of the HIL link
  (vehicle_sim.sensors.navfix, 10 Hz).

ArduPilot's stream groups (GCS_Common.cpp): RAW_SENSORS (1) = RAW_IMU, SCALED_IMU2/3, SCALED_PRESSURE/2/3;
EXTRA1 (10) = ATTITUDE, AHRS2; EXTRA3 (12) = AHRS, SYSTEM_TIME, ...
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from autopilot.io.board import decode as d

MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4 = 3, 12
MAV_TYPE_SUBMARINE = 12
MAV_DATA_STREAM_RAW_SENSORS, MAV_DATA_STREAM_EXTRA1, MAV_DATA_STREAM_EXTRA3 = 1, 10, 12

IMU_HZ, PRESSURE_HZ, ATTITUDE_HZ, TIME_HZ, ENCLOSURE_HZ, NAV_HZ = 50.0, 20.0, 10.0, 1.0, 2.0, 10.0


@dataclass(frozen=True)
class Stream:
    """One message the autopilot reads: its name, MAVLink id, requested and minimum rates (Hz; 0 = not
    requested / not checked), role (imu, pressure, attitude, nav, time, enclosure, dvl) and decoders."""

    name: str
    msg_id: int
    rate_hz: float
    min_hz: float
    role: str
    stamp: Callable
    decode: Callable | None


@dataclass(frozen=True)
class BoardProfile:
    """A flight controller's streams (module docstring)."""

    name: str
    autopilot: int  # the MAV_AUTOPILOT its HEARTBEAT must say
    streams: tuple[Stream, ...]
    data_streams: tuple[tuple[int, float], ...] = ()  # REQUEST_DATA_STREAM (stream id, Hz) fallback

    def by_name(self) -> dict[str, Stream]:
        return {s.name: s for s in self.streams}


DVL_STREAMS = (
    Stream("VISION_POSITION_DELTA", 11011, 0.0, 0.0, "dvl", lambda m: None, d.vision_position_delta),
    Stream("GLOBAL_VISION_POSITION_ESTIMATE", 101, 0.0, 0.0, "dvl", d.stamp_usec, d.global_vision_position),
    Stream("VISION_SPEED_ESTIMATE", 103, 0.0, 0.0, "dvl", d.stamp_usec, d.vision_speed),
    Stream("DISTANCE_SENSOR", 132, 0.0, 0.0, "dvl", d.stamp_ms, d.distance_sensor),
)

ARDUSUB_IMUS = {"RAW_IMU": 27, "SCALED_IMU2": 116, "SCALED_IMU3": 129}
ARDUSUB_BAROS = {1: ("SCALED_PRESSURE", 29), 2: ("SCALED_PRESSURE2", 137), 3: ("SCALED_PRESSURE3", 143)}


def _ardusub(imu: str, baro: int, nav: str = "dvl") -> BoardProfile:
    if imu not in ARDUSUB_IMUS:
        raise ValueError(f"imu={imu}: the ardusub profile reads one of {', '.join(ARDUSUB_IMUS)}")
    if baro not in ARDUSUB_BAROS:
        raise ValueError(f"baro={baro}: the water pressure sensor is baro 1, 2 or 3 (the Bar30 is usually 2)")
    water, water_id = ARDUSUB_BAROS[baro]
    stamp_imu = d.stamp_us if imu == "RAW_IMU" else d.stamp_ms
    streams = [
        Stream(imu, ARDUSUB_IMUS[imu], IMU_HZ, IMU_HZ / 2, "imu", stamp_imu, d.scaled_imu),
        Stream(water, water_id, PRESSURE_HZ, PRESSURE_HZ / 2, "pressure", d.stamp_ms, d.water_pressure),
        Stream("ATTITUDE", 30, ATTITUDE_HZ, 0.0, "attitude", d.stamp_ms, d.attitude_euler),
        Stream("SYSTEM_TIME", 2, TIME_HZ, 0.0, "time", d.stamp_ms, None),
    ]
    if baro != 1:  # the board's own barometer, the enclosure's pressure
        streams.append(Stream("SCALED_PRESSURE", 29, ENCLOSURE_HZ, 0.0, "enclosure", d.stamp_ms,
                              d.enclosure_pressure))  # fmt: skip
    streams.append(Stream("AHRS2", 178, 0.0, 0.0, "attitude2", lambda m: None, d.attitude_euler))
    if nav == "board":  # ArduSub's own estimate as the fix (a DVL wired to ArduSub, or SITL's GPS)
        streams.append(Stream("GLOBAL_POSITION_INT", 33, NAV_HZ, 0.0, "nav", d.stamp_ms, d.global_position))
        # the EKF origin is fixed once set; ArduPilot moves its home with the vehicle while disarmed (and
        # ArduSub stays disarmed here), so the home is only a stand-in until the origin is known
        streams.append(Stream("GPS_GLOBAL_ORIGIN", 49, TIME_HZ, 0.0, "origin", d.stamp_us, d.home_position))
        streams.append(Stream("HOME_POSITION", 242, TIME_HZ, 0.0, "home", d.stamp_us, d.home_position))
    elif nav != "dvl":
        raise ValueError(
            f"nav={nav}: the fix comes from the DVL's messages (dvl) or ArduSub's estimate (board)"
        )
    groups = (
        (MAV_DATA_STREAM_RAW_SENSORS, IMU_HZ),
        (MAV_DATA_STREAM_EXTRA1, ATTITUDE_HZ),
        (MAV_DATA_STREAM_EXTRA3, TIME_HZ),
    )
    return BoardProfile("ardusub", MAV_AUTOPILOT_ARDUPILOTMEGA, tuple(streams), groups)


def _px4(imu: str, baro: int) -> BoardProfile:
    if imu not in ("", "HIGHRES_IMU"):
        raise ValueError(f"imu={imu}: the px4 profile reads HIGHRES_IMU")
    if baro not in (0, 1):
        raise ValueError(f"baro={baro}: the px4 profile reads SCALED_PRESSURE (baro=1)")
    streams = (
        Stream("HIGHRES_IMU", 105, IMU_HZ, IMU_HZ / 2, "imu", d.stamp_us, d.highres_imu),
        Stream("SCALED_PRESSURE", 29, PRESSURE_HZ, PRESSURE_HZ / 2, "pressure", d.stamp_ms, d.water_pressure),
        Stream("ATTITUDE_QUATERNION", 31, ATTITUDE_HZ, 0.0, "attitude", d.stamp_ms, d.attitude_quaternion),
        Stream("ODOMETRY", 331, NAV_HZ, 0.0, "nav", d.stamp_us, d.odometry),
    )
    return BoardProfile("px4", MAV_AUTOPILOT_PX4, streams)


PROFILES = {"ardusub": _ardusub, "px4": _px4}


def profile(name: str, imu: str = "", baro: int = 0, nav: str = "dvl") -> BoardProfile:
    """The named profile with its options (imu: the IMU message, baro: the water sensor's index, nav
    (ardusub): dvl = the DVL's messages, board = ArduSub's LOCAL_POSITION_NED); ValueError (one line) for an
    unknown name or option."""
    try:
        make = PROFILES[name]
    except KeyError:
        raise ValueError(f"profile={name}: known profiles are {', '.join(PROFILES)}") from None
    if name == "ardusub":
        return make(imu or "SCALED_IMU2", baro or 2, nav or "dvl")
    if nav not in ("", "dvl"):
        raise ValueError(f"nav={nav}: the px4 profile's fix is its ODOMETRY")
    return make(imu, baro)
