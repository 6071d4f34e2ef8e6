"""Simulated absolute pressure sensor: depth in water (hydrostatic) or barometric altitude in air (ISA).

Absolute pressure = atmosphere + rho g depth (or the ISA troposphere at home_alt_m - z) + white noise,
quantised to the part's resolution. Pa, m, degC.

Default numbers:

- Pressure, TE MS5837-30BA at OSR 8192: RMS resolution 0.2 mbar (20 Pa) -> noise 20 Pa, output quantised to
  2 mm of water (rho g 0.002 m, about 19.6 Pa in fresh water), 50 Hz, water temperature 15 degC +- 0.01.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from common.frames import quat_to_rot_into
from vehicle_sim.sensors.noise import NormalStream
from vehicle_sim.sensors.truth import Truth

G_STANDARD = 9.80665  # m/s^2
ATMOSPHERE_PA = 101325.0
RHO_FRESH = 997.0  # kg/m^3
RHO_SALT = 1025.0  # kg/m^3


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


@dataclass(slots=True)
class PressureSample:
    """abs_pressure_pa: Pa (absolute); temperature_c: degC."""

    t_s: float
    abs_pressure_pa: float
    temperature_c: float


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


def equivalent_air_pressure(p_abs_pa: float, spec: PressureSpec) -> float:
    """The pressure an air barometer reads at the height a water pressure sample gives (Pa): the ISA pressure
    at ``spec.home_alt_m`` minus the sample's depth. A barometric altimeter fed with it (PX4's EKF2) reads
    -depth above home, where the water pressure itself reads ~800 m of air per metre of water. A spec whose
    medium is air is returned unchanged."""
    if spec.medium == "air":
        return float(p_abs_pa)
    d = depth_from_pressure(p_abs_pa, spec.rho_kg_m3, spec.g, spec.atmosphere_pa)
    return isa_pressure(spec.home_alt_m - max(0.0, d))


@njit(cache=True, fastmath=False)
def water_sample(z, k, depth, prm, out) -> bool:
    """PressureSensor.sample_v of the usual sensor (water, no lever arm; prm: kernel_state's numbers) at the
    body origin's NED depth (m): out[0] the pressure (Pa), out[1] the temperature (degC), from the draws
    z[k], z[k + 1]; the same expressions in the same order. False, out unchanged: the quantisation's
    quotient is not finite (sample_v's round() raises for it)."""
    p = prm[0] + prm[1] * (depth if depth > 0.0 else 0.0)  # max(0.0, depth): 0.0 for NaN and -0.0
    p = p + prm[2] * z[k]
    step = prm[3]
    if step > 0.0:
        x = (p - prm[0]) / step
        if not abs(x) < math.inf:
            return False
        p = prm[0] + np.rint(x) * step  # round(x) (ties to even) times step: the same float
    out[0] = p
    out[1] = prm[4] + prm[5] * z[k + 1]
    return True


class PressureSensor:
    """Absolute pressure = atmosphere + rho g depth + noise, quantised to ``resolution_m`` of water."""

    def __init__(self, spec: PressureSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self._lever = np.asarray(spec.position_body_m, dtype=float)
        self._has_lever = bool(self._lever.any())
        self._step_pa = spec.step_pa  # the spec is frozen: its quantum once
        self._z = NormalStream(rng, block=512)
        # the usual sensor (water, no lever arm): pressure_from_depth's numbers, read once; rho g is its
        # first product (p_atm + rho * g * depth multiplies rho by g first), so the same value
        self._water = spec.medium == "water" and not self._has_lever
        self._rho_g = spec.rho_kg_m3 * spec.g
        # the usual sensor's numbers for a compiled caller (kernel_state): atmosphere, rho g, noise, quantum,
        # temperature, its noise
        self._prm = np.array([spec.atmosphere_pa, self._rho_g, spec.noise_std_pa, self._step_pa,
                              spec.temperature_c, spec.temperature_noise_std_c])  # fmt: skip

    def kernel_state(self) -> tuple[np.ndarray | None, NormalStream]:
        """(prm, draws) for a caller that samples the usual sensor (water, no lever arm) in its own compiled
        call (hil.run.fused_inprocess): [atmosphere_pa, rho g, noise_std_pa, step_pa, temperature_c,
        temperature_noise_std_c] (None for another sensor: air, a lever arm) and the draw stream (two
        draws a sample, pressure then temperature: NormalStream.ahead / skip_to)."""
        return (self._prm if self._water else None), self._z

    def sensor_depth(self, truth: Truth) -> float:
        """Depth of the sensor port, m: CO depth plus the NED z of the lever arm."""
        return self._depth_v(truth.vector())

    def _depth_v(self, v: np.ndarray) -> float:
        if not self._has_lever:
            return float(v[2])
        r = np.empty((3, 3))
        quat_to_rot_into(v[3:7], r)  # Truth.r_nb
        return float(v[2]) + float(r[2] @ self._lever)

    def sample(self, truth: Truth) -> PressureSample:
        """``sample_v`` of truth.vector() at truth.t_s."""
        return self.sample_v(truth.t_s, truth.vector())

    def sample_v(self, t: float, v: np.ndarray) -> PressureSample:
        """Pressure at the port's depth plus noise, quantised; temperature plus noise (two draws, in that
        order), at time t (s) of the truth 16-vector v (Truth.vector's layout). In water without a lever arm
        the expressions of pressure_from_depth inline, in their order."""
        s = self.spec
        zs = self._z
        if self._water:
            z = float(v[2])
            p = s.atmosphere_pa + self._rho_g * (z if z > 0.0 else 0.0)  # max(0.0, z): 0.0 for NaN and -0.0
        else:
            z = self._depth_v(v)
            p = s.pressure_at(z)
        p = p + s.noise_std_pa * zs.one()
        step = self._step_pa
        if step > 0.0:
            p = s.atmosphere_pa + round((p - s.atmosphere_pa) / step) * step
        t0 = isa_temperature_c(s.home_alt_m - z) if s.medium == "air" else s.temperature_c
        return PressureSample(t, p, t0 + s.temperature_noise_std_c * zs.one())
