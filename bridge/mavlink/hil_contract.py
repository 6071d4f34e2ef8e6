"""The HIL link contract: what the simulator and the autopilot say to each other (PX4 simulator API).

Both ends, the in-process runner and the tests import this module, so a bit or a unit is written once.

Simulator -> autopilot (``SIM_TO_AUTOPILOT``):

- HIL_SENSOR: IMU and barometer. ``fields_updated`` names only the fields sampled for this message, in the
  groups below (``ACCEL_BITS`` ...). Units: xacc..zacc m/s^2 (FRD body), xgyro..zgyro rad/s, xmag..zmag
  gauss, abs_pressure hPa, pressure_alt m, temperature degC, ``time_usec`` the sensor time in us.
- ODOMETRY: the navigation fix (frame MAV_FRAME_LOCAL_NED, child MAV_FRAME_BODY_FRD): position m, body
  velocity m/s, attitude quaternion.
- HIL_GPS (at the surface only): lat/lon degE7, alt mm, velocities cm/s.
- SCALED_PRESSURE: press_abs hPa, temperature cdegC.
- NAMED_VALUE_INT ``LEAK_NAME`` (value 0/1): the leak probe.
- HIL_STATE_QUATERNION: truth, for logs only; the autopilot counts it and never steers by it (``TRUTH``).

Autopilot -> simulator (``AUTOPILOT_TO_SIM``):

- HIL_ACTUATOR_CONTROLS: ``controls`` normalised to [-1, 1] per thruster or motor (16 slots), ``flags`` the
  lockstep bits below, ``time_usec`` echoing the HIL_SENSOR it answers.
- HEARTBEAT: over UDP, the client's first datagram, from which the simulator learns its address. PX4's
  simulator_mavlink sends one on connecting over TCP too (the simulator counts it).
- COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL (``SET_MESSAGE_INTERVAL``): PX4 asks for HIL_STATE_QUATERNION
  (param1 = its message id, param2 = the interval in us, 5000 = 200 Hz; -1 off, 0 the default) right after
  connecting; the simulator sends the truth at that rate from then on. Our autopilot never sends it.

Lockstep: the simulator owns time. For each lockstep period it sends HIL_SENSOR(time_usec = t) and steps the
physics only after the autopilot answered with HIL_ACTUATOR_CONTROLS(time_usec == t, flags & LOCKSTEP).
The first HIL_SENSOR is at one lockstep period (``time_usec`` 0 is "no time" to PX4). A client that does not
answer before its own modules run (PX4: its first answer comes ~7 sim s in) is free-run until its first
LOCKSTEP answer (vehicle_sim.simulator, "Start-up"); in real time the flags are not looked at.

- ``LOCKSTEP = 1`` (bit 0): the answer belongs to the lockstep exchange of step ``time_usec`` (PX4's bit).
- ``CAN_SENT = 2`` (bit 1, this project's extension): before answering, the autopilot broadcast exactly one
  esc.RawCommand for this step; the simulator also waits (bounded) until its ESC nodes received it.

Times are integer microseconds (MAVLink ``time_usec``) to keep the step arithmetic exact.

What the link does to values (``imu_on_wire``, ``f32_on_wire``, ``pressure_on_wire``, ``gps_on_wire``): the
float32 fields and the integer units above, as the receiving end reads them back. The in-process scenario
runner, which models the link without sending it, feeds the autopilot through these, so both run paths see
the same numbers; tests/bridge/mavlink/test_hil_contract.py holds each against a pymavlink round trip.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pymavlink.dialects.v20 import common as _mav

SIM_TO_AUTOPILOT = frozenset(
    {"HIL_SENSOR", "ODOMETRY", "HIL_GPS", "SCALED_PRESSURE", "NAMED_VALUE_INT", "HIL_STATE_QUATERNION"}
)
AUTOPILOT_TO_SIM = frozenset({"HIL_ACTUATOR_CONTROLS", "HEARTBEAT", "COMMAND_LONG"})
TRUTH = "HIL_STATE_QUATERNION"  # sent for logs; never an estimator input
SENSOR_MESSAGES = SIM_TO_AUTOPILOT - {TRUTH}  # what the autopilot may estimate from
LEAK_NAME = "LEAK"  # NAMED_VALUE_INT name of the leak probe (value 0 dry, 1 wet)
MAX_CONTROLS = 16  # HIL_ACTUATOR_CONTROLS.controls length

# HIL_SENSOR fields_updated groups (HIL_SENSOR_UPDATED_FLAGS)
ACCEL_BITS = _mav.HIL_SENSOR_UPDATED_XACC | _mav.HIL_SENSOR_UPDATED_YACC | _mav.HIL_SENSOR_UPDATED_ZACC
GYRO_BITS = _mav.HIL_SENSOR_UPDATED_XGYRO | _mav.HIL_SENSOR_UPDATED_YGYRO | _mav.HIL_SENSOR_UPDATED_ZGYRO
IMU_BITS = ACCEL_BITS | GYRO_BITS
MAG_BITS = _mav.HIL_SENSOR_UPDATED_XMAG | _mav.HIL_SENSOR_UPDATED_YMAG | _mav.HIL_SENSOR_UPDATED_ZMAG
ABS_PRESSURE_BIT = _mav.HIL_SENSOR_UPDATED_ABS_PRESSURE  # the bit a reader of abs_pressure tests
BARO_BITS = ABS_PRESSURE_BIT | _mav.HIL_SENSOR_UPDATED_PRESSURE_ALT | _mav.HIL_SENSOR_UPDATED_TEMPERATURE

# HIL_ACTUATOR_CONTROLS flags
LOCKSTEP = 1
CAN_SENT = 2

DEFAULT_PERIOD_US = 4000  # the IMU period at 250 Hz

# client -> simulator requests (PX4's simulator_mavlink)
SET_MESSAGE_INTERVAL = _mav.MAV_CMD_SET_MESSAGE_INTERVAL  # 511, in COMMAND_LONG
HIL_STATE_QUATERNION_ID = _mav.MAVLINK_MSG_ID_HIL_STATE_QUATERNION  # 115


def truth_rate_request(command: int, param1: float, param2: float) -> float | None:
    """The HIL_STATE_QUATERNION rate (Hz) a COMMAND_LONG asks for, or None when it asks for something else.

    SET_MESSAGE_INTERVAL(param1 = 115, param2 = interval us): 1e6 / interval; -1 (off) gives 0.0; 0 (the
    default) gives None (keep the current rate). A request with a non-finite param1 or param2 (hostile or
    corrupt input) asks for nothing: None."""
    if not (math.isfinite(param1) and math.isfinite(param2)):
        return None
    if int(command) != SET_MESSAGE_INTERVAL or round(param1) != HIL_STATE_QUATERNION_ID:
        return None
    if param2 == 0:  # "default"
        return None
    if param2 < 0:
        return 0.0
    return 1e6 / float(param2)


def make_flags(lockstep: bool = True, can_sent: bool = False) -> int:
    """Flags word of a HIL_ACTUATOR_CONTROLS answer."""
    return (LOCKSTEP if lockstep else 0) | (CAN_SENT if can_sent else 0)


def is_lockstep(flags: int) -> bool:
    """True when bit 0 (LOCKSTEP) is set."""
    return bool(int(flags) & LOCKSTEP)


def can_sent(flags: int) -> bool:
    """True when bit 1 (CAN_SENT) is set."""
    return bool(int(flags) & CAN_SENT)


def answers_step(time_usec: int, flags: int, step_time_usec: int) -> bool:
    """True when HIL_ACTUATOR_CONTROLS(time_usec, flags) answers HIL_SENSOR(step_time_usec) in lockstep."""
    return is_lockstep(flags) and int(time_usec) == int(step_time_usec)


def period_us(rate_hz: float) -> int:
    """Lockstep period in whole microseconds for a sensor rate in Hz (rounded; must be >= 1 us)."""
    if not rate_hz > 0.0 or rate_hz == float("inf"):
        raise ValueError(f"rate must be a positive finite number of Hz, got {rate_hz!r}")
    p = round(1e6 / rate_hz)
    if p < 1:
        raise ValueError(f"rate {rate_hz} Hz gives a period below 1 us")
    return int(p)


# --------------------------------------------------------------------------------- values through the wire
@njit(cache=True, fastmath=False)
def f32_on_wire(a, out) -> None:
    """out[i] = float64(float32(a[i])): a vector through float32 fields (ODOMETRY position, velocity, q),
    rounded to nearest, ties to even."""
    for i in range(a.shape[0]):
        out[i] = np.float32(a[i])


@njit(cache=True, fastmath=False)
def imu_on_wire(accel, gyro, mag, out) -> None:
    """One IMU sample through HIL_SENSOR's float32 fields: out (9) = [accel (3), gyro (3), mag (3)], each
    float64(float32(x)) (mag may be any 3-vector when the sample has none)."""
    for i in range(3):
        out[i] = np.float32(accel[i])
        out[3 + i] = np.float32(gyro[i])
        out[6 + i] = np.float32(mag[i])


@njit(cache=True, fastmath=False)
def pressure_on_wire(pa: float) -> float:
    """An absolute pressure (Pa) through HIL_SENSOR.abs_pressure (float32 hPa), back in Pa (compiled: the
    in-process fused instant calls it too, hil.run.fused_inprocess)."""
    return np.float64(np.float32(pa / 100.0)) * 100.0


def gps_on_wire(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    """A position through HIL_GPS (lat/lon int degE7, alt int mm), back in deg, deg, m."""
    return round(lat_deg * 1e7) * 1e-7, round(lon_deg * 1e7) * 1e-7, round(alt_m * 1000.0) * 1e-3


_warm = False


def warm_up() -> None:
    """Load (or compile) the compiled wire values once per process, before a timed loop. Idempotent."""
    global _warm
    if not _warm:
        f32_on_wire(np.zeros(3), np.empty(3))
        imu_on_wire(np.zeros(3), np.zeros(3), np.zeros(3), np.empty(9))
        pressure_on_wire(0.0)
        _warm = True
