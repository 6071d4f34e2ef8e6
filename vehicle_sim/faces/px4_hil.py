"""HIL link, simulator side: PX4's simulator MAVLink API (MAVLink 2, common dialect).

The simulator listens (TCP 4560 on 127.0.0.1 by default, UDP or a serial port for HITL as options: any
bridge.mavlink.endpoint); the autopilot is the client.
Out: HIL_SENSOR (IMU + abs_pressure in hPa, ``fields_updated`` = only the fields sampled for this message),
ODOMETRY (the navigation fix: frame MAV_FRAME_LOCAL_NED, child MAV_FRAME_BODY_FRD, body velocity),
HIL_GPS (surface only), SCALED_PRESSURE, HIL_STATE_QUATERNION (truth, for logs). In: HIL_ACTUATOR_CONTROLS
(controls -1..1 per thruster, flags per bridge.mavlink.hil_contract), HEARTBEAT (counted) and COMMAND_LONG
SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION (PX4 asks for 200 Hz on connecting: ``truth_rate_hz``, which
the loop hands to the core). Leak probe: NAMED_VALUE_INT "LEAK",
value 0/1 (``HilServer.leak``), once per LEAK_PERIOD_US of sim time and at once on a change or a new client,
sent before the tick's HIL_SENSOR.

Robustness: junk bytes, CRC failures, unknown ids, NaN/inf or out-of-range controls are ignored and counted
(``HilServer.counters``); nothing here raises on bad input. A client may disconnect and reconnect.

The message builders (``hil_sensor_msg`` ...) are pure functions of sensor samples: SI in, MAVLink units out
(hPa, degE7, mm, cm/s, mG, cdegC).

Barometer (``baro``, ``BARO_MODES``): what HIL_SENSOR's abs_pressure / pressure_alt report for a water
pressure sensor. ``water`` (default): the water pressure as the sensor reads it (a Bar30; our autopilot
estimates depth from it). ``air``: the pressure an air barometer would read at the same height
(vehicle_sim.sensors.pressure.equivalent_air_pressure), for PX4: its EKF2 turns abs_pressure into an ISA
altitude, so water pressure reads -933 m at 1.17 m depth and fails its height checks (docs/px4.md).
SCALED_PRESSURE keeps the water pressure in both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from bridge.mavlink.codec import MavCodec, accept_mask, field_slice, mavlink2
from bridge.mavlink.endpoint import Endpoint, open_server
from bridge.mavlink.hil_contract import BARO_BITS, IMU_BITS, MAG_BITS, truth_rate_request
from bridge.mavlink.hil_frames import HIL_TYPES as PLANS_CLASSES
from bridge.mavlink.hil_frames import PLAN_INDEX, PLANS, encode_frame, encode_hil_sensor, scan_frames
from bridge.mavlink.hil_frames import warm_up as warm_frames
from common.geo import DEFAULT_ORIGIN, GeoOrigin
from vehicle_sim.faces.face import SensorFace
from vehicle_sim.sensors.gps import GpsSample
from vehicle_sim.sensors.imu import ImuSample
from vehicle_sim.sensors.navfix import NavFixSample
from vehicle_sim.sensors.pressure import (
    G_STANDARD,
    PressureSample,
    PressureSpec,
    equivalent_air_pressure,
    isa_altitude,
)
from vehicle_sim.sensors.suite import SensorFrame
from vehicle_sim.sensors.truth import Truth

LEAK_PERIOD_US = 1_000_000  # NAMED_VALUE_INT "LEAK" rate: 1 Hz of sim time
MAX_CONTROLS = 16  # HIL_ACTUATOR_CONTROLS.controls length
CONTROL_TOLERANCE = 1e-6  # |c| up to 1 + this is clipped to 1; beyond it the message is rejected
# message sets (vehicle-sim --hil-profile; byte budgets in docs/px4-hitl.md). lean: what PX4's mavlink
# receiver uses in HITL (HIL_SENSOR, HIL_GPS, ODOMETRY) and our leak probe; full adds SCALED_PRESSURE (PX4
# ignores it; the pressure is in HIL_SENSOR) and HIL_STATE_QUATERNION (truth: PX4 logs it as ground truth)
HIL_PROFILES = ("full", "lean")
BARO_MODES = ("water", "air")  # HIL_SENSOR's pressure: as the water sensor reads it, or as air (module doc)

_F = mavlink2
SENSOR_PLAN = PLAN_INDEX[_F.MAVLink_hil_sensor_message]  # HIL_SENSOR's row of hil_frames.PLANS
_ODOMETRY_PLAN = PLAN_INDEX[_F.MAVLink_odometry_message]
_ODO_FRAME, _ODO_CHILD = float(_F.MAV_FRAME_LOCAL_NED), float(_F.MAV_FRAME_BODY_FRD)  # (odometry_wire's)
_ODO_ESTIMATOR = float(_F.MAV_ESTIMATOR_TYPE_VISION)
_TRUTH_PLAN = PLAN_INDEX[_F.MAVLink_hil_state_quaternion_message]
_PRESSURE_PLAN = PLAN_INDEX[_F.MAVLink_scaled_pressure_message]  # (wire order = constructor order)
_CONTROLS_ONLY = accept_mask([_F.MAVLink_hil_actuator_controls_message])  # the rest goes to pymavlink
_CONTROLS_COLS = field_slice(_F.MAVLink_hil_actuator_controls_message, "controls")
_MODE_COL = field_slice(_F.MAVLink_hil_actuator_controls_message, "mode").start
_LIMIT = 1.0 + CONTROL_TOLERANCE  # (validate_controls' bound)
_FRAME_ROOM = 280  # bytes a frame may take in the outgoing buffer (MAVLink 2 at most, with a signature)


def _floats(x) -> list[float]:
    """A float64 vector's values as Python floats (ndarray.tolist: no per-element float() call)."""
    return x.tolist() if isinstance(x, np.ndarray) and x.dtype == np.float64 else [float(v) for v in x]


def _i16(x: float) -> int:
    """x rounded (half to even) and clamped to int16; round() raises on NaN/inf as it always did."""
    r = round(x)
    return r if -32768 <= r <= 32767 else (32767 if r > 0 else -32768)  # (chained compares: no calls)


def _u16(x: float, unknown: int = 65535) -> int:
    if not math.isfinite(x):
        return unknown
    return int(max(0, min(65534, round(x))))


# --------------------------------------------------------------------------------------------- builders
def hil_sensor_args(
    t_us: int,
    imu: ImuSample,
    pressure: PressureSample | None,
    pressure_fresh: bool,
    pspec: PressureSpec,
    baro: str = "water",
) -> tuple:
    """HIL_SENSOR at ``t_us``. ``pressure`` is the latest pressure sample (sent with its bits only if fresh).

    Units: m/s^2, rad/s, gauss, abs_pressure hPa, pressure_alt m (water: -depth from the pressure; air: the
    ISA altitude AMSL of the pressure), degC. baro: BARO_MODES (module doc).
    """
    baro_fresh = pressure is not None and pressure_fresh
    return _hil_sensor_args(t_us, imu, pressure_fields(pressure, pspec, baro), baro_fresh)


def pressure_fields(
    pressure: PressureSample | None, pspec: PressureSpec, baro: str = "water"
) -> tuple[float, float, float]:
    """HIL_SENSOR's (abs_pressure hPa, pressure_alt m, temperature degC) of a pressure sample (0s: None).
    baro "air": a water sample as the equivalent air pressure and its ISA altitude (module doc)."""
    if pressure is None:
        return 0.0, 0.0, 0.0
    p = pressure.abs_pressure_pa
    if baro == "air" and pspec.medium == "water":
        pa = equivalent_air_pressure(p, pspec)
        return pa / 100.0, isa_altitude(pa), pressure.temperature_c
    return p / 100.0, pspec.altitude_from(p), pressure.temperature_c


def _hil_sensor_args(t_us: int, imu: ImuSample, pfields: tuple, baro_fresh: bool) -> tuple:
    """hil_sensor_args with the pressure fields given (pressure_fields) and the baro bits' condition."""
    bits = (IMU_BITS if imu.fresh else 0) | (MAG_BITS if imu.mag_fresh else 0)
    if baro_fresh:
        bits |= BARO_BITS
    ax, ay, az = _floats(imu.accel)
    wx, wy, wz = _floats(imu.gyro)
    mx, my, mz = _floats(imu.mag)
    p_hpa, alt, temp = pfields
    return (int(t_us), ax, ay, az, wx, wy, wz, mx, my, mz, p_hpa, 0.0, alt, temp, bits, 0)


def hil_sensor_msg(
    t_us: int, imu: ImuSample, pressure: PressureSample | None, pressure_fresh: bool, pspec: PressureSpec
) -> mavlink2.MAVLink_hil_sensor_message:
    """The message of ``hil_sensor_args`` (same arguments)."""
    return mavlink2.MAVLink_hil_sensor_message(*hil_sensor_args(t_us, imu, pressure, pressure_fresh, pspec))


def leak_args(t_us: int, leak: bool) -> tuple:
    """NAMED_VALUE_INT "LEAK" = 1 (leak detected) or 0; time_boot_ms = sim time."""
    return (int(t_us // 1000) & 0xFFFFFFFF, b"LEAK", int(bool(leak)))


def leak_msg(t_us: int, leak: bool) -> mavlink2.MAVLink_named_value_int_message:
    """The message of ``leak_args`` (same arguments)."""
    return mavlink2.MAVLink_named_value_int_message(*leak_args(t_us, leak))


_COV_DIAG = (0, 6, 11, 15, 18, 20)  # the diagonal's places in a 6x6 covariance's row-major upper triangle


def _upper_tri_diag(d: list[float]) -> list[float]:
    """21-element row-major upper triangle of a 6x6 covariance with the diagonal ``d`` (6 floats)."""
    out = [0.0] * 21
    for i, x in zip(_COV_DIAG, d, strict=True):
        out[i] = x
    return out


def odometry_wire(fix: NavFixSample) -> list:
    """ODOMETRY's wire-order values (pymavlink's field order: the 64-bit time, floats, then the bytes) of
    the navigation fix; ``odometry_args`` is the same in constructor order. Plain list building: the
    encoder frames it in one compiled call (no per-field wire_values pass)."""
    ps = np.asarray(fix.position_std**2, dtype=np.float64).tolist()
    a, v, r = float(fix.attitude_std**2), float(fix.velocity_std**2), float(fix.rate_std**2)
    return [
        round(fix.t_s * 1e6),
        *_floats(fix.position_ned)[:3],
        *_floats(fix.q_wxyz),
        *_floats(fix.velocity_body)[:3],
        *_floats(fix.rates_body)[:3],
        *_upper_tri_diag([*ps, a, a, a]),
        *_upper_tri_diag([v, v, v, r, r, r]),
        _F.MAV_FRAME_LOCAL_NED,
        _F.MAV_FRAME_BODY_FRD,
        0,
        _F.MAV_ESTIMATOR_TYPE_VISION,
        100,
    ]


_ODOMETRY_SIG = (  # odometry_frame's one signature: writable float64 vectors of any layout
    "int64(uint8[:], int64, int64[:, :], int64, int64, int64, float64, float64[:], float64[:], float64[:], "
    "float64[:], float64[:], float64, float64, float64)"
)


@njit(_ODOMETRY_SIG, cache=True)
def odometry_frame(buf, pos, plans, seq, sysid, compid, t_s, p, q, vel, rates, pstd, a, v, r):
    """ODOMETRY of a navigation fix framed at buf[pos] in one call: odometry_wire's values (its
    covariances with the variances a, v, r as it squares them, position_std squared as numpy's ``**2``,
    x * x) straight into hil_frames.encode_frame. Returns the end, or -1 when odometry_wire would judge
    them (a non-finite time: round() raises; vectors of other lengths) or the frame cannot be framed: the
    caller then frames the fix the general way. One signature, compiled at import (explicit): a call of
    other argument types raises TypeError instead of compiling a new one inside the loop."""
    if p.shape[0] < 3 or q.shape[0] != 4 or vel.shape[0] < 3 or rates.shape[0] < 3 or pstd.shape[0] != 3:
        return -1
    t = t_s * 1e6
    if not np.isfinite(t):
        return -1
    w = np.zeros(61)
    w[0] = np.rint(t)  # round(): half to even
    for i in range(3):
        w[1 + i] = p[i]
        w[8 + i] = vel[i]
        w[11 + i] = rates[i]
    for i in range(4):
        w[4 + i] = q[i]
    # the covariances' diagonals (_upper_tri_diag's places _COV_DIAG) from wire position 14 and 35
    w[14], w[20], w[25] = pstd[0] * pstd[0], pstd[1] * pstd[1], pstd[2] * pstd[2]
    w[29], w[32], w[34] = a, a, a
    w[35], w[41], w[46] = v, v, v
    w[50], w[53], w[55] = r, r, r
    w[56], w[57], w[59], w[60] = _ODO_FRAME, _ODO_CHILD, _ODO_ESTIMATOR, 100.0
    return encode_frame(buf, pos, plans, _ODOMETRY_PLAN, w, seq, sysid, compid)


def _odometry_args_of(w: list) -> tuple:
    """ODOMETRY's constructor arguments of its wire-order values (odometry_wire)."""
    return (w[0], w[56], w[57], w[1], w[2], w[3], w[4:8], *w[8:14], w[14:35], w[35:56], w[58], w[59], w[60])


def odometry_args(fix: NavFixSample) -> tuple:
    """ODOMETRY of the navigation fix: position NED (m), q body FRD -> NED, velocity and rates body FRD."""
    return _odometry_args_of(odometry_wire(fix))


def odometry_msg(fix: NavFixSample) -> mavlink2.MAVLink_odometry_message:
    """The message of ``odometry_args`` (same arguments)."""
    return mavlink2.MAVLink_odometry_message(*odometry_args(fix))


def hil_gps_args(gps: GpsSample, origin: GeoOrigin) -> tuple:
    """HIL_GPS: 3D fix, lat/lon degE7, alt mm AMSL (-depth), eph/epv and velocities in cm(/s), cog cdeg."""
    n, e, d = (float(x) for x in gps.position_ned)
    lat, lon, alt = origin.to_geodetic(n, e, d)
    vn, ve, vd = (float(x) for x in gps.velocity_ned)
    speed = math.hypot(vn, ve)
    cog = _u16((math.degrees(math.atan2(ve, vn)) % 360.0) * 100.0) if speed > 0.05 else 65535
    return (
        round(gps.t_s * 1e6),
        3,
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt * 1000.0),
        _u16(gps.horizontal_std_m * 100.0),
        _u16(gps.vertical_std_m * 100.0),
        _u16(speed * 100.0),
        _i16(vn * 100.0),
        _i16(ve * 100.0),
        _i16(vd * 100.0),
        min(cog, 35999) if cog != 65535 else cog,
        int(gps.satellites),
        0,
        0,
    )


def hil_gps_msg(gps: GpsSample, origin: GeoOrigin) -> mavlink2.MAVLink_hil_gps_message:
    """The message of ``hil_gps_args`` (same arguments)."""
    return mavlink2.MAVLink_hil_gps_message(*hil_gps_args(gps, origin))


def scaled_pressure_args(p: PressureSample) -> tuple:
    """SCALED_PRESSURE: press_abs hPa, temperature cdegC, time_boot_ms = sim time."""
    return (int(p.t_s * 1000.0), p.abs_pressure_pa / 100.0, 0.0, _i16(p.temperature_c * 100.0), 0)


def scaled_pressure_msg(p: PressureSample) -> mavlink2.MAVLink_scaled_pressure_message:
    """The message of ``scaled_pressure_args`` (same arguments)."""
    return mavlink2.MAVLink_scaled_pressure_message(*scaled_pressure_args(p))


def hil_state_quaternion_wire(truth: Truth, origin: GeoOrigin, g: float = G_STANDARD) -> list:
    """HIL_STATE_QUATERNION (truth) as its wire-order values (here also the constructor's order, the
    quaternion flattened): q body->NED, body rates rad/s, lat/lon degE7, alt mm, v NED cm/s, specific force
    mG (body FRD)."""
    n, e, d = _floats(truth.p_ned)[:3]
    lat, lon, alt = origin.to_geodetic(n, e, d)
    vn, ve, vd = _floats(truth.v_ned)
    fx, fy, fz = _floats(truth.specific_force_body)  # mG below: the same float64 operations as numpy's
    return [
        round(truth.t_s * 1e6),
        *_floats(truth.q_wxyz),
        *_floats(truth.nu[3:6]),
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt * 1000.0),
        _i16(vn * 100.0),
        _i16(ve * 100.0),
        _i16(vd * 100.0),
        0,
        0,
        _i16(fx / g * 1000.0),
        _i16(fy / g * 1000.0),
        _i16(fz / g * 1000.0),
    ]


def hil_state_quaternion_args(truth: Truth, origin: GeoOrigin, g: float = G_STANDARD) -> tuple:
    """``hil_state_quaternion_wire`` in constructor order (the quaternion as a list)."""
    return _truth_args_of(hil_state_quaternion_wire(truth, origin, g))


def _truth_args_of(w: list) -> tuple:
    """HIL_STATE_QUATERNION's constructor arguments of its wire-order values."""
    return (w[0], w[1:5], *w[5:])


def hil_state_quaternion_msg(
    truth: Truth, origin: GeoOrigin, g: float = G_STANDARD
) -> mavlink2.MAVLink_hil_state_quaternion_message:
    """The message of ``hil_state_quaternion_args`` (same arguments)."""
    return mavlink2.MAVLink_hil_state_quaternion_message(*hil_state_quaternion_args(truth, origin, g))


def _geodetic_scales(origin: GeoOrigin) -> tuple[float, float]:
    """The divisors GeoOrigin.to_geodetic divides north and east by (its meridian radius, its prime-vertical
    radius times the cosine of the origin's latitude), as it computes them: fixed per origin, so a caller
    converting every tick computes them once (tests/vehicle_sim/faces/test_hil_tick_frames.py holds
    to_geodetic as the oracle)."""
    rm, rn = origin._radii()
    return rm, rn * math.cos(math.radians(origin.lat_deg))


@njit(cache=True)
def _rint(x):
    """Python's round(x) of a finite float (half to even) as a float64 (np.rint: the same IEEE rounding)."""
    return np.rint(x)


@njit(cache=True)
def _i16k(x):
    """_i16 compiled: x rounded half to even, clamped to int16 (x finite)."""
    r = np.rint(x)
    return r if -32768.0 <= r <= 32767.0 else (32767.0 if r > 0.0 else -32768.0)


@njit(cache=True)
def tick_frames(
    buf, pos, plans, seq, sysid, compid, p_t_s, p_pa, p_temp_c, t_s, q, nu, lat, lon, alt, v_ned, sf, g,
    t_us, accel, gyro, mag, pfields, bits,
):  # fmt: skip
    """A tick's SCALED_PRESSURE, HIL_STATE_QUATERNION and HIL_SENSOR framed at buf[pos] in one call: the
    values of scaled_pressure_args, hil_state_quaternion_wire (lat/lon/alt of origin.to_geodetic and v_ned
    given: their arithmetic stays Python's and numpy's) and encode_hil_sensor, rounded as Python's round()
    and int() round them. Returns the end, or -1 when a value is not finite (the Python builders raise
    there) or a frame cannot be framed: the caller then frames the tick the general way (buf past pos is
    junk)."""
    # SCALED_PRESSURE: int(t_s * 1000) (truncation), hPa, 0, cdegC, 0
    tb, tc = p_t_s * 1000.0, p_temp_c * 100.0
    if not (np.isfinite(tb) and np.isfinite(tc)):
        return -1
    v = np.zeros(5)
    v[0] = np.trunc(tb)
    v[1] = p_pa / 100.0
    v[3] = _i16k(tc)
    end = encode_frame(buf, pos, plans, _PRESSURE_PLAN, v, seq, sysid, compid)
    if end < 0:
        return -1
    # HIL_STATE_QUATERNION in wire order (hil_state_quaternion_wire)
    w = np.zeros(19)
    w[0] = t_s * 1e6
    # (t, q 1-4, rates 5-7, lat lon alt 8-10, v 11-13, airspeeds 14-15 (0), acc 16-18)
    w[8], w[9], w[10] = lat * 1e7, lon * 1e7, alt * 1000.0
    w[11], w[12], w[13] = v_ned[0] * 100.0, v_ned[1] * 100.0, v_ned[2] * 100.0
    w[16], w[17], w[18] = sf[0] / g * 1000.0, sf[1] / g * 1000.0, sf[2] / g * 1000.0
    for i in (0, 8, 9, 10, 11, 12, 13, 16, 17, 18):
        if not np.isfinite(w[i]):
            return -1
    w[0], w[8], w[9], w[10] = _rint(w[0]), _rint(w[8]), _rint(w[9]), _rint(w[10])
    for i in (11, 12, 13, 16, 17, 18):
        w[i] = _i16k(w[i])
    for i in range(4):
        w[1 + i] = q[i]
    for i in range(3):
        w[5 + i] = nu[3 + i]
    end = encode_frame(buf, end, plans, _TRUTH_PLAN, w, seq, sysid, compid)
    if end < 0:
        return -1
    return encode_hil_sensor(
        buf, end, plans, SENSOR_PLAN, seq, sysid, compid, t_us, accel, gyro, mag, pfields, bits
    )


_tick_frames_warm = False


def warm_tick_frames() -> None:
    """Load (or compile) tick_frames once per process, with arguments of the real calls' types. Idempotent."""
    global _tick_frames_warm
    if _tick_frames_warm:
        return
    z3 = np.zeros(3)
    tick_frames(
        np.zeros(1024, np.uint8), 0, PLANS, 0, 1, 1, 0.004, 1e5, 10.0, 0.004, np.array([1.0, 0, 0, 0]),
        np.zeros(6), 63.4, 10.4, 0.0, z3, z3, G_STANDARD, 4000, z3, z3, z3, z3, IMU_BITS,
    )  # fmt: skip
    _tick_frames_warm = True


# --------------------------------------------------------------------------------------------- inbound
@dataclass(slots=True)
class ActuatorControls:
    """A validated HIL_ACTUATOR_CONTROLS: controls (n thrusters, each in [-1, 1]), time_usec, flags, mode.
    Not frozen: a frozen dataclass's __init__ costs ~0.8 us (object.__setattr__ per field), this ~0.2, and
    one is made for every answer; nobody changes one."""

    time_usec: int
    controls: np.ndarray
    flags: int
    mode: int


#: scan_controls' verdict per frame, and validate_controls' reason for each
CONTROLS_OK, CONTROLS_NON_FINITE, CONTROLS_OUT_OF_RANGE = 0, 1, 2
_VERDICTS = ("", "non-finite", "out-of-range")


@njit(cache=True)
def controls_verdict(vals, n, limit, out) -> int:
    """The rule for one HIL_ACTUATOR_CONTROLS's 16 channels vals: CONTROLS_NON_FINITE when any is not finite
    (a broken sender), CONTROLS_OUT_OF_RANGE when one of the first min(n, 16) lies beyond +-limit, else
    CONTROLS_OK with those channels clipped to [-1, 1] into out (-0.0 kept, as np.clip). validate_controls
    and scan_controls both judge by it."""
    for j in range(16):
        if not np.isfinite(vals[j]):
            return CONTROLS_NON_FINITE
    for j in range(min(n, 16)):
        x = vals[j]
        if x > limit or x < -limit:
            return CONTROLS_OUT_OF_RANGE
        out[j] = -1.0 if x < -1.0 else 1.0 if x > 1.0 else x
    return CONTROLS_OK


@njit(cache=True)
def scan_controls(data, plans, accept, mode_col, c0, n, limit):
    """The leading whole HIL_ACTUATOR_CONTROLS frames of data (uint8) as scan_frames finds them (``accept``:
    that type only), each judged by controls_verdict, in one call. Returns (bytes used, meta, controls):
    meta[k] = (verdict: CONTROLS_OK / _NON_FINITE / _OUT_OF_RANGE, time_usec, flags, mode) as int64 (time_usec
    and flags: the exact bits of the payload's words), controls[k] the first min(n, 16) channels clipped to
    [-1, 1] (-0.0 kept), valid only where the verdict is OK."""
    k, used, vals, info = scan_frames(data, plans, accept)
    meta = np.empty((k, 4), np.int64)
    out = np.empty((k, min(n, 16)))
    for f in range(k):
        meta[f, 1] = info[f, 4]
        meta[f, 2] = info[f, 5]
        meta[f, 3] = np.int64(vals[f, mode_col])
        meta[f, 0] = controls_verdict(vals[f, c0 : c0 + 16], n, limit, out[f])
    return used, meta, out


def validate_controls(
    time_usec: int, flags: int, mode: int, controls, n: int
) -> tuple[ActuatorControls | None, str]:
    """Check a HIL_ACTUATOR_CONTROLS's fields. Returns (controls, "") or (None, reason).

    All 16 channels must be finite (a NaN anywhere is a broken sender); the first ``n`` must lie in [-1, 1]
    (values within CONTROL_TOLERANCE beyond are clipped). The unused channels are not range-checked.
    """
    try:
        raw = np.asarray(controls, dtype=np.float64)
        vals = raw.tolist() if raw.ndim == 1 else None
        t = int(time_usec)
        flags, mode = int(flags), int(mode)
    except (TypeError, ValueError, AttributeError, OverflowError):
        return None, "malformed"
    if vals is None or len(vals) != MAX_CONTROLS:
        return None, "non-finite"
    c = np.empty(min(n, MAX_CONTROLS))
    verdict = controls_verdict(np.array(raw), n, _LIMIT, c)  # a writable copy: the one warmed signature
    if verdict:
        return None, _VERDICTS[verdict]
    return ActuatorControls(t, c, flags, mode), ""


@dataclass
class HilCounters:
    """What the link did. bad_bytes: junk/CRC-failed bytes; rejected_controls: NaN/inf/out-of-range."""

    bad_bytes: int = 0
    bad_frames: int = 0
    unknown_messages: int = 0
    other_messages: int = 0
    accepted_controls: int = 0
    rejected_controls: int = 0
    sent_messages: int = 0
    connections: int = 0
    disconnects: int = 0
    heartbeats: int = 0  # HEARTBEATs from the client (PX4 sends one on connecting)
    truth_requests: int = 0  # SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION (PX4 asks on connecting)


class HilServer(SensorFace):
    """The simulator's end of the HIL link: binds ``endpoint``, sends sensor frames, receives controls.

    n_controls: number of thrusters (the first n control channels). origin: home for lat/lon. baro: one of
    BARO_MODES (module doc). Raises OSError on bind failure (port in use), ValueError on a bad baro; nothing
    after construction raises on bad input.

    ``truth_rate_hz``: the HIL_STATE_QUATERNION rate the client asked for (None: it did not ask, 0: off);
    ``requested_truth`` is True once the current client asked (PX4's simulator_mavlink does on connecting).
    """

    def __init__(
        self,
        endpoint: Endpoint,
        n_controls: int,
        pressure_spec: PressureSpec | None = None,
        origin: GeoOrigin = DEFAULT_ORIGIN,
        system_id: int = 1,
        component_id: int = 51,
        profile: str = "full",
        baro: str = "water",
    ) -> None:
        if profile not in HIL_PROFILES:
            raise ValueError(f"HIL profile must be one of {', '.join(HIL_PROFILES)}, got {profile!r}")
        if baro not in BARO_MODES:
            raise ValueError(f"baro must be one of {', '.join(BARO_MODES)}, got {baro!r}")
        self.profile = profile
        self._extras = profile == "full"  # SCALED_PRESSURE and the truth stream
        self.board: str | None = None  # the peer's first HEARTBEAT, said once per new peer (notices)
        self._notices: list[str] = []
        self.baro = baro
        self.truth_rate_hz: float | None = None
        self.requested_truth = False
        self.endpoint = endpoint
        self.n_controls = int(n_controls)
        self.pressure_spec = pressure_spec or PressureSpec()
        self.origin = origin
        self._server = open_server(endpoint)
        self._codec = MavCodec(system_id, component_id)
        self._last_pressure: PressureSample | None = None
        self._pfields: tuple = (None, None, ())  # (pressure sample, spec, their HIL_SENSOR fields)
        self._geo: tuple = (None, 1.0, 1.0)  # (origin, its _geodetic_scales)
        self._water: tuple = (None, None)  # (pressure spec, control_block's [atmosphere_pa, rho g] of it)
        self.last_controls: ActuatorControls | None = None
        self.rejections: dict[str, int] = {}
        self._counters = HilCounters()
        self._buf = np.zeros(4096, np.uint8)  # the outgoing frames (held ticks too), sent as one write
        self._pos = 0
        self._held_count = 0
        warm_frames()
        warm_tick_frames()
        # loads (or compiles) scan_controls and validate_controls' kernel before any timed loop, on the types
        # poll hands them (the received bytes' read-only view; a private float64 copy); reads nothing
        warm = np.frombuffer(b"", np.uint8)
        scan_controls(warm, PLANS, _CONTROLS_ONLY, _MODE_COL, _CONTROLS_COLS.start, 1, _LIMIT)
        controls_verdict(np.zeros(MAX_CONTROLS), 1, _LIMIT, np.empty(1))
        self.leak = False  # the simulated leak probe (vehicle_sim.faults.board "leak" target)
        self._leak_sent: tuple[int, bool] | None = None  # (t_us, value) of the last LEAK message

    # -- state
    @property
    def address(self) -> tuple[str, int]:
        return self._server.address

    @property
    def connected(self) -> bool:
        return self._server.connected

    @property
    def counters(self) -> HilCounters:
        c, k = self._counters, self._codec.counters
        c.bad_bytes, c.bad_frames, c.unknown_messages = k.bad_bytes, k.bad_frames, k.unknown_messages
        c.connections, c.disconnects = self._server.connections, self._server.disconnects
        return c

    # -- inbound
    def poll(self, timeout_s: float = 0.0) -> tuple[list[ActuatorControls], bool]:
        """Read what arrived within ``timeout_s``. Returns (validated controls in order, new client?)."""
        data, new_client = self._server.poll(timeout_s)
        if new_client:
            self._codec.reset_parser()
            self._leak_sent = None  # tell the new client the probe state at once
            self.board = None
            self.requested_truth = False
        out: list[ActuatorControls] = []
        if not data:
            return out, new_client
        if self._codec.parser_empty():  # the usual read, only whole controls frames: one compiled call
            used, meta, ctl = scan_controls(
                np.frombuffer(data, np.uint8), PLANS, _CONTROLS_ONLY, _MODE_COL, _CONTROLS_COLS.start,
                self.n_controls, _LIMIT,
            )  # fmt: skip
            if used == len(data):
                self._codec.counters.messages += meta.shape[0]
                for k, (verdict, t_us, flags, mode) in enumerate(meta.view(np.uint64).tolist()):
                    if verdict:
                        why = _VERDICTS[verdict]
                        self._counters.rejected_controls += 1
                        self.rejections[why] = self.rejections.get(why, 0) + 1
                        continue
                    self._counters.accepted_controls += 1
                    self.last_controls = c = ActuatorControls(t_us, ctl[k], flags, mode)
                    out.append(c)
                return out, new_client
        frames, others = self._codec.decode_frames(data, _CONTROLS_ONLY)
        for m in others:
            self._other(m)
        vals, words = frames.vals, frames.word1 if frames.plans else ()
        for k, t_us in enumerate(frames.time_usec):  # (every frame here is a HIL_ACTUATOR_CONTROLS)
            row = vals[k]
            ctl, why = validate_controls(t_us, words[k], row[_MODE_COL], row[_CONTROLS_COLS], self.n_controls)
            if ctl is None:
                self._counters.rejected_controls += 1
                self.rejections[why] = self.rejections.get(why, 0) + 1
                continue
            self._counters.accepted_controls += 1
            self.last_controls = ctl
            out.append(ctl)
        return out, new_client

    def _saw_board(self, hb) -> None:
        hil = "on" if hb.base_mode & _F.MAV_MODE_FLAG_HIL_ENABLED else "off"
        ap = _F.enums["MAV_AUTOPILOT"].get(hb.autopilot)
        vt = _F.enums["MAV_TYPE"].get(hb.type)
        self.board = (
            f"sysid {hb.get_srcSystem()} autopilot {ap.name if ap else hb.autopilot} "
            f"type {vt.name if vt else hb.type} HIL mode {hil}"
        )
        hint = "" if hil == "on" else " (PX4 reads HIL_SENSOR only in HIL mode: set SYS_HITL = 1 and reboot)"
        self._notices.append(f"board on {self.endpoint}: HEARTBEAT {self.board}{hint}")

    def notices(self) -> list[str]:
        """One-line notices since the last call: a board (a HEARTBEAT) seen on the link; from a serial link
        also its byte budget exceeded or kept again, the device lost or back."""
        out, self._notices = self._notices, []
        more = getattr(self._server, "notices", None)
        return out + (more() if more is not None else [])

    def link_stats(self):
        """The serial link's SerialStats (budget, load, queued, dropped), None on TCP/UDP."""
        stats = getattr(self._server, "stats", None)
        return stats() if stats is not None else None

    def _other(self, msg) -> None:
        """A message that is not a control: HEARTBEAT and the truth-rate request are taken, the rest
        counted."""
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self._counters.heartbeats += 1
            if self.board is None:
                self._saw_board(msg)
            return
        if kind == "COMMAND_LONG":
            try:
                hz = truth_rate_request(msg.command, float(msg.param1), float(msg.param2))
            except (TypeError, ValueError, AttributeError, OverflowError):  # hostile fields: no request
                hz = None
            if hz is not None and math.isfinite(hz):
                self.truth_rate_hz = hz
                self.requested_truth = True
                self._counters.truth_requests += 1
                return
        self._counters.other_messages += 1

    # -- outbound
    def _room(self, frames: int = 1) -> None:
        """Room for ``frames`` more frames in the outgoing buffer (it grows when many ticks are held)."""
        while self._pos + frames * _FRAME_ROOM > self._buf.shape[0]:
            self._buf = np.concatenate([self._buf, np.zeros(self._buf.shape[0], np.uint8)])

    def _put(self, cls: type, args: tuple) -> None:
        """Frame one message (constructor args) into the outgoing buffer (bridge.mavlink.codec)."""
        self._room()
        self._pos = self._codec.encode_into(self._buf, self._pos, cls, args)
        self._held_count += 1

    def _put_wire(self, p: int, wire: list, args_of) -> None:
        """Frame one message of PLANS row ``p`` from its wire-order values in one compiled call
        (hil_frames.encode_frame); values it cannot frame go the general way (``args_of(wire)``: the
        constructor arguments, pymavlink judges them)."""
        self._room()
        seq, sysid, compid = self._codec.header
        try:
            vals = np.array(wire, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            vals = None
        end = -1 if vals is None else encode_frame(self._buf, self._pos, PLANS, p, vals, seq, sysid, compid)
        if end < 0:
            self._pos = self._codec.encode_into(self._buf, self._pos, PLANS_CLASSES[p], args_of(wire))
        else:
            self._pos = end
        self._held_count += 1

    def _put_odometry(self, fix: NavFixSample) -> None:
        """Frame the ODOMETRY of ``fix`` into the outgoing buffer in one compiled call (odometry_frame); a fix
        of other types or values it cannot take goes ``_put_wire``'s way (the same bytes, or pymavlink's
        judgement)."""
        self._room()
        seq, sysid, compid = self._codec.header
        a, v, r = float(fix.attitude_std**2), float(fix.velocity_std**2), float(fix.rate_std**2)
        try:
            end = odometry_frame(
                self._buf, self._pos, PLANS, seq, sysid, compid, fix.t_s, fix.position_ned, fix.q_wxyz,
                fix.velocity_body, fix.rates_body, fix.position_std, a, v, r,
            )  # fmt: skip
        except TypeError:  # not odometry_frame's signature (read-only or non-float64 vectors, ...)
            end = -1
        if end < 0:
            self._put_wire(_ODOMETRY_PLAN, odometry_wire(fix), _odometry_args_of)
        else:
            self._pos = end
            self._held_count += 1

    def _put_sensor(self, frame: SensorFrame) -> None:
        """Frame the HIL_SENSOR of ``frame`` into the outgoing buffer: one compiled call from the IMU
        sample's arrays (hil_frames.encode_hil_sensor); what it cannot frame goes the general way."""
        self._room()
        imu = frame.imu
        p, spec = self._last_pressure, self.pressure_spec
        if self._pfields[0] is not p or self._pfields[1] is not spec:  # once per pressure sample
            self._pfields = (p, spec, np.array(pressure_fields(p, spec, self.baro), dtype=np.float64))
        bits = (IMU_BITS if imu.fresh else 0) | (MAG_BITS if imu.mag_fresh else 0)
        if p is not None and frame.pressure is not None:
            bits |= BARO_BITS
        seq, sysid, compid = self._codec.header
        end = encode_hil_sensor(
            self._buf, self._pos, PLANS, SENSOR_PLAN, seq, sysid, compid, frame.t_us,
            imu.accel, imu.gyro, imu.mag, self._pfields[2], bits,
        )  # fmt: skip
        if end < 0:
            args = _hil_sensor_args(frame.t_us, imu, tuple(self._pfields[2].tolist()), bits & BARO_BITS != 0)
            self._pos = self._codec.encode_into(self._buf, self._pos, _F.MAVLink_hil_sensor_message, args)
        else:
            self._pos = end
        self._held_count += 1

    def leak_due_us(self) -> int:
        """Sim time (us) from which the next tick with an IMU sample also carries the leak probe's
        NAMED_VALUE_INT (LEAK_PERIOD_US after the last; -1, at once, when none went to this client or the
        probe changed since): what ``send_frame`` decides per tick, for a caller that frames ticks itself."""
        last = self._leak_sent
        if last is None or last[1] != self.leak:
            return -1
        return last[0] + LEAK_PERIOD_US

    def sensor_block(self, ticks: int) -> tuple:
        """For a caller that frames ``ticks`` HIL_SENSORs (no other message) into the outgoing buffer in
        its own compiled call with hil_frames.encode_hil_sensor (vehicle_sim.fused_tick): (buf, pos,
        pressure fields, seq, sysid, compid), room made for them and the pressure fields of the last
        pressure sample (as ``send_frame`` frames them). ``end_block`` then takes the new end."""
        self._room(ticks)
        p, spec = self._last_pressure, self.pressure_spec
        if self._pfields[0] is not p or self._pfields[1] is not spec:
            self._pfields = (p, spec, np.array(pressure_fields(p, spec, self.baro), dtype=np.float64))
        seq, sysid, compid = self._codec.header
        return self._buf, self._pos, self._pfields[2], seq, sysid, compid

    def end_block(self, end: int, framed: int, hold: bool, rest: SensorFrame | None = None) -> bool:
        """After ``sensor_block``: ``framed`` frames now end at buffer position ``end``; ``rest``, a tick
        the compiled framing could not take, is framed the general way (pymavlink judges its values); then
        what the buffer holds is sent unless ``hold`` (as ``send_frame``'s return)."""
        self._pos = end
        self._held_count += framed
        if rest is not None:
            self._put_sensor(rest)
        return self._send(hold, True)

    def control_block_ok(self) -> bool:
        """Whether a control tick (pressure, truth and IMU) is framed as ``control_block`` frames it: the
        SCALED_PRESSURE and truth stream on, the pressure a water sensor's sent as water. Changes nothing."""
        return self._extras and self.baro != "air" and self.pressure_spec.medium == "water"

    def control_block(self) -> tuple:
        """For a caller that frames a control tick's SCALED_PRESSURE, HIL_STATE_QUATERNION and HIL_SENSOR
        itself, as ``_put_tick`` frames them (vehicle_sim.fused_tick; after ``control_block_ok``): (buf, pos,
        seq, sysid, compid, water) with room made for the three, water = [atmosphere_pa, rho g] of the
        pressure spec (HIL_SENSOR's pressure_alt = -(p - atmosphere) / (rho g), pressure_fields' water case).
        ``end_control`` then takes the new end."""
        spec = self.pressure_spec
        w = self._water
        if w[0] is not spec:  # once per spec: rho g as depth_from_pressure multiplies it
            w = self._water = (spec, np.array([spec.atmosphere_pa, spec.rho_kg_m3 * spec.g]))
        self._room(3)
        seq, sysid, compid = self._codec.header
        return self._buf, self._pos, seq, sysid, compid, w[1]

    def geodetic(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        """origin.to_geodetic(n, e, d) with the origin's radii kept (_geodetic_scales): the same operations,
        the same bits."""
        o, rm, k = self._geo
        if o is not self.origin:  # once per origin
            o, rm, k = self._geo = (self.origin, *_geodetic_scales(self.origin))
        return o.lat_deg + math.degrees(n / rm), o.lon_deg + math.degrees(e / k), o.alt_m - d

    def end_control(self, end: int, pressure: PressureSample, pfields: np.ndarray) -> None:
        """After ``control_block``: the three frames end at ``end``; ``pressure`` is the last pressure sample
        and ``pfields`` its HIL_SENSOR fields (pressure_fields' values, as ``send_frame`` keeps them)."""
        self._last_pressure = pressure
        self._pfields = (pressure, self.pressure_spec, pfields)
        self._pos = end
        self._held_count += 3

    def _put_tick(self, frame: SensorFrame, truth: Truth) -> bool:
        """The tick's SCALED_PRESSURE, HIL_STATE_QUATERNION and HIL_SENSOR (``frame`` with its pressure and
        IMU samples, the pressure the last one) in one compiled call (tick_frames): the same bytes as
        ``_put_wire``, ``_put_wire`` and ``_put_sensor`` one after the other. False, nothing framed, when a
        value is one only those can judge."""
        self._room(3)
        p, spec, imu = frame.pressure, self.pressure_spec, frame.imu
        if self._pfields[0] is not p or self._pfields[1] is not spec:  # once per pressure sample
            self._pfields = (p, spec, np.array(pressure_fields(p, spec, self.baro), dtype=np.float64))
        bits = (IMU_BITS if imu.fresh else 0) | (MAG_BITS if imu.mag_fresh else 0) | BARO_BITS
        n, e, d = _floats(truth.p_ned)[:3]
        lat, lon, alt = self.geodetic(n, e, d)
        seq, sysid, compid = self._codec.header
        end = tick_frames(
            self._buf, self._pos, PLANS, seq, sysid, compid, p.t_s, p.abs_pressure_pa, p.temperature_c,
            truth.t_s, truth.q_wxyz, truth.nu, lat, lon, alt, truth.v_ned, truth.specific_force_body,
            G_STANDARD, frame.t_us, imu.accel, imu.gyro, imu.mag, self._pfields[2], bits,
        )  # fmt: skip
        if end < 0:
            return False
        self._pos = end
        self._held_count += 3
        return True

    def _send(self, hold: bool = False, queued: bool = True) -> bool:
        """Send what the buffer holds unless ``hold``. False when no client is connected; held (or nothing
        to send): whether this call queued a message (``queued``)."""
        if not self._server.connected:
            self._pos = self._held_count = 0
            return False
        if hold or not self._pos:
            return queued
        ok = self._server.send(self._buf[: self._pos].tobytes())
        if ok:
            self._counters.sent_messages += self._held_count
        self._pos = self._held_count = 0
        return ok

    def send_frame(self, frame: SensorFrame, truth: Truth | None = None, hold: bool = False) -> bool:
        """Send one tick, in the lockstep order: ODOMETRY, HIL_GPS, SCALED_PRESSURE, HIL_STATE_QUATERNION,
        then HIL_SENSOR (only when the IMU was sampled). Returns False when no client is connected.

        hold: queue the bytes and send them with the next send that does not hold (one syscall for
        several ticks: lockstep_every > 1, where nobody waits for the held ticks)."""
        if not self._server.connected:
            self._pos = self._held_count = 0
            if frame.pressure is not None:
                self._last_pressure = frame.pressure
            return False
        before = self._held_count
        if frame.navfix is not None:
            self._put_odometry(frame.navfix)
        if frame.gps is not None:
            self._put(_F.MAVLink_hil_gps_message, hil_gps_args(frame.gps, self.origin))
        if frame.pressure is not None:
            self._last_pressure = frame.pressure
            if truth is not None and frame.imu is not None and self._extras:  # the usual waited tick
                leak = self.leak_due_us()
                if 0 <= frame.t_us < leak and self._put_tick(frame, truth):  # (no leak probe due)
                    return self._send(hold, True)
            if self._extras:
                self._put_wire(_PRESSURE_PLAN, list(scaled_pressure_args(frame.pressure)), tuple)
        if truth is not None and self._extras:
            self._put_wire(_TRUTH_PLAN, hil_state_quaternion_wire(truth, self.origin), _truth_args_of)
        if frame.imu is not None:
            last = self._leak_sent
            if last is None or last[1] != self.leak or frame.t_us - last[0] >= LEAK_PERIOD_US:
                self._put(_F.MAVLink_named_value_int_message, leak_args(frame.t_us, self.leak))
                self._leak_sent = (frame.t_us, self.leak)
            self._put_sensor(frame)
        return self._send(hold, self._held_count > before)

    def flush(self) -> bool:
        """Send what ``hold`` queued (end of a run). Returns False when nothing was sent."""
        return self._send(queued=False)

    def resend_sensor(self, frame: SensorFrame) -> bool:
        """Re-send the HIL_SENSOR of ``frame`` (lockstep: for a client that connected while we waited)."""
        if frame.imu is None or not self._server.connected:
            return False
        self._put_sensor(frame)
        return self._send()

    def fds(self) -> list:
        """The sockets to select on for inbound traffic (listening socket and the client, or the UDP one)."""
        return self._server.fds()

    def close(self) -> None:
        self._server.close()
