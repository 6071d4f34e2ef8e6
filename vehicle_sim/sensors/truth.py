"""The true state handed to the sensors (Truth): time, NED position, attitude quaternion, body velocity and
the accelerometer truth. Frames and units: DESIGN.md (body FRD, earth NED, SI, quaternions scalar-first
[w, x, y, z] rotating body FRD -> NED).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.frames import quat_to_rot_into


@dataclass(slots=True)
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

    @property
    def r_nb(self) -> np.ndarray:
        """Rotation matrix body FRD -> NED (3x3) of the unit quaternion (Fossen 2021, eq. 2.72;
        common.frames.quat_to_rot_into)."""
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
