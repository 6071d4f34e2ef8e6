"""Simulated sensors of an underwater vehicle: IMU, pressure (depth), navigation fix, surface GPS, truth.

Pure numerical core: every sensor takes the true state and a time and returns a sample; noise comes from
its own seeded ``numpy.random.Generator`` (one stream per sensor, spawned from one seed, so changing one
sensor's rate does not change another sensor's noise), drawn in blocks and handed out in order (NormalStream:
the same numbers as per-sample draws). No clock, no I/O.

Frames and units (DESIGN.md): body FRD, earth NED, SI units, quaternions scalar-first [w, x, y, z] rotating
body FRD -> NED. Time is integer microseconds at the scheduler (exact rate arithmetic) and seconds inside.

Noise model (per axis): ``y = x + b + w`` with white noise ``w ~ N(0, sigma^2)`` per sample and a bias
random walk ``b(t+dt) = b(t) + sigma_rw * sqrt(dt) * N(0, 1)`` (sigma_rw in unit/sqrt(s)).

Default numbers (where each comes from):

- IMU, BlueROV2 Navigator class (TDK ICM-20602 IMU + MEMSIC MMC5983 magnetometer):
  accelerometer noise density 100 ug/sqrt(Hz) x sqrt(125 Hz bandwidth at 250 Hz ODR) = 0.011 m/s^2, doubled
  for hull vibration -> 0.02 m/s^2; gyro 4 mdps/sqrt(Hz) x sqrt(125 Hz) = 7.8e-4 rad/s, doubled ->
  1.5e-3 rad/s; bias random walks of a consumer MEMS part, 4e-4 m/s^2/sqrt(s) and 4e-5 rad/s/sqrt(s)
  (order of the figures PX4's Gazebo IMU model uses); magnetometer 2 mG (0.002 gauss) per sample, the part's
  0.4 mG RMS plus thruster-current disturbance.
- Earth field: a constant NED vector, Trondheim fjord (WMM 2020, about 63.4 N 10.4 E):
  [0.134, 0.008, 0.505] gauss (13.4 uT north, 0.8 uT east, 50.5 uT down).
- Pressure, TE MS5837-30BA at OSR 8192: RMS resolution 0.2 mbar (20 Pa) -> noise 20 Pa, output quantised to
  2 mm of water (rho g 0.002 m, about 19.6 Pa in fresh water), 50 Hz, water temperature 15 degC +- 0.01.
- Navigation fix (USBL position + DVL velocity + AHRS attitude): 0.05 m horizontal, 0.02 m vertical (depth
  aided), 0.01 m/s body velocity (DVL class), 0.005 rad attitude, 0.002 rad/s body rate; 10 Hz.
- GPS (antenna on the vehicle, only at the surface): 0.7 m horizontal, 1.2 m vertical, 0.05 m/s, 5 Hz,
  valid while depth < 0.2 m (the antenna is under water deeper than that).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from common.frames import quat_mul4, quat_to_rot_into, quat_unit4
from common.geo import DEFAULT_EARTH_FIELD_NED_GAUSS
from vehicle_sim.sensors.kernels import imu_tick, navfix_arith, warm_up

G_STANDARD = 9.80665  # m/s^2
ATMOSPHERE_PA = 101325.0
RHO_FRESH = 997.0  # kg/m^3
RHO_SALT = 1025.0  # kg/m^3
EARTH_FIELD_NED_GAUSS = DEFAULT_EARTH_FIELD_NED_GAUSS  # at the default home (common.geo)


# --------------------------------------------------------------------------------------------- scheduling
class RateGate:
    """Fires at ``rate_hz`` on an integer-microsecond clock: ``due(t_us)`` is True once per period.

    Exact for periods that divide the base tick (4000 us IMU, 20000 us pressure, 100000 us fix). When the
    caller's ticks are coarser than the period, it fires once per tick and skips the missed slots (no bursts).
    """

    def __init__(self, rate_hz: float, start_us: int = 0) -> None:
        if not (rate_hz > 0.0 and math.isfinite(rate_hz)):
            raise ValueError(f"sensor rate must be a positive finite number of Hz, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self.period_us = max(1, round(1e6 / rate_hz))
        self.next_us = int(start_us)

    def due(self, t_us: int) -> bool:
        if t_us < self.next_us:
            return False
        missed = (t_us - self.next_us) // self.period_us
        self.next_us += (missed + 1) * self.period_us
        return True


class NormalStream:
    """Standard normal draws of one sensor's Generator, drawn ``block`` at a time and handed out in order.

    ``take(n)`` returns the next n draws: the same numbers, in the same order, as ``rng.standard_normal(n)``
    called per sample (numpy fills a block and a scalar draw with the same generator routine), for a tenth
    of the cost per sample. The Generator itself runs ahead of what was handed out; nothing else may draw
    from it after the stream is made.
    """

    def __init__(self, rng: np.random.Generator, block: int = 2048) -> None:
        self.rng = rng
        self.block = int(block)
        self._buf = np.empty(0)
        self._i = 0

    def take(self, n: int) -> np.ndarray:
        """The next n draws (a read-only view: do not change it)."""
        i = self._i
        j = i + n
        if j > self._buf.shape[0]:
            self._refill(n)
            i, j = 0, n
        self._i = j
        return self._buf[i:j]

    def reserve(self, n: int) -> tuple[np.ndarray, int]:
        """(buf, i): the next n draws are buf[i : i + n] (for a kernel that reads them in place)."""
        i = self._i
        if i + n > self._buf.shape[0]:
            self._refill(n)
            i = 0
        self._i = i + n
        return self._buf, i

    def _refill(self, n: int) -> None:
        """The draws not handed out yet, then a new block (at least n in all): the stream's order kept."""
        self._buf = np.concatenate((self._buf[self._i :], self.rng.standard_normal(max(self.block, n))))
        self._i = 0

    def one(self) -> float:
        """The next draw as a float (the same number as ``float(rng.standard_normal())``)."""
        i = self._i
        if i >= self._buf.shape[0]:
            self._buf = self.rng.standard_normal(self.block)
            i = 0
        self._i = i + 1
        return float(self._buf[i])


def _quat_perturb(q_wxyz: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
    """q (x) exp(dtheta / 2): the unit quaternion (scalar first, w >= 0) of R(q) R(dtheta), dtheta a rotation
    vector (rad) in the body frame; q is normalised first."""
    w, x, y, z = quat_unit4(*(float(v) for v in q_wxyz))
    d0, d1, d2 = (float(v) for v in dtheta)
    ang = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    # sin(ang/2)/ang, with its series near 0 (as scipy's from_rotvec)
    k = 0.5 - ang * ang / 48.0 + ang**4 / 3840.0 if ang <= 1e-3 else math.sin(ang / 2) / ang
    out = np.array(quat_mul4(w, x, y, z, math.cos(ang / 2), k * d0, k * d1, k * d2))
    return -out if out[0] < 0.0 else out


# --------------------------------------------------------------------------------------------- truth
@dataclass(frozen=True)
class Truth:
    """True state handed to the sensors.

    t_s: s; p_ned: m (NED); q_wxyz: body FRD -> NED; nu: [u v w p q r] body FRD (m/s, rad/s);
    specific_force_body: m/s^2 body FRD (accelerometer truth, gravity included: at rest [0, 0, -g]).
    """

    t_s: float
    p_ned: np.ndarray
    q_wxyz: np.ndarray
    nu: np.ndarray
    specific_force_body: np.ndarray

    @classmethod
    def _make(cls, t_s, p_ned, q_wxyz, nu, specific_force_body) -> Truth:
        """The same object as Truth(...), built without the frozen-dataclass __init__ (4x cheaper; the
        simulator's per-tick path, where the fields are known to be right)."""
        o = _new(cls)
        d = o.__dict__
        d["t_s"], d["p_ned"], d["q_wxyz"], d["nu"] = t_s, p_ned, q_wxyz, nu
        d["specific_force_body"] = specific_force_body
        return o

    @property
    def r_nb(self) -> np.ndarray:
        """Rotation matrix body FRD -> NED (3x3) of the unit quaternion (Fossen 2021, eq. 2.72; compiled:
        vehicle_sim.sensors.kernels.rot_of_quat, the same arithmetic on floats)."""
        r = np.empty((3, 3))
        quat_to_rot_into(np.asarray(self.q_wxyz, dtype=np.float64), r)
        return r

    @property
    def v_ned(self) -> np.ndarray:
        """Velocity over ground in NED, m/s."""
        return self.r_nb @ self.nu[:3]

    @property
    def depth_m(self) -> float:
        return float(self.p_ned[2])


_new = object.__new__  # the fast constructors (_make) of the per-tick dataclasses
_F64 = np.dtype(np.float64)


# --------------------------------------------------------------------------------------------- IMU
@dataclass(frozen=True)
class ImuSpec:
    """IMU numbers (per axis). *_noise_std: 1-sigma white noise per sample; *_bias_rw: unit/sqrt(s)."""

    rate_hz: float = 250.0
    accel_noise_std: float = 0.02  # m/s^2
    accel_bias_rw: float = 4e-4  # m/s^2/sqrt(s)
    gyro_noise_std: float = 1.5e-3  # rad/s
    gyro_bias_rw: float = 4e-5  # rad/s/sqrt(s)
    mag_noise_std: float = 0.002  # gauss
    mag_bias_rw: float = 0.0  # gauss/sqrt(s)
    mag_rate_hz: float = 50.0  # magnetometer output rate (its fields_updated bits only then)
    accel_bias0_std: float = 0.0  # m/s^2, 1-sigma turn-on bias (drawn once per run)
    gyro_bias0_std: float = 0.0  # rad/s, 1-sigma turn-on bias
    earth_field_ned_gauss: tuple[float, float, float] = EARTH_FIELD_NED_GAUSS


@dataclass(frozen=True)
class ImuSample:
    """accel: specific force m/s^2, gyro: rad/s, mag: gauss; all body FRD. mag_fresh: sampled now.
    fresh: accel/gyro valid (False only during an IMU dropout fault, vehicle_sim.faults.board: fields are
    0)."""

    t_s: float
    accel: np.ndarray
    gyro: np.ndarray
    mag: np.ndarray
    mag_fresh: bool = True
    fresh: bool = True

    @classmethod
    def _make(cls, t_s, accel, gyro, mag, mag_fresh=True, fresh=True) -> ImuSample:
        """ImuSample(...) without the frozen-dataclass __init__ (see Truth._make)."""
        o = _new(cls)
        d = o.__dict__
        d["t_s"], d["accel"], d["gyro"], d["mag"], d["mag_fresh"], d["fresh"] = (
            t_s, accel, gyro, mag, mag_fresh, fresh
        )  # fmt: skip
        return o


class Imu:
    """Accelerometer (specific force, gravity included), gyro and magnetometer in body FRD."""

    def __init__(self, spec: ImuSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        # the state of the compiled sample (vehicle_sim.sensors.kernels.imu_tick), changed in place: rows 0-2
        # the accel, gyro and mag biases (the attributes below are views of them), row 3 the last mag
        # output, [4, 0] the time of the last sample (NaN: none yet); rows 5-6 its sigmas (below)
        self._st = np.zeros((7, 3))
        self._st[4, 0] = math.nan
        self._bias = self._st[0:3]
        self.accel_bias, self.gyro_bias, self.mag_bias = self._st[0], self._st[1], self._st[2]
        self.accel_bias[:] = spec.accel_bias0_std * rng.standard_normal(3)
        self.gyro_bias[:] = spec.gyro_bias0_std * rng.standard_normal(3)
        self._field_ned = np.asarray(spec.earth_field_ned_gauss, dtype=float)
        # walk sigmas (a walk is on where its sigma is > 0), then the white-noise sigmas
        sigs = (spec.accel_bias_rw, spec.gyro_bias_rw, spec.mag_bias_rw)
        self._st[5] = sigs
        self._st[6] = (spec.accel_noise_std, spec.gyro_noise_std, spec.mag_noise_std)
        # the most draws one sample takes: 3 per walk that is on, 9 for accel, gyro and mag
        self._n_max = 3 * sum(1 for sig in sigs if sig > 0.0) + 9
        self._no_mag = np.zeros(3)  # mag_body of a sample without the magnetometer (not read)
        self._r = np.empty((3, 3))  # Truth.r_nb of the sample with the magnetometer (private scratch)
        self._z = NormalStream(rng)  # every later draw (the turn-on biases above came first)
        warm_up()

    def sample(self, truth: Truth, with_mag: bool = True) -> ImuSample:
        """The sample at truth.t_s. The draws of the whole sample, consumed in the order of separate draws
        (bias walks of accel, gyro, mag when on and dt > 0, then accel, gyro, mag noise): the same numbers as
        drawing 3 at a time. Arithmetic compiled (imu_tick): b += sig sqrt(dt) z; accel = f + b_a + std z;
        gyro = w + b_g + std z; mag = R^T m_ned + b_m + std z (else the last mag again)."""
        zs = self._z  # the draws are z[i:...] (NormalStream.reserve, inline; a refill keeps the order,
        i = zs._i  # so refilling when the most a sample can take does not fit changes no number)
        if i + self._n_max > zs._buf.shape[0]:
            zs._refill(self._n_max)
            i = 0
        out = np.empty(9)
        t = truth.t_s
        mb = self._no_mag
        if with_mag:
            # R^T m_ned is numpy's product (its rounding, BLAS's), not a kernel's: m_ned @ R is the same BLAS
            # call as R.T @ m_ned (so the same bits) at half the cost; R = truth.r_nb, into our scratch
            q = truth.q_wxyz
            if type(q) is not np.ndarray or q.dtype != _F64:
                q = np.asarray(q, dtype=float)
            quat_to_rot_into(q, self._r)
            mb = self._field_ned @ self._r
        zs._i = imu_tick(zs._buf, i, t, with_mag, self._st, truth.specific_force_body, truth.nu, mb, out)
        return ImuSample._make(t, out[0:3], out[3:6], out[6:9], with_mag, True)


# --------------------------------------------------------------------------------------------- pressure
@dataclass(frozen=True)
class PressureSpec:
    """Absolute pressure sensor (MS5837-30BA class). Pa, m, degC; position_body_m: sensor lever arm (FRD)."""

    rate_hz: float = 50.0
    rho_kg_m3: float = RHO_FRESH
    g: float = G_STANDARD
    atmosphere_pa: float = ATMOSPHERE_PA
    resolution_m: float = 0.002  # output quantum, metres of water
    noise_std_pa: float = 20.0
    temperature_c: float = 15.0
    temperature_noise_std_c: float = 0.01
    position_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # "water": hydrostatic (the underwater default); "air": ISA troposphere at home_alt_m - z (barometer)
    medium: str = "water"
    home_alt_m: float = 0.0  # air: altitude AMSL of the NED origin, m

    def __post_init__(self) -> None:
        if self.medium not in ("water", "air"):
            raise ValueError(f"pressure medium must be 'water' or 'air', got {self.medium!r}")

    @property
    def step_pa(self) -> float:
        """Output quantum in Pa (rho g resolution; in air the resolution is metres of air at sea level)."""
        rho = ISA_RHO0 if self.medium == "air" else self.rho_kg_m3
        return rho * self.g * self.resolution_m

    def pressure_at(self, z_ned_m: float) -> float:
        """Absolute pressure (Pa) at NED z (m, down) of the sensor: hydrostatic or ISA by ``medium``."""
        if self.medium == "air":
            return isa_pressure(self.home_alt_m - z_ned_m)
        return pressure_from_depth(z_ned_m, self.rho_kg_m3, self.g, self.atmosphere_pa)

    def altitude_from(self, p_abs_pa: float) -> float:
        """pressure_alt (m) of HIL_SENSOR: ISA altitude AMSL in air, -depth in water."""
        if self.medium == "air":
            return isa_altitude(p_abs_pa)
        return -depth_from_pressure(p_abs_pa, self.rho_kg_m3, self.g, self.atmosphere_pa)


@dataclass(frozen=True)
class PressureSample:
    """abs_pressure_pa: Pa (absolute); temperature_c: degC."""

    t_s: float
    abs_pressure_pa: float
    temperature_c: float

    @classmethod
    def _make(cls, t_s, abs_pressure_pa, temperature_c) -> PressureSample:
        """PressureSample(...) without the frozen-dataclass __init__ (see Truth._make)."""
        o = _new(cls)
        d = o.__dict__
        d["t_s"], d["abs_pressure_pa"], d["temperature_c"] = t_s, abs_pressure_pa, temperature_c
        return o


def pressure_from_depth(
    depth_m: float, rho: float, g: float = G_STANDARD, p_atm: float = ATMOSPHERE_PA
) -> float:
    """Hydrostatic absolute pressure, Pa, at ``depth_m`` (m, positive down; above the surface: atmosphere)."""
    return p_atm + rho * g * max(0.0, depth_m)


# ISA troposphere (ICAO Doc 7488): p = p0 (1 - L h / T0)^(g0 M / (R L)), valid to 11 km
ISA_T0_K = 288.15
ISA_LAPSE_K_M = 0.0065
ISA_EXPONENT = G_STANDARD * 0.0289644 / (8.3144598 * ISA_LAPSE_K_M)  # 5.2559
ISA_RHO0 = 1.225  # kg/m^3 at sea level


def isa_pressure(alt_m: float) -> float:
    """ISA static pressure (Pa) at geopotential altitude alt_m (m AMSL, -500..11000)."""
    h = min(max(float(alt_m), -500.0), 11000.0)
    return ATMOSPHERE_PA * (1.0 - ISA_LAPSE_K_M * h / ISA_T0_K) ** ISA_EXPONENT


def isa_altitude(p_abs_pa: float) -> float:
    """Inverse of ``isa_pressure``: altitude (m AMSL) of a static pressure (Pa, > 0)."""
    return (
        ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (max(float(p_abs_pa), 1.0) / ATMOSPHERE_PA) ** (1.0 / ISA_EXPONENT))
    )


def isa_temperature_c(alt_m: float) -> float:
    """ISA temperature (degC) at alt_m (m AMSL)."""
    return ISA_T0_K - ISA_LAPSE_K_M * min(max(float(alt_m), -500.0), 11000.0) - 273.15


def depth_from_pressure(
    p_abs_pa: float, rho: float, g: float = G_STANDARD, p_atm: float = ATMOSPHERE_PA
) -> float:
    """Inverse of ``pressure_from_depth``: depth in m (positive down) from absolute pressure in Pa."""
    return (p_abs_pa - p_atm) / (rho * g)


class PressureSensor:
    """Absolute pressure = atmosphere + rho g depth + noise, quantised to ``resolution_m`` of water."""

    def __init__(self, spec: PressureSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self._lever = np.asarray(spec.position_body_m, dtype=float)
        self._has_lever = bool(self._lever.any())
        self._step_pa = spec.step_pa  # the spec is frozen: its quantum once
        self._z = NormalStream(rng, block=512)
        # water, port at the CO: sample() does pressure_from_depth and the two draws inline (the same numbers)
        self._water_at_co = spec.medium == "water" and not self._has_lever
        self._rho_g = spec.rho_kg_m3 * spec.g  # = the rho * g of pressure_from_depth (evaluated first there)

    def sensor_depth(self, truth: Truth) -> float:
        """Depth of the sensor port, m: CO depth plus the NED z of the lever arm."""
        if not self._has_lever:
            return truth.depth_m
        return truth.depth_m + float(truth.r_nb[2] @ self._lever)

    def sample(self, truth: Truth) -> PressureSample:
        s = self.spec
        zs = self._z
        i = zs._i
        if self._water_at_co and i + 2 <= zs._buf.shape[0]:  # the usual sample: one() twice, inline
            z0, z1 = zs._buf[i : i + 2].tolist()
            zs._i = i + 2
            p = s.atmosphere_pa + self._rho_g * max(0.0, truth.depth_m)  # pressure_from_depth
            p += s.noise_std_pa * z0
            step = self._step_pa
            if step > 0.0:
                p = s.atmosphere_pa + round((p - s.atmosphere_pa) / step) * step
            return PressureSample._make(truth.t_s, p, s.temperature_c + s.temperature_noise_std_c * z1)
        z = self.sensor_depth(truth)
        p = s.pressure_at(z)
        p += s.noise_std_pa * zs.one()
        step = self._step_pa
        if step > 0.0:
            p = s.atmosphere_pa + round((p - s.atmosphere_pa) / step) * step
        t0 = isa_temperature_c(s.home_alt_m - z) if s.medium == "air" else s.temperature_c
        temp = t0 + s.temperature_noise_std_c * zs.one()
        return PressureSample._make(truth.t_s, p, temp)


# --------------------------------------------------------------------------------------------- nav fix
@dataclass(frozen=True)
class NavFixSpec:
    """USBL/DVL-style fix. Position std per NED axis (m), body velocity std (m/s), attitude std (rad)."""

    rate_hz: float = 10.0
    position_noise_std_m: tuple[float, float, float] = (0.05, 0.05, 0.02)
    velocity_noise_std_m_s: float = 0.01
    attitude_noise_std_rad: float = 0.005
    rate_noise_std_rad_s: float = 0.002


@dataclass(frozen=True)
class NavFixSample:
    """position_ned: m NED; velocity_body: m/s FRD; q_wxyz body->NED; rates_body rad/s FRD; *_std 1-sigma."""

    t_s: float
    position_ned: np.ndarray
    velocity_body: np.ndarray
    q_wxyz: np.ndarray
    rates_body: np.ndarray
    position_std: np.ndarray
    velocity_std: float
    attitude_std: float
    rate_std: float

    @classmethod
    def _make(cls, t_s, position_ned, velocity_body, q_wxyz, rates_body, position_std, velocity_std,
              attitude_std, rate_std) -> NavFixSample:  # fmt: skip
        """NavFixSample(...) without the frozen-dataclass __init__ (see Truth._make)."""
        o = _new(cls)
        d = o.__dict__
        d["t_s"], d["position_ned"], d["velocity_body"], d["q_wxyz"], d["rates_body"] = (
            t_s, position_ned, velocity_body, q_wxyz, rates_body
        )  # fmt: skip
        d["position_std"], d["velocity_std"], d["attitude_std"], d["rate_std"] = (
            position_std, velocity_std, attitude_std, rate_std
        )  # fmt: skip
        return o


class NavFix:
    """Navigation fix: NED position, body velocity, attitude, body rates, each with white noise."""

    def __init__(self, spec: NavFixSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self._z = NormalStream(rng, block=1200)
        self._pos_std = np.asarray(spec.position_noise_std_m, dtype=float)  # the spec is frozen
        # the noise sigmas of navfix_arith: position (3), velocity, rates, attitude
        sig = (spec.velocity_noise_std_m_s, spec.rate_noise_std_rad_s, spec.attitude_noise_std_rad)
        self._std = np.array((*self._pos_std, *sig))

    def sample(self, truth: Truth) -> NavFixSample:
        """pos = p + std z, vel = nu[:3] + std z, rates = nu[3:] + std z, q = q (x) exp(std z / 2) (draws in
        that order; the vectors compiled, navfix_arith: the same products and sums as numpy's)."""
        s = self.spec
        zs = self._z
        buf, i = zs.reserve(12)  # position, velocity, rates, attitude: 3 each, in that order
        out = np.empty(12)
        p, nu = truth.p_ned, truth.nu
        if type(p) is not np.ndarray or type(nu) is not np.ndarray or p.dtype != _F64 or nu.dtype != _F64:
            p, nu = np.asarray(p, dtype=float), np.asarray(nu, dtype=float)  # as numpy's sums would take them
        navfix_arith(buf, i, p, nu, self._std, out)
        q = _quat_perturb(truth.q_wxyz, out[9:12])  # out[9:12]: small rotation in the body frame
        return NavFixSample._make(
            truth.t_s, out[0:3], out[3:6], q, out[6:9], self._pos_std.copy(), s.velocity_noise_std_m_s,
            s.attitude_noise_std_rad, s.rate_noise_std_rad_s,
        )  # fmt: skip


# --------------------------------------------------------------------------------------------- GPS
@dataclass(frozen=True)
class GpsSpec:
    """GPS valid only while depth < max_depth_m. Noise std: horizontal / vertical m, velocity m/s."""

    rate_hz: float = 5.0
    max_depth_m: float = 0.2
    horizontal_std_m: float = 0.7
    vertical_std_m: float = 1.2
    velocity_std_m_s: float = 0.05
    satellites: int = 10


@dataclass(frozen=True)
class GpsSample:
    """position_ned: m from the home origin (NED; convert to lat/lon at the wire); velocity_ned: m/s."""

    t_s: float
    position_ned: np.ndarray
    velocity_ned: np.ndarray
    horizontal_std_m: float
    vertical_std_m: float
    satellites: int


class Gps:
    """Surface-only GPS fix in local NED (the wire converts to lat/lon around the home origin)."""

    def __init__(self, spec: GpsSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self._z = NormalStream(rng, block=600)

    def available(self, truth: Truth) -> bool:
        return truth.depth_m < self.spec.max_depth_m

    def sample(self, truth: Truth) -> GpsSample | None:
        """A fix, or None while submerged (the noise stream only advances when a fix is produced)."""
        if not self.available(truth):
            return None
        s = self.spec
        z = self._z.take(6)  # position, then velocity
        std = np.array([s.horizontal_std_m, s.horizontal_std_m, s.vertical_std_m])
        pos = truth.p_ned + std * z[0:3]
        vel = truth.v_ned + s.velocity_std_m_s * z[3:6]
        return GpsSample(truth.t_s, pos, vel, s.horizontal_std_m, s.vertical_std_m, s.satellites)


# --------------------------------------------------------------------------------------------- suite
# flat [sensors] keys of the vehicle files -> (spec, field)
FLAT_KEYS: dict[str, tuple[str, str]] = {
    "imu_rate_hz": ("imu", "rate_hz"),
    "accel_noise_m_s2": ("imu", "accel_noise_std"),
    "gyro_noise_rad_s": ("imu", "gyro_noise_std"),
    "mag_noise_gauss": ("imu", "mag_noise_std"),
    "accel_bias_m_s2": ("imu", "accel_bias0_std"),
    "gyro_bias_rad_s": ("imu", "gyro_bias0_std"),
    "accel_bias_rw_m_s2_rt_s": ("imu", "accel_bias_rw"),
    "gyro_bias_rw_rad_s_rt_s": ("imu", "gyro_bias_rw"),
    "pressure_rate_hz": ("pressure", "rate_hz"),
    "pressure_noise_pa": ("pressure", "noise_std_pa"),
    "pressure_resolution_m": ("pressure", "resolution_m"),
    "baro_rate_hz": ("pressure", "rate_hz"),
    "baro_noise_pa": ("pressure", "noise_std_pa"),
    "baro_resolution_m": ("pressure", "resolution_m"),
    "navfix_rate_hz": ("navfix", "rate_hz"),
    "navfix_pos_noise_m": ("navfix", "position_noise_std_m"),
    "navfix_vel_noise_m_s": ("navfix", "velocity_noise_std_m_s"),
    "gps_rate_hz": ("gps", "rate_hz"),
}


@dataclass(frozen=True)
class SensorConfig:
    """All sensor specs of one vehicle."""

    imu: ImuSpec = field(default_factory=ImuSpec)
    pressure: PressureSpec = field(default_factory=PressureSpec)
    navfix: NavFixSpec = field(default_factory=NavFixSpec)
    gps: GpsSpec = field(default_factory=GpsSpec)

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None, **base: Any) -> tuple[SensorConfig, list[str]]:
        """Build from a vehicle file's [sensors] table.

        Accepts the flat keys of the vehicle files (``FLAT_KEYS``, e.g. imu_rate_hz, pressure_noise_pa) and
        sub-tables {"imu": {field: value}, "pressure": {...}, "navfix": {...}, "gps": {...}} with the field
        names of the specs. ``base`` sets pressure fields first (rho_kg_m3 and g of the vehicle). Returns the
        config and the keys that were not recognised (ignored, for the caller to report).
        """
        cfg = cls(pressure=replace(PressureSpec(), **base))
        ignored: list[str] = []
        tables: dict[str, dict[str, Any]] = {}
        for key, value in (d or {}).items():
            if key in FLAT_KEYS:
                section, name = FLAT_KEYS[key]
                if name == "position_noise_std_m" and not isinstance(value, list | tuple):
                    value = (value, value, value)
                tables.setdefault(section, {})[name] = value
            elif isinstance(value, dict):
                tables.setdefault(key, {}).update(value)
            else:
                ignored.append(str(key))
        for section, values in tables.items():
            spec = getattr(cfg, section, None) if section in ("imu", "pressure", "navfix", "gps") else None
            if spec is None or not isinstance(values, dict):
                ignored.append(str(section))
                continue
            names = {f.name: f for f in fields(spec)}
            good = {}
            for k, v in values.items():
                if k not in names:
                    ignored.append(f"{section}.{k}")
                    continue
                good[k] = tuple(v) if isinstance(v, list) else v
            cfg = replace(cfg, **{section: replace(spec, **good)})
        return cfg, ignored

    def with_rates(
        self,
        imu_hz: float | None = None,
        pressure_hz: float | None = None,
        navfix_hz: float | None = None,
        gps_hz: float | None = None,
    ) -> SensorConfig:
        """Copy with some output rates (Hz) replaced."""
        c = self
        if imu_hz is not None:
            c = replace(c, imu=replace(c.imu, rate_hz=imu_hz))
        if pressure_hz is not None:
            c = replace(c, pressure=replace(c.pressure, rate_hz=pressure_hz))
        if navfix_hz is not None:
            c = replace(c, navfix=replace(c.navfix, rate_hz=navfix_hz))
        if gps_hz is not None:
            c = replace(c, gps=replace(c.gps, rate_hz=gps_hz))
        return c


@dataclass(frozen=True)
class SensorFrame:
    """What was sampled at one tick. Fields are None when that sensor was not due (or GPS submerged)."""

    t_us: int
    imu: ImuSample | None = None
    pressure: PressureSample | None = None
    navfix: NavFixSample | None = None
    gps: GpsSample | None = None

    @classmethod
    def _make(cls, t_us, imu, pressure, navfix, gps) -> SensorFrame:
        """SensorFrame(...) without the frozen-dataclass __init__ (see Truth._make)."""
        o = _new(cls)
        d = o.__dict__
        d["t_us"], d["imu"], d["pressure"], d["navfix"], d["gps"] = t_us, imu, pressure, navfix, gps
        return o


class SensorSuite:
    """All sensors of a vehicle with their rate gates. ``sample(t_us, truth)`` returns the due samples."""

    def __init__(self, config: SensorConfig | None = None, seed: int | None = 0) -> None:
        self.config = config or SensorConfig()
        imu_rng, p_rng, nav_rng, gps_rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4)
        )
        c = self.config
        self.imu = Imu(c.imu, imu_rng)
        self.pressure = PressureSensor(c.pressure, p_rng)
        self.navfix = NavFix(c.navfix, nav_rng)
        self.gps = Gps(c.gps, gps_rng)
        self._gates = {
            "imu": RateGate(c.imu.rate_hz),
            "mag": RateGate(c.imu.mag_rate_hz),
            "pressure": RateGate(c.pressure.rate_hz),
            "navfix": RateGate(c.navfix.rate_hz),
            "gps": RateGate(c.gps.rate_hz),
        }
        g = self._gates
        self._g = (g["imu"], g["mag"], g["pressure"], g["navfix"], g["gps"])
        # before this time (us) none of the slower gates (mag, pressure, fix, GPS) is due: the usual tick
        # samples the IMU only, without asking them (their next times change only when they fire)
        self._slow_next_us = 0

    @property
    def base_period_us(self) -> int:
        """The IMU period, us: the tick of the simulator loop and the lockstep period."""
        return self._gates["imu"].period_us

    def sample(self, t_us: int, truth: Truth) -> SensorFrame:
        gi, gm, gp, gn, gg = self._g
        # a gate is asked only when its time has come (due() is then True): fewer calls, the same answers
        imu = None
        if t_us >= gi.next_us and gi.due(t_us):
            if t_us < self._slow_next_us:  # the usual tick: the IMU alone (no other gate's time has come)
                return SensorFrame._make(t_us, self.imu.sample(truth, False), None, None, None)
            imu = self.imu.sample(truth, t_us >= gm.next_us and gm.due(t_us))
        pressure = self.pressure.sample(truth) if t_us >= gp.next_us and gp.due(t_us) else None
        navfix = self.navfix.sample(truth) if t_us >= gn.next_us and gn.due(t_us) else None
        gps = self.gps.sample(truth) if t_us >= gg.next_us and gg.due(t_us) else None
        self._slow_next_us = min(gm.next_us, gp.next_us, gn.next_us, gg.next_us)
        return SensorFrame._make(t_us, imu, pressure, navfix, gps)
