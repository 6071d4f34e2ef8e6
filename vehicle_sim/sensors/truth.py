"""The true state handed to the sensors (Truth): time, NED position, attitude quaternion, body velocity and
the accelerometer truth. Frames and units: DESIGN.md (body FRD, earth NED, SI, quaternions scalar-first
[w, x, y, z] rotating body FRD -> NED).

The sensors read the state as one 16-vector [p (3), q (4), nu (6), specific force (3)], the layout of
vehicle_sim.physics.dynamics.RigidBodyPlant.truth_vector (``Truth.vector``). ``VectorTruth`` is the Truth of
such a vector whose fields are made only when read: the simulator hands one out every tick, and most ticks
nobody reads it (HIL_STATE_QUATERNION goes out at the truth rate only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from common.frames import quat_to_rot_into

#: Truth.vector's layout: p_ned [0:3], q_wxyz [3:7], nu [7:13], specific_force_body [13:16]
TRUTH_LEN = 16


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

    def vector(self) -> np.ndarray:
        """The state as one float64 16-vector [p, q, nu, specific force] (TRUTH_LEN): the sensors read it."""
        return np.concatenate(
            (
                np.asarray(self.p_ned, dtype=np.float64).reshape(-1),
                np.asarray(self.q_wxyz, dtype=np.float64).reshape(-1),
                np.asarray(self.nu, dtype=np.float64).reshape(-1),
                np.asarray(self.specific_force_body, dtype=np.float64).reshape(-1),
            )
        )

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


class VectorTruth(Truth):
    """The Truth of one float64 16-vector v (Truth.vector's layout, the caller's own: not copied). Its fields
    are views of v made when read (each read a new view of the same numbers), so a Truth nobody reads costs
    one small object."""

    __slots__ = ("_v",)

    def __init__(self, t_s: float, v: np.ndarray) -> None:
        self.t_s = t_s
        self._v = v

    def vector(self) -> np.ndarray:
        return self._v

    @property  # type: ignore[override]
    def p_ned(self) -> np.ndarray:
        return self._v[0:3]

    @property  # type: ignore[override]
    def q_wxyz(self) -> np.ndarray:
        return self._v[3:7]

    @property  # type: ignore[override]
    def nu(self) -> np.ndarray:
        return self._v[7:13]

    @property  # type: ignore[override]
    def specific_force_body(self) -> np.ndarray:
        return self._v[13:16]

    @property
    def depth_m(self) -> float:
        return float(self._v[2])

    def __getstate__(self) -> tuple:  # copy and pickle: the time and the vector (the fields are views)
        return (self.t_s, self._v)

    def __setstate__(self, state: tuple) -> None:
        self.t_s, self._v = state

    def __repr__(self) -> str:
        return (
            f"VectorTruth(t_s={self.t_s!r}, p_ned={self.p_ned!r}, q_wxyz={self.q_wxyz!r}, nu={self.nu!r}, "
            f"specific_force_body={self.specific_force_body!r})"
        )
