"""Simulated IMU: accelerometer (specific force, gravity included), gyro and magnetometer in body FRD.

Noise model (per axis): ``y = x + b + w`` with white noise ``w ~ N(0, sigma^2)`` per sample and a bias
random walk ``b(t+dt) = b(t) + sigma_rw * sqrt(dt) * N(0, 1)`` (sigma_rw in unit/sqrt(s)). The arithmetic of
a sample is one compiled call (imu_tick, below) instead of ~10 small-array numpy operations. Units: m/s^2,
rad/s, gauss, body FRD; z are the standard normal draws of the sample in draw order.

Default numbers:

- IMU, BlueROV2 Navigator class (TDK ICM-20602 IMU + MEMSIC MMC5983 magnetometer):
  accelerometer noise density 100 ug/sqrt(Hz) x sqrt(125 Hz bandwidth at 250 Hz ODR) = 0.011 m/s^2, doubled
  for hull vibration -> 0.02 m/s^2; gyro 4 mdps/sqrt(Hz) x sqrt(125 Hz) = 7.8e-4 rad/s, doubled ->
  1.5e-3 rad/s; bias random walks of a consumer MEMS part, 4e-4 m/s^2/sqrt(s) and 4e-5 rad/s/sqrt(s)
  (order of the figures PX4's Gazebo IMU model uses); magnetometer 2 mG (0.002 gauss) per sample, the part's
  0.4 mG RMS plus thruster-current disturbance.
- Earth field: a constant NED vector, Trondheim fjord (WMM 2020, about 63.4 N 10.4 E):
  [0.134, 0.008, 0.505] gauss (13.4 uT north, 0.8 uT east, 50.5 uT down).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from common.frames import quat_to_rot_into
from common.frames import warm_up as _warm_frames
from common.geo import DEFAULT_EARTH_FIELD_NED_GAUSS
from vehicle_sim.sensors.noise import NormalStream
from vehicle_sim.sensors.truth import Truth

EARTH_FIELD_NED_GAUSS = DEFAULT_EARTH_FIELD_NED_GAUSS  # at the default home (common.geo)


# --------------------------------------------------------------------------------------------- kernels
@njit(cache=True, fastmath=False)
def imu_arith(z, k0, sq, sig, bias, sf, w, std_a, std_g, acc, gyr) -> int:
    """Walk the biases (rows of bias: accel, gyro, mag; in place) by sig[i] * sq * z for the walks that are
    on (sig[i] > 0, in this order; sq = sqrt(dt), 0 for no walk), then acc = sf + b_a + std_a z,
    gyr = w[3:] + b_g + std_g z. The draws are read from z[k0]; returns the index in z of the first unused
    one (the magnetometer's)."""
    ba, bg = bias[0], bias[1]
    k = k0
    if sq > 0.0:
        for i in range(3):
            if sig[i] > 0.0:
                b = bias[i]
                s = sig[i] * sq
                for j in range(3):
                    b[j] += s * z[k + j]
                k += 3
    for j in range(3):
        acc[j] = sf[j] + ba[j] + std_a * z[k + j]
        gyr[j] = w[3 + j] + bg[j] + std_g * z[k + 3 + j]
    return k + 6


@njit(cache=True, fastmath=False)
def mag_out(mag_body, bm, std_m, z, k, out) -> None:
    """out = mag_body + bm + std_m z[k : k + 3] (gauss, body FRD): the magnetometer's noisy output."""
    for j in range(3):
        out[j] = mag_body[j] + bm[j] + std_m * z[k + j]


@njit(cache=True, fastmath=False)
def imu_tick(z, k0, t, with_mag, st, sf, w, mag_body, out) -> int:
    """One whole IMU sample at time t (s): out[0:3] accel, out[3:6] gyro, out[6:9] mag (body FRD).

    st (7, 3), the IMU's state and numbers (rows 0-4 changed in place): rows 0-2 the accel, gyro and mag
    biases, row 3 the last mag output, st[4, 0] the time of the last sample (NaN before the first), row 5 the
    bias walk sigmas (accel, gyro, mag; unit/sqrt(s)), row 6 the white-noise sigmas (accel, gyro, mag).
    dt = t - that time (no walk for dt <= 0 or the first sample), then imu_arith; with_mag: mag = mag_body +
    b_m + std_m z (mag_out), kept in row 3, else row 3 is repeated. The draws are read from z[k0]; returns
    the index of the first unused one."""
    dt = t - st[4, 0]
    sq = math.sqrt(dt) if dt > 0.0 else 0.0  # the first sample: NaN > 0 is False
    st[4, 0] = t
    k = imu_arith(z, k0, sq, st[5], st, sf, w, st[6, 0], st[6, 1], out[0:3], out[3:6])
    if with_mag:
        mag_out(mag_body, st[2], st[6, 2], z, k, out[6:9])
        for j in range(3):
            st[3, j] = out[6 + j]
        return k + 3
    for j in range(3):
        out[6 + j] = st[3, j]
    return k


@njit(cache=True, fastmath=False)
def imu_tick_v(z, k0, t, with_mag, st, v, mag_body, out) -> int:
    """imu_tick of the truth 16-vector v (vehicle_sim.sensors.truth.Truth.vector: nu v[7:13], specific force
    v[13:16]): one call for the sample of a tick."""
    return imu_tick(z, k0, t, with_mag, st, v[13:16], v[7:13], mag_body, out)


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernels once per process, when the IMU is built. Idempotent."""
    global _warm
    if _warm:
        return
    z = np.zeros(3)
    imu_arith(
        np.zeros(15), 0, 0.1, np.ones(3), np.zeros((3, 3)), z, np.zeros(6), 0.0, 0.0, np.empty(3), np.empty(3)
    )
    mag_out(z, z, 0.0, np.zeros(9), 6, np.empty(3))
    st = np.zeros((7, 3))
    st[4, 0] = np.nan
    for with_mag in (True, False):
        imu_tick(np.zeros(18), 0, 0.0, with_mag, st, z, np.zeros(6), z, np.empty(9))
        imu_tick_v(np.zeros(18), 0, 0.0, with_mag, st, np.zeros(16), z, np.empty(9))
    _warm_frames()
    _warm = True


# --------------------------------------------------------------------------------------------- sensor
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


@dataclass(slots=True)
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


class Imu:
    """Accelerometer (specific force, gravity included), gyro and magnetometer in body FRD."""

    def __init__(self, spec: ImuSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        # the state of the compiled sample (imu_tick, above), changed in place: rows 0-2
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

    def kernel_state(self) -> tuple[np.ndarray, NormalStream, int]:
        """(st, draws, n_max) for a caller that runs imu_tick in its own compiled call
        (vehicle_sim.fused_tick): imu_tick's state array (changed in place), the draw stream
        (NormalStream.ahead / skip_to) and the most draws one sample takes (a refill where ``sample`` would
        refill needs them)."""
        return self._st, self._z, self._n_max

    def mag_body(self, q: np.ndarray) -> np.ndarray:
        """The earth field in body FRD (gauss) at the attitude q (4, scalar-first): R^T m_ned, the
        magnetometer's input (imu_tick's mag_body), a fresh vector."""
        # numpy's product (its rounding, BLAS's), not a kernel's: m_ned . R is the same BLAS call (gemv) as
        # R.T @ m_ned and m_ned @ R (so the same bits), ndarray.dot without the matmul ufunc's dispatch
        # (~0.4 us against ~1.1 us); R of q into our scratch (Truth.r_nb's numbers)
        quat_to_rot_into(q, self._r)
        return self._field_ned.dot(self._r)

    def mag_body_r(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(mag_body(q), R of q) for a caller that also needs Truth.r_nb of q (vehicle_sim.fused_tick: v_ned):
        R is the IMU's scratch, valid until the next call."""
        return self.mag_body(q), self._r

    def no_mag(self) -> np.ndarray:
        """imu_tick's mag_body of a sample without the magnetometer (not read)."""
        return self._no_mag

    def sample(self, truth: Truth, with_mag: bool = True) -> ImuSample:
        """The sample at truth.t_s (``sample_v`` of truth.vector())."""
        return self.sample_v(truth.t_s, truth.vector(), with_mag)

    def sample_v(self, t: float, v: np.ndarray, with_mag: bool = True) -> ImuSample:
        """The sample at time t (s) of the truth 16-vector v (Truth.vector's layout, float64). The draws of
        the whole sample, consumed in the order of separate draws (bias walks of accel, gyro, mag when on and
        dt > 0, then accel, gyro, mag noise): the same numbers as drawing 3 at a time. Arithmetic compiled
        (imu_tick_v): b += sig sqrt(dt) z; accel = f + b_a + std z; gyro = w + b_g + std z; mag = R^T m_ned +
        b_m + std z (else the last mag again)."""
        zs = self._z  # the draws are z[i:...] (NormalStream.reserve, inline; a refill keeps the order,
        i = zs._i  # so refilling when the most a sample can take does not fit changes no number)
        if i + self._n_max > zs._buf.shape[0]:
            zs._refill(self._n_max)
            i = 0
        out = np.empty(9)
        mb = self.mag_body(v[3:7]) if with_mag else self._no_mag
        zs._i = imu_tick_v(zs._buf, i, t, with_mag, self._st, v, mb, out)
        return ImuSample(t, out[0:3], out[3:6], out[6:9], with_mag, True)
