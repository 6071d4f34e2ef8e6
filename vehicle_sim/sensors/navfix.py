"""Simulated navigation fix (USBL position + DVL velocity + AHRS attitude): NED position, body velocity,
attitude and body rates, each with white noise; the noisy vectors are one compiled call (navfix_arith).

Default numbers:

- Navigation fix (USBL position + DVL velocity + AHRS attitude): 0.05 m horizontal, 0.02 m vertical (depth
  aided), 0.01 m/s body velocity (DVL class), 0.005 rad attitude, 0.002 rad/s body rate; 10 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from common.frames import quat_mul4, quat_unit4
from vehicle_sim.sensors.noise import NormalStream
from vehicle_sim.sensors.truth import Truth


@njit(cache=True, fastmath=False)
def navfix_arith(z, k, p, nu, std, out) -> None:
    """The noisy vectors of a navigation fix from the draws z[k : k + 12] (position, velocity, rates,
    attitude, 3 each): out[0:3] = p + std[0:3] z (NED m), out[3:6] = nu[:3] + std[3] z (body m/s),
    out[6:9] = nu[3:] + std[4] z (body rad/s), out[9:12] = std[5] z (the attitude error, a body rotation
    vector, rad). The expressions of the numpy form (one product, one sum per element)."""
    for j in range(3):
        out[j] = p[j] + std[j] * z[k + j]
        out[3 + j] = nu[j] + std[3] * z[k + 3 + j]
        out[6 + j] = nu[3 + j] + std[4] * z[k + 6 + j]
        out[9 + j] = std[5] * z[k + 9 + j]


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


@dataclass(frozen=True)
class NavFixSpec:
    """USBL/DVL-style fix. Position std per NED axis (m), body velocity std (m/s), attitude std (rad)."""

    rate_hz: float = 10.0
    position_noise_std_m: tuple[float, float, float] = (0.05, 0.05, 0.02)
    velocity_noise_std_m_s: float = 0.01
    attitude_noise_std_rad: float = 0.005
    rate_noise_std_rad_s: float = 0.002


@dataclass(slots=True)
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
        p, nu = np.asarray(truth.p_ned, dtype=np.float64), np.asarray(truth.nu, dtype=np.float64)
        navfix_arith(buf, i, p, nu, self._std, out)
        q = _quat_perturb(truth.q_wxyz, out[9:12])  # out[9:12]: small rotation in the body frame
        return NavFixSample(
            truth.t_s, out[0:3], out[3:6], q, out[6:9], self._pos_std.copy(), s.velocity_noise_std_m_s,
            s.attitude_noise_std_rad, s.rate_noise_std_rad_s,
        )  # fmt: skip
