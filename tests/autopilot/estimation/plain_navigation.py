"""The oracle of tests/autopilot/estimation/test_estimation_state.py: NavigationEstimator as it was before
its state moved into one array (main at 93ab24c), each attribute its own Python object or numpy array, the
compiled pieces called one by one (imu_update, axis_update, navfix_update and the input checks). Kept
verbatim but for the estimate (its compiled estimate_out, gone from the product, written out here on the
same scalars) and the two fused calls (update_imu_pressure and update_imu_pressure_run, which the oracle
leaves out: their meaning is update_imu then update_pressure per instant)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from autopilot.estimation.kernels import (
    N_IMU_PAR,
    PAR_ACC_MAX,
    PAR_DECL,
    PAR_G,
    PAR_GYR_MAX,
    PAR_KI,
    PAR_KMAG,
    PAR_KP,
    PAR_QACC,
    PAR_QBIAS,
    all_finite,
    imu_sample_ok,
    navfix_inputs_plain,
    warm_up,
)
from common.frames import (
    euler_to_quat,
    quat_euler3,
    quat_mul4,
    quat_rot9,
    quat_to_rot,
    quat_to_rot_into,
    quat_unit4,
)
from common.geo import DEFAULT_ORIGIN, GeoOrigin

G = 9.80665  # standard gravity, m/s^2


# the compiled pieces as they were (separate arrays, an array per scalar update), kept with the oracle
@njit(cache=True, fastmath=False)
def scalar_update(x, p, idx, z, r, may_reject) -> bool:
    """Scalar Kalman update of one axis filter (x: 3 [p, v, b_a], p: 3 x 3, both in place) with the
    measurement z of state ``idx`` and variance r: K = P[:, idx] / (P[idx, idx] + r), x += K innov,
    P <- sym(P - K P[idx, :]). With may_reject, an innovation beyond 5 sigma is refused (returns False,
    nothing changed)."""
    innov = z - x[idx]
    s = p[idx, idx] + r
    if may_reject and innov * innov / s > 25.0:
        return False
    k0, k1, k2 = p[0, idx] / s, p[1, idx] / s, p[2, idx] / s
    x[0] += k0 * innov
    x[1] += k1 * innov
    x[2] += k2 * innov
    r0, r1, r2 = p[idx, 0], p[idx, 1], p[idx, 2]
    n = np.empty((3, 3))
    for i, k in enumerate((k0, k1, k2)):
        n[i, 0] = p[i, 0] - k * r0
        n[i, 1] = p[i, 1] - k * r1
        n[i, 2] = p[i, 2] - k * r2
    for i in range(3):
        for j in range(3):
            p[i, j] = 0.5 * (n[i, j] + n[j, i])
    return True


@njit(cache=True, fastmath=False)
def axis_update(x, p, axis, idx, z, r, may_reject) -> bool:
    """scalar_update on the filter of NED axis ``axis`` (x: 3 x 3, p: 3 x 3 x 3, in place): no views to
    build on the Python side."""
    return scalar_update(x[axis], p[axis], idx, z, r, may_reject)


@njit(cache=True, fastmath=False)
def navfix_update(x, p, pos, v_ned, has_vel, r_pos, r_vel, may_reject) -> bool:
    """A nav fix on filters that all hold a position: the three position updates (pos: NED m, variance r_pos
    m^2), then, with has_vel, the three velocity updates (v_ned: NED m/s, variance r_vel), each as
    scalar_update in that order; True when none was rejected (every update runs either way)."""
    ok = True
    for i in range(3):
        ok &= scalar_update(x[i], p[i], 0, pos[i], r_pos, may_reject)
    if has_vel:
        for i in range(3):
            ok &= scalar_update(x[i], p[i], 1, v_ned[i], r_vel, may_reject)
    return ok


@njit(cache=True, fastmath=False)
def imu_step(
    q, bias, omega, x, p, acc, gyr, mag, has_mag, dt, g, k_p, k_i, k_mag, declination, q_acc, q_bias
):
    """One IMU sample of dt s (> 0): attitude q (4), gyro bias (3), bias-corrected rate omega (3) and the
    translation filters x (3 axes x [p, v, b_a]), p (3 x 3 x 3) are updated in place.

    acc: specific force (m/s^2), gyr: rates (rad/s), mag: field (gauss, used when has_mag), body FRD.
    g: gravity (m/s^2); k_p, k_i, k_mag, declination (rad): filter gains; q_acc, q_bias: noise densities
    ((m/s^2)^2 s, (m/s^2)^2 / s)."""
    # long: one compiled kernel kept whole: it runs for every IMU sample, and split it would pay a call per
    # part and hand the new attitude from the Mahony step to the Kalman prediction through arrays
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    # R = R_b^n of q; row 2 is R' e_z (the estimated body "down"), rows 0-1 rotate mag to the earth frame
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_rot9(qw, qx, qy, qz)
    wm0 = 0.0
    wm1 = 0.0
    wm2 = 0.0
    ax, ay, az = acc[0], acc[1], acc[2]
    na = math.sqrt(ax * ax + ay * ay + az * az)
    if abs(na - g) < 1.5:
        vm0, vm1, vm2 = -ax / na, -ay / na, -az / na  # measured body "down"
        wm0 += k_p * (vm1 * r22 - vm2 * r21)  # k_P (v_meas x v_est), v_est = R' e_z = row 2 of R
        wm1 += k_p * (vm2 * r20 - vm0 * r22)
        wm2 += k_p * (vm0 * r21 - vm1 * r20)
    if has_mag and k_mag > 0:
        me0 = r00 * mag[0] + r01 * mag[1] + r02 * mag[2]
        me1 = r10 * mag[0] + r11 * mag[1] + r12 * mag[2]
        if math.hypot(me0, me1) > 1e-6:
            dpsi = math.atan2(me1, me0) - declination  # psi_hat - psi (mag)
            dpsi = (dpsi + math.pi) % (2 * math.pi) - math.pi
            c = -k_mag * dpsi  # R' [0, 0, c]
            wm0 += r20 * c
            wm1 += r21 * c
            wm2 += r22 * c
    wm = (wm0, wm1, wm2)
    for i in range(3):
        b = bias[i] - k_i * wm[i] * dt
        bias[i] = min(max(b, -0.1), 0.1)  # MEMS gyro bias stays well below 0.1 rad/s
        omega[i] = gyr[i] - bias[i]
    w0, w1, w2 = omega[0] + wm0, omega[1] + wm1, omega[2] + wm2
    nw = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    ang = nw * dt
    if ang > 1e-12:
        cw = math.cos(ang / 2)
        s = math.sin(ang / 2) / nw
        bw, bx, by, bz = cw, s * w0, s * w1, s * w2
        qw, qx, qy, qz = quat_unit4(*quat_mul4(qw, qx, qy, qz, bw, bx, by, bz))  # q (x) dq, normalised
        q[0], q[1], q[2], q[3] = qw, qx, qy, qz
    # --- translation prediction with the new attitude: a_ned = R f + [0, 0, g]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_rot9(qw, qx, qy, qz)
    a0 = r00 * ax + r01 * ay + r02 * az
    a1 = r10 * ax + r11 * ay + r12 * az
    a2 = r20 * ax + r21 * ay + r22 * az + g
    a = (a0, a1, a2)
    f01 = dt
    f02 = -0.5 * dt * dt
    f12 = -dt
    qa = q_acc * dt
    qb = q_bias * dt
    q00 = qa * dt * dt / 3
    q01 = qa * dt / 2
    for i in range(3):
        u = a[i] - x[i, 2]
        x[i, 0] += x[i, 1] * dt + 0.5 * u * dt * dt
        x[i, 1] += u * dt
        # P <- F P F' + Q with F = [[1, dt, -dt^2/2], [0, 1, -dt], [0, 0, 1]]
        m00, m01, m02 = p[i, 0, 0], p[i, 0, 1], p[i, 0, 2]
        m10, m11, m12 = p[i, 1, 0], p[i, 1, 1], p[i, 1, 2]
        m20, m21, m22 = p[i, 2, 0], p[i, 2, 1], p[i, 2, 2]
        # T = F P
        t00 = m00 + f01 * m10 + f02 * m20
        t01 = m01 + f01 * m11 + f02 * m21
        t02 = m02 + f01 * m12 + f02 * m22
        t10 = m10 + f12 * m20
        t11 = m11 + f12 * m21
        t12 = m12 + f12 * m22
        # (F P) F'
        p[i, 0, 0] = t00 + t01 * f01 + t02 * f02 + q00
        p[i, 0, 1] = t01 + t02 * f12 + q01
        p[i, 0, 2] = t02
        p[i, 1, 0] = t10 + t11 * f01 + t12 * f02 + q01
        p[i, 1, 1] = t11 + t12 * f12 + qa
        p[i, 1, 2] = t12
        p[i, 2, 0] = m20 + m21 * f01 + m22 * f02
        p[i, 2, 1] = m21 + m22 * f12
        p[i, 2, 2] = m22 + qb


@njit(cache=True, fastmath=False)
def imu_update(q, bias, omega, x, p, acc, gyr, mag, has_mag, dt, par) -> bool:
    if not imu_sample_ok(acc, gyr, mag, has_mag, par[PAR_ACC_MAX], par[PAR_GYR_MAX]):
        return False
    imu_step(
        q, bias, omega, x, p, acc, gyr, mag, has_mag, dt, par[PAR_G], par[PAR_KP], par[PAR_KI], par[PAR_KMAG],
        par[PAR_DECL], par[PAR_QACC], par[PAR_QBIAS],
    )  # fmt: skip
    return True


# Full scale of common MEMS IMUs (+-16 g, +-2000 deg/s): a sample beyond it is broken, not motion. Refusing it
# (ValueError, counted by the caller) keeps one absurd but finite sample from flinging the Kalman state away.
IMU_ACCEL_MAX = 16.0 * G  # m/s^2
IMU_GYRO_MAX = math.radians(2000.0)  # rad/s
PRESSURE_MAX_PA = 1.2e8  # deeper than the deepest ocean (~1.1e8 Pa at 11 km)
NAVFIX_POS_MAX_M = 1e6  # a fix 1000 km from home is broken
NAVFIX_VEL_MAX = 100.0  # m/s
# A sample stamped this far (s) from the newest time seen is refused, so one bogus stamp cannot make every
# source look stale forever; this many such samples in a row are a real new time base (a restarted simulator).
MAX_TIME_JUMP_S = 5.0
TIME_RESYNC_SAMPLES = 50
_NO_MAG = np.zeros(3)  # placeholder for the compiled IMU step when no magnetometer sample came
_NO_QUAT = np.zeros(4)  # placeholder for the nav-fix check when the fix has no attitude


def _flat(a) -> np.ndarray:
    """a as a flat float array (a itself, viewed, when it is one already: nothing here keeps or changes it);
    TypeError/ValueError when it cannot be one."""
    return np.asarray(a, dtype=float).reshape(-1)


def _finite_vec(a, n: int, what: str) -> np.ndarray:
    """a as a fresh float array of n finite elements, or ValueError (what: the name in the message)."""
    v = np.array(a, dtype=float).reshape(-1)
    if v.shape != (n,):
        raise ValueError(f"{what} must have {n} elements, got {v.shape[0]}")
    if not all_finite(v):
        raise ValueError(f"{what} is not finite: {v}")
    return v


def _finite(x, what: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise ValueError(f"{what} is not a number: {x!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{what} is not finite: {v}")
    return v


# A first pressure reading at the surface bounds z from below only: the 1-sigma (m) of the z it anchors.
SURFACE_ANCHOR_SIGMA_M = 0.5
SIGMA_COAST_ACC = 0.5  # m/s^2: acceleration a vehicle may have unseen while the IMU is lost (coasting model)
# update_range_down: the bottom's depth changes under a moving vehicle as a random walk of this density
# (m/sqrt(s)): a 10 % slope under a 0.5 m/s vehicle changes it by 0.05 m per s
BOTTOM_WALK_M = 0.05
RANGE_MAX_M = 1000.0  # a down-looking range beyond this is broken (a DVL's bottom lock ends near 50-200 m)


def _packed(index: int, doc: str) -> property:
    """An attribute kept in the packed parameter array of the compiled IMU step
    (NavigationEstimator._imu_par), so a change (e.g. the GCS's declination parameter) reaches the next
    sample."""

    def get(self) -> float:
        return float(self._imu_par[index])

    def set_(self, value: float) -> None:
        self._imu_par[index] = float(value)

    return property(get, set_, doc=doc)


class NavigationEstimator:
    """Fuses IMU, pressure, nav fixes and GPS; estimate() -> (eta, nu). Times t in seconds (any epoch)."""

    k_p = _packed(PAR_KP, "Mahony proportional gain (rad/s)")
    k_i = _packed(PAR_KI, "Mahony integral (gyro bias) gain (rad/s^2 per rad)")
    k_mag = _packed(PAR_KMAG, "heading gain of the magnetometer (rad/s per rad)")
    declination = _packed(PAR_DECL, "magnetic declination, east of true north (rad)")
    q_acc = _packed(PAR_QACC, "accelerometer white-noise variance density ((m/s^2)^2 s)")
    q_bias = _packed(PAR_QBIAS, "accelerometer bias random-walk variance density ((m/s^2)^2 / s)")

    def __init__(
        self,
        water_density: float = 997.0,
        atmosphere_pa: float = 101325.0,
        origin: GeoOrigin = DEFAULT_ORIGIN,
        k_p: float = 0.5,
        k_i: float = 0.02,
        k_mag: float = 0.3,
        k_quat: float = 0.0,
        mag_declination_rad: float = 0.0,
        sigma_pos: float = 0.1,
        sigma_vel: float = 0.02,
        sigma_depth: float = 0.02,
        sigma_acc: float = 0.05,
        sigma_bias: float = 1e-3,
        timeouts: dict[str, float] | None = None,
        pressure_lever_body=(0.0, 0.0, 0.0),
        surface_band_m: float = 0.02,
    ) -> None:
        """water_density kg/m^3, atmosphere_pa Pa; k_p (rad/s), k_i (rad/s^2 per rad) Mahony gains; k_mag
        heading gain (rad/s per rad); k_quat 0..1 blend of an external attitude per nav fix (0 = ignore);
        mag_declination_rad east of true north; sigma_* 1-sigma noise figures (m, m/s, m/s^2, m/s^2/sqrt(s));
        timeouts s per source for `health`; pressure_lever_body: pressure port position (body FRD, m);
        surface_band_m: a pressure depth (m of water) up to this counts as "at or above the surface" (the
        module docstring); 0.02 m is 4 sigma of a 50 Pa sensor (MS5837 class, 20-50 Pa), quantum included."""
        if not (water_density > 0 and math.isfinite(water_density)):
            raise ValueError(f"water_density must be > 0 kg/m^3, got {water_density}")
        if not (0.0 <= surface_band_m < 1.0):
            raise ValueError(f"surface_band_m must be in [0, 1) m, got {surface_band_m}")
        self._rot = np.empty((3, 3))  # scratch rotation matrix (never handed out)
        self._imu_par = np.zeros(N_IMU_PAR)  # the compiled IMU step's constants (the properties above)
        par = self._imu_par
        par[PAR_G], par[PAR_ACC_MAX], par[PAR_GYR_MAX] = G, IMU_ACCEL_MAX, IMU_GYRO_MAX
        self.surface_band = float(surface_band_m)
        self.rho = float(water_density)
        self.p_atm = float(atmosphere_pa)
        self.origin = origin
        self.k_p, self.k_i, self.k_mag, self.k_quat = float(k_p), float(k_i), float(k_mag), float(k_quat)
        self.declination = float(mag_declination_rad)
        self.r_pos, self.r_vel, self.r_depth = sigma_pos**2, sigma_vel**2, sigma_depth**2
        self.q_acc, self.q_bias = sigma_acc**2, sigma_bias**2
        self.pressure_lever = np.asarray(pressure_lever_body, dtype=float).reshape(3)
        self.timeouts = {"imu": 0.1, "pressure": 0.5, "navfix": 1.0, "gps": 2.0}
        if timeouts:
            self.timeouts.update(timeouts)
        self.reset()
        warm_up()  # the compiled IMU step is loaded now, not at the first sample (once per process)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.gyro_bias = np.zeros(3)
        self.omega = np.zeros(3)  # last bias-corrected body rate, rad/s
        self.attitude_init = False
        self.x = np.zeros((3, 3))  # per NED axis: [p, v, b_a]
        self.P = np.tile(np.diag([1e4, 1.0, 0.1]), (3, 1, 1))
        self.pos_init = np.zeros(3, dtype=bool)
        self.t_last: dict[str, float | None] = {"imu": None, "pressure": None, "navfix": None, "gps": None}
        self.t_now: float | None = None
        self.rejects = {"navfix": 0, "gps": 0, "pressure": 0}
        self._consecutive = {"navfix": 0, "gps": 0, "pressure": 0}
        self.rejected_total = 0
        self._time_jumps = 0
        self._t_coast: float | None = None
        self.bottom: tuple[float, float, float] | None = None  # update_range_down: (t, depth m, variance)
        self.range_used = self.range_rejects = 0

    def _coast(self, t: float) -> None:
        """Without IMU samples (lost for longer than its timeout) the Kalman prediction that imu_step makes
        stops, and the position filters would freeze (P -> 0, gain -> 0). Predict here instead with a
        constant-velocity model (white acceleration of sigma_coast_acc) up to t, so pressure and nav fixes
        keep steering position and velocity."""
        t_imu = self.t_last["imu"]
        if t_imu is None or t - t_imu <= self.timeouts["imu"]:
            self._t_coast = None
            return
        t0 = max(t_imu, self._t_coast) if self._t_coast is not None else t_imu
        dt = t - t0
        self._t_coast = t if self._t_coast is None else max(self._t_coast, t)
        if not 0.0 < dt <= 5.0:
            return
        f = np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        q = np.zeros((3, 3))
        q[:2, :2] = SIGMA_COAST_ACC**2 * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        for i in range(3):
            self.x[i] = f @ self.x[i]
            self.P[i] = f @ self.P[i] @ f.T + q

    def _tick(self, t: float, kind: str) -> None:
        """Record a sample time; ValueError for a time jump (see MAX_TIME_JUMP_S), nothing changed then."""
        if self.t_now is not None and abs(t - self.t_now) > MAX_TIME_JUMP_S:
            self._time_jumps += 1
            if self._time_jumps < TIME_RESYNC_SAMPLES:
                raise ValueError(
                    f"{kind} time {t:.3f} s jumps {t - self.t_now:+.3f} s from {self.t_now:.3f} s"
                )
            self.t_now = None  # the stream really moved on: adopt its time
            self.t_last = dict.fromkeys(self.t_last)
        self._time_jumps = 0
        self.t_last[kind] = t
        self.t_now = t if self.t_now is None else max(self.t_now, t)

    @property
    def health(self) -> dict[str, bool]:
        """Per source: True when its last sample is younger than its timeout (relative to the newest one)."""
        out = {}
        for k, to in self.timeouts.items():
            tl = self.t_last[k]
            out[k] = tl is not None and self.t_now is not None and (self.t_now - tl) <= to
        return out

    @property
    def rotation(self) -> np.ndarray:
        return quat_to_rot(self.q)

    # ------------------------------------------------------------------ attitude
    def _init_attitude(self, accel: np.ndarray, mag: np.ndarray | None) -> None:
        phi = math.atan2(-accel[1], -accel[2])
        theta = math.atan2(accel[0], math.hypot(accel[1], accel[2]))
        psi = 0.0
        if mag is not None and np.linalg.norm(mag) > 0:
            q0 = euler_to_quat(phi, theta, 0.0)
            m_e = quat_to_rot(q0) @ mag
            psi = -(math.atan2(m_e[1], m_e[0]) - self.declination)
        self.q = euler_to_quat(phi, theta, psi)
        self.attitude_init = True

    def update_imu(self, t: float, accel_frd, gyro_frd, mag_frd_gauss=None) -> None:
        """IMU sample: specific force (m/s^2), rates (rad/s), optional magnetic field (gauss); body FRD."""
        # a regular step of a levelled filter: checks and step in one compiled call, the arrays read in place
        # (the edges hand flat float64 arrays, which asarray passes through); the first samples, gaps and
        # refused samples take _update_imu (which names the problem)
        try:
            tf = float(t)
            acc = np.asarray(accel_frd, dtype=float)
            gyr = np.asarray(gyro_frd, dtype=float)
            mag = None if mag_frd_gauss is None else np.asarray(mag_frd_gauss, dtype=float)
        except (TypeError, ValueError):
            acc = None
        t_now = self.t_now
        if (
            acc is not None
            and t_now is not None
            and abs(tf - t_now) <= MAX_TIME_JUMP_S  # NaN/inf fail here
            and self.attitude_init
            and acc.shape == (3,) == gyr.shape
            and (mag is None or mag.shape == (3,))
        ):
            t_last = self.t_last
            t_prev = t_last["imu"]
            if t_prev is not None and 0.0 < tf - t_prev <= 0.5:
                has_mag = mag is not None
                if imu_update(
                    self.q, self.gyro_bias, self.omega, self.x, self.P, acc, gyr,
                    mag if has_mag else _NO_MAG, has_mag, tf - t_prev, self._imu_par,
                ):  # fmt: skip
                    self._time_jumps = 0  # _tick's usual case
                    t_last["imu"] = tf
                    if tf > t_now:
                        self.t_now = tf
                    return
        self._update_imu(t, accel_frd, gyro_frd, mag_frd_gauss)

    def _update_imu(self, t: float, accel_frd, gyro_frd, mag_frd_gauss) -> None:
        """update_imu's other cases: the first samples, gaps, and the errors."""
        t = _finite(t, "imu t")
        try:  # a well-formed sample: the checks in one compiled call
            acc = _flat(accel_frd)
            gyr = _flat(gyro_frd)
            mag = None if mag_frd_gauss is None else _flat(mag_frd_gauss)
            ok = acc.shape == gyr.shape == (3,) and (mag is None or mag.shape == (3,))
            ok = ok and imu_sample_ok(acc, gyr, _NO_MAG if mag is None else mag, mag is not None,
                                      IMU_ACCEL_MAX, IMU_GYRO_MAX)  # fmt: skip
        except (TypeError, ValueError):
            ok = False
        if not ok:  # the checks one by one: the error names the first problem
            acc = _finite_vec(accel_frd, 3, "accel")
            gyr = _finite_vec(gyro_frd, 3, "gyro")
            mag = None if mag_frd_gauss is None else _finite_vec(mag_frd_gauss, 3, "mag")
            if np.abs(acc).max() > IMU_ACCEL_MAX or np.abs(gyr).max() > IMU_GYRO_MAX:
                raise ValueError(f"IMU sample beyond full scale (16 g, 2000 deg/s): accel {acc}, gyro {gyr}")
        t_prev = self.t_last["imu"]
        self._tick(t, "imu")
        if not self.attitude_init:
            if np.linalg.norm(acc) < 0.5 * G:  # free fall or a dead sensor: no gravity to level on yet
                return
            self._init_attitude(acc, mag)
            self.omega = gyr - self.gyro_bias
            return
        dt = 0.0 if t_prev is None else t - t_prev
        if not (0.0 < dt <= 0.5):  # first sample, repeated or out-of-order stamp, or a long gap: no step
            self.omega = gyr - self.gyro_bias
            return
        # Mahony attitude step + Kalman prediction of the module docstring, compiled (one call, see
        # autopilot.estimation.kernels.imu_step); q, gyro_bias, omega, x, P are updated in place
        imu_update(
            self.q, self.gyro_bias, self.omega, self.x, self.P, acc, gyr, _NO_MAG if mag is None else mag,
            mag is not None, dt, self._imu_par,
        )  # fmt: skip

    def _apply_quat(self, quat: np.ndarray) -> None:
        """Blend an external attitude (k_quat = 0: ignored; 1: adopted)."""
        if self.k_quat <= 0:
            return
        qm = quat / np.linalg.norm(quat)
        if not self.attitude_init or self.k_quat >= 1:
            self.q = qm.copy()
            self.attitude_init = True
            return
        if np.dot(qm, self.q) < 0:
            qm = -qm
        q = (1 - self.k_quat) * self.q + self.k_quat * qm
        self.q = q / np.linalg.norm(q)

    # ------------------------------------------------------------------ translation
    def _scalar_update(self, axis: int, idx: int, z: float, r: float, kind: str, gate: bool = True) -> bool:
        may_reject = gate and self._consecutive[kind] < 5
        return axis_update(self.x, self.P, axis, idx, float(z), float(r), may_reject)  # compiled

    def _anchor(self, axis: int, pos: float) -> None:
        self.x[axis, 0] = pos
        self.P[axis, 0, :] = 0.0
        self.P[axis, :, 0] = 0.0
        self.P[axis, 0, 0] = self.r_pos
        self.pos_init[axis] = True

    def _pos_all_init(self) -> bool:
        pi = self.pos_init
        return bool(pi[0] and pi[1] and pi[2])

    def _count(self, kind: str, accepted: bool) -> None:
        if accepted:
            self._consecutive[kind] = 0
        else:
            self._consecutive[kind] += 1
            self.rejects[kind] += 1
            self.rejected_total += 1

    def update_navfix(self, t: float, pos_ned, vel_body, quat=None) -> None:
        """Nav fix (DVL/USBL/INS): NED position (m), body FRD velocity (m/s), optional attitude quaternion
        (scalar-first, body -> NED). Any of pos_ned / vel_body may be None."""
        # the usual fix (flat arrays of 3 and 4, which asarray passes through or converts, plainly in range)
        # is checked in one compiled call; anything else takes the checks one by one (they name the problem)
        try:
            t = float(t)
            p = None if pos_ned is None else np.asarray(pos_ned, dtype=float)
            v = None if vel_body is None else np.asarray(vel_body, dtype=float)
            qq = None if quat is None else np.asarray(quat, dtype=float)
            plain = (
                math.isfinite(t)
                and p is not None
                and v is not None
                and p.shape == (3,) == v.shape
                and (qq is None or qq.shape == (4,))
            )
        except (TypeError, ValueError):
            plain = False
        if not (
            plain
            and navfix_inputs_plain(
                p, v, _NO_QUAT if qq is None else qq, qq is not None, NAVFIX_POS_MAX_M, NAVFIX_VEL_MAX
            )
        ):  # the checks one by one, on fresh copies: the error names the first problem
            t = _finite(t, "navfix t")
            p = None if pos_ned is None else _finite_vec(pos_ned, 3, "pos_ned")
            v = None if vel_body is None else _finite_vec(vel_body, 3, "vel_body")
            qq = None if quat is None else _finite_vec(quat, 4, "quat")
            if qq is not None and np.linalg.norm(qq) < 0.5:
                raise ValueError(f"quat is not a unit quaternion: {qq}")
            if p is not None and np.abs(p).max() > NAVFIX_POS_MAX_M:
                raise ValueError(f"pos_ned beyond {NAVFIX_POS_MAX_M:g} m from home: {p}")
            if v is not None and np.abs(v).max() > NAVFIX_VEL_MAX:
                raise ValueError(f"vel_body beyond {NAVFIX_VEL_MAX:g} m/s: {v}")
        self._coast(t)
        self._tick(t, "navfix")
        if qq is not None:
            self._apply_quat(qq)
        ok = True
        lost = self._consecutive["navfix"] >= 5
        if p is not None and lost:  # lost: re-anchor on the fix
            for i in range(3):
                self._anchor(i, p[i])
                self.P[i, 1, 1] = max(self.P[i, 1, 1], 1.0)
            if v is not None:  # velocity and accel bias too: a runaway state would reject every later fix
                v_ned = quat_to_rot(self.q) @ v
                # horizontally only: depth has the pressure sensor (50 Hz), so z cannot run away unseen, and
                # resetting it on every re-anchor of a drifting vehicle would disturb depth control
                for i in range(2):
                    self.x[i, 1:] = (v_ned[i], 0.0)
                    self.P[i, 1:, :] = 0.0
                    self.P[i, :, 1:] = 0.0
                    self.P[i, 1, 1], self.P[i, 2, 2] = max(self.r_vel, 1.0), 0.1
                v = None
        elif p is not None and self._pos_all_init():  # all six updates in one compiled call, same order
            has_vel = v is not None
            if has_vel:
                rot = self._rot  # scratch: R(q) (quat_to_rot's numbers), then numpy's product
                quat_to_rot_into(self.q, rot)
                v_ned = rot @ v
            else:
                v_ned = _NO_MAG
            may_reject = self._consecutive["navfix"] < 5
            ok = navfix_update(self.x, self.P, p, v_ned, has_vel, self.r_pos, self.r_vel, may_reject)
            self._count("navfix", ok)
            return
        elif p is not None:
            for i in range(3):
                if not self.pos_init[i]:
                    self._anchor(i, p[i])
                else:
                    ok &= self._scalar_update(i, 0, p[i], self.r_pos, "navfix")
        if v is not None:
            v_ned = quat_to_rot(self.q) @ v
            for i in range(3):
                ok &= self._scalar_update(i, 1, v_ned[i], self.r_vel, "navfix")
        self._count("navfix", ok)

    def depth_from_pressure(self, abs_pressure_pa: float) -> float:
        """Depth (m, positive down) = (P - P_atm) / (rho g)."""
        return (abs_pressure_pa - self.p_atm) / (self.rho * G)

    def pressure_pa(self, z_ned_m: float) -> float:
        """Expected absolute pressure (Pa) at depth z (m; 0 above the surface)."""
        return self.p_atm + self.rho * G * max(z_ned_m, 0.0)

    def update_pressure(self, t: float, abs_pressure_pa: float) -> None:
        """Absolute pressure (Pa) -> depth measurement on z; at or above the surface (depth <= surface_band_m)
        a one-sided one, z_port <= depth (module docstring)."""
        try:
            tf, pa = float(t), float(abs_pressure_pa)
        except (TypeError, ValueError):
            tf, pa = math.nan, math.nan  # the checks below name the problem
        if math.isfinite(tf) and 0 < pa <= PRESSURE_MAX_PA:
            t = tf
        else:
            t = _finite(t, "pressure t")
            pa = _finite(abs_pressure_pa, "abs_pressure_pa")
            if not 0 < pa <= PRESSURE_MAX_PA:
                raise ValueError(f"abs_pressure_pa must be in (0, {PRESSURE_MAX_PA:g}] Pa, got {pa}")
        t_imu = self.t_last["imu"]
        if t_imu is None or t - t_imu <= self.timeouts["imu"]:  # _coast's usual case: the IMU is alive
            self._t_coast = None
        else:
            self._coast(t)
        depth = self.depth_from_pressure(pa)
        # under water the equality update; at or above the surface (within the band) the one-sided one
        self._vertical_fix(t, depth, self.r_depth, surface=depth <= self.surface_band)

    def _vertical_fix(self, t: float, z_port: float, r: float, surface: bool = False) -> None:
        """A pressure-derived z at the sensor port (NED m) -> z of the body origin (variance r m^2).

        surface: z_port is at or above the surface, the bound z_port_true <= z_port (module docstring): a
        first reading anchors z loosely (SURFACE_ANCHOR_SIGMA_M); an estimate at or above the bound with a
        fresh nav fix is consistent and kept (counted as accepted); otherwise the ordinary update."""
        t_now = self.t_now
        if t_now is not None and abs(t - t_now) <= MAX_TIME_JUMP_S:  # _tick's usual case, inline
            self._time_jumps = 0
            self.t_last["pressure"] = t
            if t > t_now:
                self.t_now = t
        else:
            self._tick(t, "pressure")
        # the port's NED depth offset (skipped for a port at the origin)
        lv = self.pressure_lever
        has_lever = lv[0] != 0.0 or lv[1] != 0.0 or lv[2] != 0.0  # lv.any(), without numpy's reduction call
        lever_z = float((quat_to_rot(self.q) @ lv)[2]) if has_lever else 0.0
        z = z_port - lever_z
        if not self.pos_init[2]:
            self._anchor(2, z)
            self.P[2, 0, 0] = max(r, SURFACE_ANCHOR_SIGMA_M**2) if surface else r
            return
        if surface:
            t_fix = self.t_last["navfix"]
            fix_fresh = t_fix is not None and self.t_now - t_fix <= self.timeouts["navfix"]
            if fix_fresh and self.x[2, 0] + lever_z <= z_port:
                self._count("pressure", True)
                return
        cons = self._consecutive
        if axis_update(self.x, self.P, 2, 0, float(z), float(r), cons["pressure"] < 5):  # compiled
            cons["pressure"] = 0  # _count's accepted case
        else:
            self._count("pressure", False)

    def update_range_down(self, t: float, range_m: float, sigma_m: float) -> None:
        """A down-looking range to the bottom (DVL altitude, echosounder: MAVLink DISTANCE_SENSOR with
        orientation PITCH_270), m along the body z axis, 1-sigma sigma_m. Its vertical part h = range x the
        body z axis' down component. While the pressure depth is fresh (within its timeout) it learns the
        bottom's depth z_b = z + h (a scalar Kalman filter, z_b a random walk of BOTTOM_WALK_M: a sloping
        bottom is followed); while the pressure is lost and a bottom is known it measures depth,
        z = z_b - h (variance sigma_m^2 + z_b's), so depth stays measured (a flat bottom assumed from then
        on). Not a health source: the failsafes still see the pressure lost."""
        t, rng, sig = _finite(t, "range t"), _finite(range_m, "range_m"), _finite(sigma_m, "range sigma_m")
        if not (0.0 < rng <= RANGE_MAX_M and sig > 0.0):
            raise ValueError(f"range must be in (0, {RANGE_MAX_M:g}] m and its sigma > 0: {rng}, {sig}")
        if not (self.attitude_init and self.pos_init[2]):
            return
        down = float(quat_to_rot(self.q)[2, 2])  # the body z axis' NED down component
        if down < 0.5:  # tilted beyond 60 deg: the beam does not see the bottom below
            return
        h, r = rng * down, sig**2
        t_p = self.t_last["pressure"]
        pressure_fresh = t_p is not None and t - t_p <= self.timeouts["pressure"]
        if pressure_fresh:
            zb, var_b = float(self.x[2, 0]) + h, float(self.P[2, 0, 0]) + r
            if self.bottom is not None:
                t_b, zb0, var0 = self.bottom
                var0 += BOTTOM_WALK_M**2 * max(t - t_b, 0.0)
                k = var0 / (var0 + var_b)
                zb, var_b = zb0 + k * (zb - zb0), (1.0 - k) * var0
            self.bottom = (t, zb, var_b)
            return
        if self.bottom is None:
            return
        _, zb, var_b = self.bottom
        self._coast(t)
        if axis_update(self.x, self.P, 2, 0, zb - h, r + var_b, True):  # compiled, 5-sigma gate
            self.range_used += 1
        else:
            self.range_rejects += 1

    def update_gps(
        self,
        t: float,
        lat_deg: float,
        lon_deg: float,
        alt_m: float | None = None,
        eph_m: float = 2.0,
        vel_ned=None,
    ) -> None:
        """GPS fix (surfaced): latitude/longitude (deg), horizontal accuracy eph (m), optional NED velocity
        (m/s). Horizontal only: depth comes from pressure."""
        t = _finite(t, "gps t")
        lat, lon = _finite(lat_deg, "lat"), _finite(lon_deg, "lon")
        eph = _finite(eph_m, "eph")
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise ValueError(f"lat/lon out of range: {lat}, {lon}")
        vn = None if vel_ned is None else _finite_vec(vel_ned, 3, "vel_ned")
        self._tick(t, "gps")
        n, e, _ = self.origin.to_ned(lat, lon, 0.0 if alt_m is None else float(alt_m))
        r = max(eph, 0.01) ** 2
        ok = True
        for i, val in enumerate((n, e)):
            if not self.pos_init[i]:
                self._anchor(i, val)
            else:
                ok &= self._scalar_update(i, 0, val, r, "gps")
        if vn is not None:
            for i in range(2):
                ok &= self._scalar_update(i, 1, vn[i], 0.1**2, "gps")
        self._count("gps", ok)

    # ------------------------------------------------------------------ output
    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(eta (6): NED m, ZYX rad; nu (6): body m/s, rad/s (gyro minus estimated bias))."""
        eta, nu = np.empty(6), np.empty(6)
        w, qx, qy, qz = (float(v) for v in self.q)  # estimate_out's arithmetic, on the same scalars
        eta[0], eta[1], eta[2] = self.x[0, 0], self.x[1, 0], self.x[2, 0]
        eta[3], eta[4], eta[5] = quat_euler3(w, qx, qy, qz)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_rot9(w, qx, qy, qz)
        v0, v1, v2 = (float(v) for v in self.x[:, 1])
        nu[0] = r00 * v0 + r10 * v1 + r20 * v2
        nu[1] = r01 * v0 + r11 * v1 + r21 * v2
        nu[2] = r02 * v0 + r12 * v1 + r22 * v2
        nu[3], nu[4], nu[5] = self.omega
        return eta, nu

    def position_sigma(self) -> np.ndarray:
        """1-sigma position uncertainty per NED axis (m)."""
        return np.sqrt(self.P[:, 0, 0])
