"""Simulated GPS: a fix in local NED (the wire converts to lat/lon around the home origin), valid only while
the antenna is above water (depth < max_depth_m; the multicopter sets no limit).

Default numbers:

- GPS (antenna on the vehicle, only at the surface): 0.7 m horizontal, 1.2 m vertical, 0.05 m/s, 5 Hz,
  valid while depth < 0.2 m (the antenna is under water deeper than that).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.frames import quat_to_rot_into
from vehicle_sim.sensors.noise import NormalStream
from vehicle_sim.sensors.truth import Truth


@dataclass(frozen=True)
class GpsSpec:
    """GPS valid only while depth < max_depth_m. Noise std: horizontal / vertical m, velocity m/s."""

    rate_hz: float = 5.0
    max_depth_m: float = 0.2
    horizontal_std_m: float = 0.7
    vertical_std_m: float = 1.2
    velocity_std_m_s: float = 0.05
    satellites: int = 10


@dataclass(slots=True)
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
        """``sample_v`` of truth.vector() at truth.t_s."""
        return self.sample_v(truth.t_s, truth.vector())

    def sample_v(self, t: float, v: np.ndarray) -> GpsSample | None:
        """A fix at time t (s) of the truth 16-vector v (Truth.vector's layout), or None while submerged (the
        noise stream only advances when a fix is produced). pos = p + std z, vel = R(q) nu[:3] + std z
        (Truth.v_ned: numpy's product)."""
        if not float(v[2]) < self.spec.max_depth_m:
            return None
        s = self.spec
        z = self._z.take(6)  # position, then velocity
        std = np.array([s.horizontal_std_m, s.horizontal_std_m, s.vertical_std_m])
        pos = v[0:3] + std * z[0:3]
        r = np.empty((3, 3))
        quat_to_rot_into(v[3:7], r)
        vel = r @ v[7:10] + s.velocity_std_m_s * z[3:6]
        return GpsSample(t, pos, vel, s.horizontal_std_m, s.vertical_std_m, s.satellites)
