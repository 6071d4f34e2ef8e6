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


@njit(cache=True, fastmath=False)
def quat_perturb4(w, x, y, z, d0, d1, d2):
    """q (x) exp(dtheta / 2): the unit quaternion (scalar first, w >= 0) of R(q) R(dtheta), dtheta = (d0,
    d1, d2) a rotation vector (rad) in the body frame; q = (w, x, y, z) is normalised first. sin(ang/2)/ang
    has its series near 0 (as scipy's from_rotvec); ang^4 is pow's (libm's, as Python's ** of a float)."""
    w, x, y, z = quat_unit4(w, x, y, z)
    ang = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    k = 0.5 - ang * ang / 48.0 + math.pow(ang, 4.0) / 3840.0 if ang <= 1e-3 else math.sin(ang / 2) / ang
    a, b, c, d = quat_mul4(w, x, y, z, math.cos(ang / 2), k * d0, k * d1, k * d2)
    if a < 0.0:
        return -a, -b, -c, -d
    return a, b, c, d


@njit(cache=True, fastmath=False)
def navfix_tick(z, k, v, std, out) -> None:
    """A whole fix of the truth 16-vector v (vehicle_sim.sensors.truth.Truth.vector) from the draws
    z[k : k + 12]: out[0:12] as navfix_arith (position, velocity, rates, attitude error), out[12:16] the
    noisy attitude q (x) exp(err / 2) (quat_perturb4)."""
    navfix_arith(z, k, v[0:3], v[7:13], std, out)
    q = quat_perturb4(v[3], v[4], v[5], v[6], out[9], out[10], out[11])
    for j in range(4):
        out[12 + j] = q[j]


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernel with the types the sensor passes, once per process, when a NavFix is
    built. Idempotent."""
    global _warm
    if _warm:
        return
    v = np.zeros(16)
    v[3] = 1.0  # a unit quaternion (a zero one divides by zero, as Python's quat_unit4)
    navfix_tick(np.zeros(12), 0, v, np.zeros(6), np.empty(16))
    _warm = True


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
        warm_up()

    def sample(self, truth: Truth) -> NavFixSample:
        """``sample_v`` of truth.vector() at truth.t_s."""
        return self.sample_v(truth.t_s, truth.vector())

    def sample_v(self, t: float, v: np.ndarray) -> NavFixSample:
        """At time t (s) of the truth 16-vector v (Truth.vector's layout): pos = p + std z, vel = nu[:3] +
        std z, rates = nu[3:] + std z, q = q (x) exp(std z / 2), draws in that order; one compiled call
        (navfix_tick: the same products and sums as numpy's)."""
        s = self.spec
        buf, i = self._z.reserve(12)  # position, velocity, rates, attitude: 3 each, in that order
        out = np.empty(16)
        navfix_tick(buf, i, v, self._std, out)
        return NavFixSample(
            t, out[0:3], out[3:6], out[12:16], out[6:9], self._pos_std.copy(), s.velocity_noise_std_m_s,
            s.attitude_noise_std_rad, s.rate_noise_std_rad_s,
        )  # fmt: skip
