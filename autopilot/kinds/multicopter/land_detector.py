"""The multicopter's land detector and the MAV_LANDED_STATE numbers.

Pure: no I/O, no clock (times passed in, s). Frames: body FRD, earth NED (z down), SI units.
"""

from __future__ import annotations

import math

import numpy as np

# MAV_LANDED_STATE (MAVLink common)
LANDED_UNDEFINED, LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 0, 1, 2, 3, 4
IDLE_COMMAND = 0.15  # normalised rotor command while armed on the ground (PX4's spinning idle)


class LandDetector:
    """Touchdown during a landing descent, as PX4's land detector judges it from the estimate alone.

    Landed when, for `hold_s` without a break: the vertical speed |vz| < vz_max (m/s), the horizontal speed
    < vxy_max (m/s) and the vehicle stays at least `stall_m` above its (descending) reference, i.e. it cannot
    follow the descent any more. Times in s, distances m, NED."""

    def __init__(
        self, vz_max: float = 0.25, vxy_max: float = 0.5, stall_m: float = 0.3, hold_s: float = 1.0
    ) -> None:
        self.vz_max, self.vxy_max, self.stall_m, self.hold_s = vz_max, vxy_max, stall_m, hold_s
        self._since: float | None = None

    def reset(self) -> None:
        self._since = None

    def update(self, t: float, vel_ned: np.ndarray, z: float, z_ref: float) -> bool:
        """True once the touchdown conditions held for hold_s (vel_ned m/s, z and z_ref NED m)."""
        v = np.asarray(vel_ned, dtype=float)
        still = (
            abs(float(v[2])) < self.vz_max
            and math.hypot(float(v[0]), float(v[1])) < self.vxy_max
            and z_ref - z > self.stall_m
        )
        if not still:
            self._since = None
            return False
        if self._since is None:
            self._since = t
        return t - self._since >= self.hold_s
