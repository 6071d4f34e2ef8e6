"""Sensor samples as the autopilot's loop receives them, each stamped with its sensor time.

Times `t` are the sensor's own clock in s (the simulator's sim time over the HIL link; a board's clock on
real hardware). Frames and units are the project's: body FRD, earth NED, SI (m/s^2, rad/s, gauss, Pa, m,
m/s), geodetic degrees and metres above the ellipsoid for GPS. A SensorSource (autopilot.io.source) turns its
wire into these; the loop hands them to the core and to the failsafes' arrival stamps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(slots=True)
class ImuSample:
    """Accelerometer (m/s^2) and gyro (rad/s) in body FRD, magnetometer (gauss, None when not measured)."""

    t: float
    accel: np.ndarray
    gyro: np.ndarray
    mag: np.ndarray | None = None


@dataclass(slots=True)
class PressureSample:
    """Absolute pressure (Pa)."""

    t: float
    pressure_pa: float


@dataclass(slots=True)
class NavFixSample:
    """Navigation fix (DVL/USBL-style): position NED (m), velocity body FRD (m/s), attitude quaternion
    [w, x, y, z] (None when the fix carries none)."""

    t: float
    pos_ned: np.ndarray
    vel_body: np.ndarray
    quat: np.ndarray | list | None = None


@dataclass(slots=True)
class RangeSample:
    """A down-looking range to the bottom (m along the body z axis) and its 1-sigma (m): a DVL's altitude
    (MAVLink DISTANCE_SENSOR, orientation PITCH_270)."""

    t: float
    range_m: float
    sigma_m: float


@dataclass(slots=True)
class GpsSample:
    """A 3-D GPS fix: latitude, longitude (deg), altitude (m); velocity NED (m/s) and accuracies (m), None
    when the receiver does not say."""

    t: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned: list | None = None
    eph_m: float | None = None
    epv_m: float | None = None

    def accuracy_kwargs(self) -> dict:
        """The accuracy and velocity keywords of an estimator's update_gps (only those the fix carries)."""
        kw: dict = {}
        if self.vel_ned is not None:
            kw["vel_ned"] = self.vel_ned
        if self.eph_m is not None:
            kw["eph_m"] = self.eph_m
        if self.epv_m is not None:
            kw["epv_m"] = self.epv_m
        return kw


@dataclass(slots=True)
class LeakSample:
    """The leak probe: True = water inside."""

    t: float
    leak: bool


@dataclass(slots=True)
class EscStatusSample:
    """One ESC's report: its slot on the bus, rpm, voltage (V), current (A), temperature (K), error count."""

    t: float
    esc_index: int
    rpm: float
    voltage: float
    current: float
    temperature_k: float
    error_count: int = 0


@dataclass(slots=True)
class SensorFrame:
    """End of one sensor instant: every sample of time `t` (s; `time_usec`, the source's integer stamp) has
    been given. The loop's clock advances here; in lockstep the source waits for the answer to this frame."""

    t: float
    time_usec: int


@dataclass(slots=True)
class SensorInstant:
    """One sensor instant of a source that samples its IMU and pressure together (a HIL_SENSOR): the IMU
    sample (accel/gyro None when not measured, mag None when not measured), the absolute pressure (Pa, None
    when not measured), then the end of the instant, as ImuSample + PressureSample + SensorFrame would give
    them, in one object. Its field names are theirs, so each part reads as the sample it stands for."""

    t: float
    time_usec: int
    accel: np.ndarray | None
    gyro: np.ndarray | None
    mag: np.ndarray | None
    pressure_pa: float | None


@dataclass(slots=True)
class SensorRun:
    """Consecutive SensorInstants of one read as arrays, row i = instant i in time order: `t` (s, float64;
    `ts` the same as a list) and `time_usec`, `accel`, `gyro`, `mag` ((k, 3) float64), `pressure` (k; Pa =
    pressure * pressure_scale), and `flags` (k, float64 holding integers): instant i measured the IMU when
    flags & imu_mask, the magnetometer when also flags & mag_mask, the pressure when flags & pressure_mask
    (a row's values without their part are whatever the wire held). The intake hands a stretch of regular
    instants to the estimator in one compiled call."""

    t: np.ndarray
    ts: list[float]
    time_usec: list[int]
    accel: np.ndarray
    gyro: np.ndarray
    mag: np.ndarray
    pressure: np.ndarray
    pressure_scale: float
    flags: np.ndarray
    imu_mask: int
    mag_mask: int
    pressure_mask: int

    def __len__(self) -> int:
        return len(self.time_usec)

    def instant(self, i: int) -> SensorInstant:
        """Instant i alone, as the source would give it by itself."""
        f = int(self.flags[i])
        imu = bool(f & self.imu_mask)
        return SensorInstant(
            self.ts[i],
            self.time_usec[i],
            self.accel[i] if imu else None,
            self.gyro[i] if imu else None,
            self.mag[i] if imu and f & self.mag_mask else None,
            float(self.pressure[i]) * self.pressure_scale if f & self.pressure_mask else None,
        )
