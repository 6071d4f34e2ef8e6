"""The sensors of one vehicle and their schedule: SensorConfig (the specs, from a vehicle file's [sensors]
table), RateGate (integer-microsecond rates), SensorSuite (samples the due sensors for a tick) and
SensorFrame (what one tick sampled).

Pure numerical core: every sensor (one per module: imu, pressure, navfix, gps) takes a time and the true
state as one 16-vector (``sample_v``; the layout of vehicle_sim.sensors.truth.Truth.vector, the plant's
truth vector) and returns a sample; ``sample(truth)`` is sample_v of a Truth's vector. Noise comes from its
own seeded generator, spawned here from one seed. No clock, no I/O. Time is integer microseconds at the
scheduler (exact rate arithmetic) and seconds inside the sensors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from vehicle_sim.sensors.gps import Gps, GpsSample, GpsSpec
from vehicle_sim.sensors.imu import Imu, ImuSample, ImuSpec
from vehicle_sim.sensors.navfix import NavFix, NavFixSample, NavFixSpec
from vehicle_sim.sensors.pressure import PressureSample, PressureSensor, PressureSpec
from vehicle_sim.sensors.truth import Truth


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


@dataclass(slots=True)
class SensorFrame:
    """What was sampled at one tick. Fields are None when that sensor was not due (or GPS submerged)."""

    t_us: int
    imu: ImuSample | None = None
    pressure: PressureSample | None = None
    navfix: NavFixSample | None = None
    gps: GpsSample | None = None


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
        self.imu_gate = g["imu"]
        # before this time (us) none of the slower gates (mag, pressure, fix, GPS) is due: the usual tick
        # samples the IMU only, without asking them (their next times change only when they fire); read by
        # vehicle_sim.fused_tick, which samples the IMU-only ticks itself (and steps imu_gate)
        self.slow_next_us = 0

    @property
    def base_period_us(self) -> int:
        """The IMU period, us: the tick of the simulator loop and the lockstep period."""
        return self._gates["imu"].period_us

    def sample(self, t_us: int, truth: Truth) -> SensorFrame:
        """The due samples at t_us, stamped truth.t_s (``sample_v`` of truth.vector())."""
        return self.sample_v(t_us, truth.t_s, truth.vector())

    def sample_v(self, t_us: int, t_s: float, v: np.ndarray) -> SensorFrame:
        """The due samples at t_us (the rate gates' clock), stamped t_s, of the truth 16-vector v
        (vehicle_sim.sensors.truth.Truth.vector's layout, float64)."""
        gi = self.imu_gate
        if t_us < self.slow_next_us:  # the usual tick: no slower gate's time has come, the IMU at most
            nxt = gi.next_us
            if t_us < nxt:
                return SensorFrame(t_us)
            if t_us == nxt:  # RateGate.due of the tick that is on time
                gi.next_us = nxt + gi.period_us
            else:
                gi.due(t_us)
            return SensorFrame(t_us, self.imu.sample_v(t_s, v, False))
        i, m, p, n, g = self.due_slow(t_us)
        imu = self.imu.sample_v(t_s, v, m) if i else None
        pressure = self.pressure.sample_v(t_s, v) if p else None
        navfix = self.navfix.sample_v(t_s, v) if n else None
        gps = self.gps.sample_v(t_s, v) if g else None
        return SensorFrame(t_us, imu, pressure, navfix, gps)

    def due_slow(self, t_us: int) -> tuple[bool, bool, bool, bool, bool]:
        """Which of IMU, magnetometer, pressure, fix and GPS are due at t_us, a tick at or after
        ``slow_next_us`` (the gates stepped, ``slow_next_us`` moved on): the schedule of ``sample_v``'s
        slower ticks, for it and for a caller that samples such a tick itself (hil.run.fused_inprocess)."""
        gi, gm, gp, gn, gg = self._g
        # a gate is asked only when its time has come (due() is then True): fewer calls, the same answers;
        # the magnetometer only with the IMU
        i = gi.due(t_us)
        m = i and t_us >= gm.next_us and gm.due(t_us)
        p = t_us >= gp.next_us and gp.due(t_us)
        n = t_us >= gn.next_us and gn.due(t_us)
        g = t_us >= gg.next_us and gg.due(t_us)
        self.slow_next_us = min(gm.next_us, gp.next_us, gn.next_us, gg.next_us)
        return i, m, p, n, g

    def imu_pressure_instant(self, t_us: int) -> bool | None:
        """For a caller that samples ticks itself (hil.run.fused_inprocess) and will have the IMU on time at
        t_us: at t_us, a tick at or after ``slow_next_us``, the pressure due with no fix or GPS: whether the
        magnetometer is due too; None for any other tick. Changes nothing."""
        _, gm, gp, gn, gg = self._g
        if t_us < self.slow_next_us or t_us < gp.next_us:
            return None
        if t_us >= gn.next_us or t_us >= gg.next_us:
            return None
        return t_us >= gm.next_us
