"""Navigation estimator: measured eta (6) and nu (6) for the controllers from IMU, pressure, nav fix, GPS.

Frames: IMU vectors in body FRD (accelerometer = specific force, m/s^2: at rest level it reads [0, 0, -g];
gyro rad/s; magnetometer gauss). Position/velocity in NED from the home origin, m and m/s.
eta = [x, y, z, phi, theta, psi] (ZYX), nu = [u, v, w, p, q, r] body.

Attitude: a Mahony explicit complementary filter on the unit quaternion with gyro-bias estimation (Mahony,
Hamel, Pflimlin 2008, IEEE TAC 53(5)): omega_mes = sum_i k_i v_i x v_hat_i,
q_dot = 1/2 q (x) (gyro - b + k_P omega_mes), b_dot = -k_I omega_mes. Chosen over an EKF because a slow
underwater vehicle is nearly non-accelerating (gravity is a clean reference for roll/pitch), the filter has
two gains with a direct meaning (a crossover frequency ~k_P rad/s and a bias time constant ~k_P/k_I s), needs
no matrix inversion (so the whole IMU step, position filter included, is one compiled numba call:
autopilot.estimation.kernels), and converges from any initial attitude. The magnetometer corrects heading
only (its horizontal projection in the estimated earth frame), so the field's inclination and disturbances
never tilt roll/pitch.
An attitude from the nav fix (ODOMETRY quaternion, an AHRS/INS on the real vehicle) is blended in as a further
vector pair when given. The accelerometer correction is gated off while | |f| - g | > 1.5 m/s^2 (manoeuvres,
impacts).

Position/velocity: a linear Kalman filter per NED axis with state [p, v, b_a] (b_a the accelerometer bias in
that axis): prediction at IMU rate with a = R_hat f + [0, 0, g] - b_a; updates from the nav fix (DVL/USBL: NED
position, body velocity rotated to NED by the attitude estimate), from the pressure depth z = (P - P_atm) /
(rho g), and from GPS when surfaced. Axes are independent (diagonal measurement noise), so every update is a
scalar one. Fixes failing a 5-sigma innovation gate are rejected, except after 5 rejections in a row (the
filter is then assumed lost and re-anchored).

The water surface (z = 0): a pressure sensor in air reads the atmosphere, so a reading of depth d <= 0 (or
within ``surface_band_m`` of it, the sensor's noise) says only "the port is at or above d", not "the port is
at d". Such a reading is used as a one-sided (inequality) measurement z_port <= d: when the estimate already
satisfies it and a nav fix is fresh, nothing is updated (a floating or leaping vehicle's nav fixes then
steer z alone and are not rejected against a "depth 0"); when the estimate is deeper than d, the reading is
applied as an ordinary depth update (the active constraint, projected onto its boundary by the Kalman
update). Without a fresh nav fix nothing else bounds z (IMU drift would run it up into the air unseen), and a
vehicle cannot stay above the water unsupported, so the reading is then applied as an ordinary update too. A
first reading in the band anchors z at d with a loose variance (SURFACE_ANCHOR_SIGMA_M), since the vehicle may
be anywhere above. Readings deeper than the band take the ordinary (equality) depth update.

Default noise figures (override in the constructor): nav-fix position 0.1 m, nav-fix velocity 0.02 m/s,
depth 0.02 m, accelerometer white noise 0.05 m/s^2, bias random walk 1e-3 m/s^2/sqrt(s).
"""

from __future__ import annotations

import math
from collections.abc import MutableMapping

import numpy as np

from autopilot.estimation.kernels import (
    K_GPS,
    K_NAVFIX,
    K_PRESSURE,
    MAX_TIME_JUMP_S,
    N_STATE,
    NAVFIX_POS_MAX_M,
    NAVFIX_VEL_MAX,
    PAR_ACC_MAX,
    PAR_DECL,
    PAR_G,
    PAR_GYR_MAX,
    PAR_KI,
    PAR_KMAG,
    PAR_KP,
    PAR_QACC,
    PAR_QBIAS,
    PRESSURE_MAX_PA,
    S_ATT_INIT,
    S_BAND,
    S_BIAS,
    S_CONS,
    S_JUMPS,
    S_K_QUAT,
    S_LEVER,
    S_OMEGA,
    S_P,
    S_P_ATM,
    S_PAR,
    S_POS_INIT,
    S_Q,
    S_R_DEPTH,
    S_R_POS,
    S_R_VEL,
    S_REJ,
    S_REJ_TOTAL,
    S_RHO,
    S_T_COAST,
    S_T_GPS,
    S_T_IMU,
    S_T_NAVFIX,
    S_T_NOW,
    S_T_PRESSURE,
    S_X,
    G,
    all_finite,
    axis_update,
    estimate_state,
    imu_intake,
    imu_pressure_intake,
    imu_pressure_run,
    imu_sample_ok,
    imu_update,
    navfix_inputs_plain,
    navfix_intake,
    navfix_update,
    pressure_intake,
    warm_up,
)
from common.frames import euler_to_quat, quat_to_rot, quat_to_rot_into
from common.geo import DEFAULT_ORIGIN, GeoOrigin

# Full scale of common MEMS IMUs (+-16 g, +-2000 deg/s): a sample beyond it is broken, not motion. Refusing it
# (ValueError, counted by the caller) keeps one absurd but finite sample from flinging the Kalman state away.
IMU_ACCEL_MAX = 16.0 * G  # m/s^2
IMU_GYRO_MAX = math.radians(2000.0)  # rad/s
# G (m/s^2), PRESSURE_MAX_PA (deeper than the deepest ocean) and MAX_TIME_JUMP_S come from the kernels: a
# sample stamped MAX_TIME_JUMP_S (s) from the newest time seen is refused, so one bogus stamp cannot make
# every source look stale forever; this many such samples in a row are a real new time base (a restarted
# simulator).
TIME_RESYNC_SAMPLES = 50
_NO_MAG = np.zeros(3)  # placeholder for the compiled IMU step when no magnetometer sample came
_NO_QUAT = np.zeros(4)  # placeholder for the nav-fix check when the fix has no attitude


_F8 = np.dtype(np.float64)  # numpy's own float64 dtype object (arrays made with dtype=float carry it)


def _vec64(a, n: int) -> bool:
    """a is what the compiled intakes take as it is: a writable, contiguous native float64 ndarray of shape
    (n,). The fast calls test this before calling them, so a foreign input (a list, float32, a read-only,
    strided, byte-swapped or 2-D array) goes to the general path for the cost of this test, not of numba's
    failed type resolution (~100 us); the general path converts it to the same numbers. (Strided views are
    left to it so each intake compiles two signatures, not four: no decoder hands one.) The dtype is compared
    by identity first (a few ns) and then by value: the HIL intake's wire rows (bridge.mavlink.codec.Frames)
    carry a float64 dtype object of their own."""
    return (
        isinstance(a, np.ndarray)
        and (a.dtype is _F8 or a.dtype == _F8)
        and a.shape == (n,)
        and a.flags.writeable
        and a.flags.c_contiguous
    )


def _imu64(accel, gyro, mag) -> bool:
    """The IMU sample's vectors are what the compiled intakes take as they are (_vec64; mag may be None)."""
    return _vec64(accel, 3) and _vec64(gyro, 3) and (mag is None or _vec64(mag, 3))


def _flat(a) -> np.ndarray:
    """a as a fresh flat float64 array, writable and contiguous whatever the caller's layout: the one kind the
    general path's kernels are compiled for, so a foreign input (read-only, strided, byte-swapped) compiles no
    new signature inside a loop; TypeError/ValueError when it cannot be one."""
    return np.array(a, dtype=np.float64).reshape(-1)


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
    """A number kept in the estimator's state array (NavigationEstimator._s, slot ``index``), so a change
    (e.g. the GCS's declination parameter) reaches the next compiled update."""

    def get(self) -> float:
        return float(self._s[index])

    def set_(self, value: float) -> None:
        self._s[index] = float(value)

    return property(get, set_, doc=doc)


def _view(start: int, shape: tuple[int, ...], doc: str) -> property:
    """An array attribute that is a view of the state array's slots start.. (shape): read, it is the live
    state (writes through); assigned, the value is copied in."""
    n = math.prod(shape)

    def get(self) -> np.ndarray:
        return self._s[start : start + n].reshape(shape)

    def set_(self, value) -> None:
        self._s[start : start + n].reshape(shape)[...] = value

    return property(get, set_, doc=doc)


def _stamp(index: int, doc: str) -> property:
    """A time (s) or None kept in the state array's slot ``index`` (None as NaN)."""

    def get(self) -> float | None:
        v = float(self._s[index])
        return None if v != v else v

    def set_(self, value: float | None) -> None:
        self._s[index] = math.nan if value is None else float(value)

    return property(get, set_, doc=doc)


def _count_slot(index: int, doc: str, kind: type = int) -> property:
    """A count (or, kind=bool, a flag) kept in the state array's slot ``index``."""

    def get(self):
        return kind(self._s[index])

    def set_(self, value) -> None:
        self._s[index] = float(value)

    return property(get, set_, doc=doc)


class _Slots(MutableMapping):
    """Named slots of the estimator's state array read and written as a dict (a fixed set of keys): times
    with None as NaN (ints=False) or counts (ints=True). The compiled updates write the same slots."""

    __slots__ = ("_a", "_at", "_ints")

    def __init__(self, a: np.ndarray, at: dict[str, int], ints: bool) -> None:
        self._a, self._at, self._ints = a, at, ints

    def __getitem__(self, key: str):
        v = float(self._a[self._at[key]])
        if self._ints:
            return int(v)
        return None if v != v else v

    def __setitem__(self, key: str, value) -> None:
        self._a[self._at[key]] = math.nan if value is None else float(value)

    def __delitem__(self, key: str) -> None:
        raise TypeError(f"the estimator's {key!r} slot cannot be removed")

    def __iter__(self):
        return iter(self._at)

    def __len__(self) -> int:
        return len(self._at)

    def __repr__(self) -> str:
        return repr(dict(self))


class NavigationEstimator:
    """Fuses IMU, pressure, nav fixes and GPS; estimate() -> (eta, nu). Times t in seconds (any epoch)."""

    # the state lives in one array, self._s (autopilot.estimation.kernels: S_* slots), which the compiled
    # updates change in place; these attributes read and write its slots
    k_p = _packed(S_PAR + PAR_KP, "Mahony proportional gain (rad/s)")
    k_i = _packed(S_PAR + PAR_KI, "Mahony integral (gyro bias) gain (rad/s^2 per rad)")
    k_mag = _packed(S_PAR + PAR_KMAG, "heading gain of the magnetometer (rad/s per rad)")
    declination = _packed(S_PAR + PAR_DECL, "magnetic declination, east of true north (rad)")
    q_acc = _packed(S_PAR + PAR_QACC, "accelerometer white-noise variance density ((m/s^2)^2 s)")
    q_bias = _packed(S_PAR + PAR_QBIAS, "accelerometer bias random-walk variance density ((m/s^2)^2 / s)")
    rho = _packed(S_RHO, "water density (kg/m^3)")
    p_atm = _packed(S_P_ATM, "atmospheric pressure (Pa)")
    surface_band = _packed(S_BAND, "a pressure depth up to this (m) is at or above the surface")
    r_depth = _packed(S_R_DEPTH, "pressure depth variance (m^2)")
    r_pos = _packed(S_R_POS, "nav-fix position variance (m^2)")
    r_vel = _packed(S_R_VEL, "nav-fix velocity variance ((m/s)^2)")
    k_quat = _packed(S_K_QUAT, "blend of a nav fix's attitude, 0..1 (0: ignored)")
    q = _view(S_Q, (4,), "attitude quaternion, scalar-first, body -> NED")
    gyro_bias = _view(S_BIAS, (3,), "estimated gyro bias (rad/s)")
    omega = _view(S_OMEGA, (3,), "last bias-corrected body rate (rad/s)")
    x = _view(S_X, (3, 3), "per NED axis: [p, v, b_a] (m, m/s, m/s^2)")
    P = _view(S_P, (3, 3, 3), "per NED axis: the covariance of x")
    pos_init = _view(S_POS_INIT, (3,), "per NED axis: 1.0 when the filter holds a position, else 0.0")
    pressure_lever = _view(S_LEVER, (3,), "pressure port position (body FRD, m)")
    t_now = _stamp(S_T_NOW, "the newest sample time seen (s), None before the first")
    _t_coast = _stamp(S_T_COAST, "the time the coasting prediction reached (s), None while the IMU is alive")
    _time_jumps = _count_slot(S_JUMPS, "samples in a row refused as time jumps")
    attitude_init = _count_slot(S_ATT_INIT, "the attitude is levelled", bool)
    rejected_total = _count_slot(S_REJ_TOTAL, "fixes refused, all sources")

    # update_imu_pressure stands for update_imu + update_pressure only where a class keeps both (and the
    # depth helpers they use) as defined here; a subclass that changes one gets the two calls instead
    _fused_methods = ("update_imu", "update_pressure", "depth_from_pressure", "_vertical_fix", "_count")
    _fuse_imu_pressure = True

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        cls._fuse_imu_pressure = all(
            getattr(cls, n) is getattr(NavigationEstimator, n) for n in NavigationEstimator._fused_methods
        )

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
        self._s = s = np.zeros(N_STATE)  # the whole state (kernels' S_* slots; the properties above)
        s[S_PAR + PAR_G], s[S_PAR + PAR_ACC_MAX], s[S_PAR + PAR_GYR_MAX] = G, IMU_ACCEL_MAX, IMU_GYRO_MAX
        stamps = {"imu": S_T_IMU, "pressure": S_T_PRESSURE, "navfix": S_T_NAVFIX, "gps": S_T_GPS}
        self.t_last = _Slots(s, stamps, False)  # each source's last sample time (s), None before its first
        kinds = {"navfix": K_NAVFIX, "gps": K_GPS, "pressure": K_PRESSURE}
        self._consecutive = _Slots(s, {k: S_CONS + i for k, i in kinds.items()}, True)  # refused in a row
        self.rejects = _Slots(s, {k: S_REJ + i for k, i in kinds.items()}, True)  # refused in all
        self.surface_band = float(surface_band_m)
        self.rho = float(water_density)
        self.p_atm = float(atmosphere_pa)
        self.origin = origin
        self.k_p, self.k_i, self.k_mag, self.k_quat = float(k_p), float(k_i), float(k_mag), float(k_quat)
        self.declination = float(mag_declination_rad)
        self.r_pos, self.r_vel, self.r_depth = sigma_pos**2, sigma_vel**2, sigma_depth**2
        self.q_acc, self.q_bias = sigma_acc**2, sigma_bias**2
        self.pressure_lever = np.asarray(pressure_lever_body, dtype=float).reshape(3)  # copied into the state
        self.timeouts = {"imu": 0.1, "pressure": 0.5, "navfix": 1.0, "gps": 2.0}
        if timeouts:
            self.timeouts.update(timeouts)
        self.reset()
        warm_up()  # the compiled IMU step is loaded now, not at the first sample (once per process)

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """The state of a new estimator (the gains and constants are kept)."""
        self.q = np.array([1.0, 0.0, 0.0, 0.0])
        self.gyro_bias = np.zeros(3)
        self.omega = np.zeros(3)
        self.attitude_init = False
        self.x = np.zeros((3, 3))
        self.P = np.tile(np.diag([1e4, 1.0, 0.1]), (3, 1, 1))
        self.pos_init = np.zeros(3)
        for k in self.t_last:
            self.t_last[k] = None
        self.t_now = None
        for k in self.rejects:
            self.rejects[k] = self._consecutive[k] = 0
        self.rejected_total = 0
        self._time_jumps = 0
        self._t_coast = None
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
            for k in self.t_last:
                self.t_last[k] = None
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
        # a regular step of a levelled filter, checks and bookkeeping included, in one compiled call on the
        # state array with the caller's float64 vectors read in place (chosen by _vec64 and a float stamp;
        # the kernel refuses a non-finite one); other inputs, the first samples, gaps and refused samples
        # take _update_imu (which converts and names the problem)
        if (
            isinstance(t, float)
            and _imu64(accel_frd, gyro_frd, mag_frd_gauss)
            and imu_intake(self._s, accel_frd, gyro_frd, mag_frd_gauss, t)
        ):
            return
        self._update_imu(t, accel_frd, gyro_frd, mag_frd_gauss)

    def update_imu_pressure(self, t: float, accel_frd, gyro_frd, mag_frd_gauss, abs_pressure_pa) -> bool:
        """An IMU sample and an absolute pressure (Pa) of the same instant t, as update_imu then
        update_pressure, in one compiled call when both are the regular case (a levelled filter, the IMU
        interval in (0, 0.5] s, the depth below the surface band, a depth filter already anchored, a port at
        the origin): True then, with the state of the two calls bit for bit. False: nothing changed (the
        caller makes the two calls, which handle and name the rest)."""
        if not (
            self._fuse_imu_pressure
            and isinstance(t, float)
            and isinstance(abs_pressure_pa, float)
            and _imu64(accel_frd, gyro_frd, mag_frd_gauss)
        ):  # not float64 vectors and floats: the two calls convert them
            return False
        return imu_pressure_intake(
            self._s, accel_frd, gyro_frd, mag_frd_gauss, t, abs_pressure_pa, float(self.timeouts["imu"])
        )

    def update_imu_pressure_run(self, run, k: int, stop: int) -> int:
        """Instants k, k + 1, ... (< stop) of a SensorRun (autopilot.io.samples: arrays of IMU and pressure
        instants) each as update_imu (IMU only) or update_imu_pressure (with pressure), in one compiled call,
        for as long as each is its regular case (autopilot.estimation.kernels.imu_pressure_run). Returns how
        many it took (0: none, nothing changed); the state after them is the one-instant calls' bit for
        bit."""
        if not self._fuse_imu_pressure or k >= stop:
            return 0
        return imu_pressure_run(
            self._s, run.t, run.accel, run.gyro, run.mag, run.flags, run.imu_mask, run.mag_mask,
            run.pressure_mask, run.pressure, run.pressure_scale, k, stop, float(self.timeouts["imu"]),
        )  # fmt: skip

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
        imu_update(self._s, acc, gyr, _NO_MAG if mag is None else mag, mag is not None, dt)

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
        # the regular fix (float64 vectors and a float stamp, chosen by _vec64; a filter holding a position,
        # the IMU alive) in one compiled call on the state array, the velocity rotated to NED by numpy first
        # as the general path does
        if (
            isinstance(t, float)
            and _vec64(pos_ned, 3)
            and _vec64(vel_body, 3)
            and (quat is None or _vec64(quat, 4))
        ):
            rot = self._rot
            quat_to_rot_into(self._s, rot)  # R(q): q is the state's first 4 slots
            v_ned = rot @ vel_body
            if navfix_intake(self._s, pos_ned, vel_body, v_ned, quat, t, float(self.timeouts["imu"])):
                return
        self._update_navfix(t, pos_ned, vel_body, quat)

    def _update_navfix(self, t: float, pos_ned, vel_body, quat) -> None:
        """update_navfix's other cases: conversions, errors, coasting, attitude blends, anchoring, lost."""
        # the usual fix (flat arrays of 3 and 4, copied as fresh contiguous float64 arrays: the one kind the
        # kernels are compiled for, plainly in range) is checked in one compiled call; anything else takes the
        # checks one by one (they name the problem)
        try:
            t = float(t)
            p = None if pos_ned is None else np.array(pos_ned, dtype=np.float64)
            v = None if vel_body is None else np.array(vel_body, dtype=np.float64)
            qq = None if quat is None else np.array(quat, dtype=np.float64)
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
        # the regular sample (float stamp and pressure) in one compiled call on the state array; other
        # inputs are converted below
        if (
            isinstance(t, float)
            and isinstance(abs_pressure_pa, float)
            and pressure_intake(self._s, t, abs_pressure_pa, float(self.timeouts["imu"]))
        ):
            return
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
        estimate_state(self._s, eta, nu)  # compiled: p, euler(q); R(q)' v, omega
        return eta, nu

    def position_sigma(self) -> np.ndarray:
        """1-sigma position uncertainty per NED axis (m)."""
        return np.sqrt(self.P[:, 0, 0])
