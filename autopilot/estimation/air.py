"""Navigation estimator in air (multicopter): NavigationEstimator with a barometer and GPS instead of a
depth sensor and a DVL/USBL fix.

- Attitude: NavigationEstimator's Mahony filter (IMU + magnetometer) with the accelerometer's gravity
  reference compensated for the vehicle's own acceleration: a multicopter's accelerometer measures
  f = R^T (a - g e3), mostly thrust, so the filter levels on f - R^T a_gps, a_gps the NED acceleration from
  successive GPS velocities low-passed with `accel_tau_s`. (Uncompensated, 1.5 m/s^2 legs gave 4.4 deg peak
  roll/pitch errors in tests/autopilot/kinds/test_multicopter_core.py's set-up; see
  docs/multicopter-autopilot.md.)
  The translation prediction still integrates the raw f.
- Height: barometric altitude by the ISA troposphere (ICAO Doc 7488), h = T0 / L (1 - (p / p0)^(1 / 5.2559)),
  p0 = 101325 Pa, T0 = 288.15 K, L = 0.0065 K/m; z = -(h - h_home) (NED, m, down; h_home = the origin's
  altitude AMSL). A barometer offset (weather) is learnt at the first samples against the GPS altitude when
  `baro_calibration` is on (off by default: the simulator's atmosphere is the standard one).
- Position/velocity: HIL_GPS fused with the IMU in the per-axis Kalman filters: north, east and down
  position (down from the GPS altitude with its epv, so the barometer dominates) and NED velocity.

- Output predictor (PX4 EKF2's "output complementary filter", EKF2_TAU_VEL / EKF2_TAU_POS): what
  estimate() gives the controller is an IMU-propagated copy of position and velocity that follows the Kalman
  state with time constants `output_tau_vel_s` / `output_tau_pos_s` (0.25 s each, PX4's defaults). Every IMU
  prediction moves it exactly as it moves the filter, so the vehicle's own accelerations pass without lag;
  only the measurement corrections (steps of the filter state at each fix) are spread over ~tau. Why
  (measured through the HIL stack, docs/multicopter.md): the 10 Hz nav-fix / GPS velocity updates step the
  filter's vertical velocity by up to 2 cm/s in one 4 ms sample, a 5 m/s^2 spike in the differenced
  velocity that stsmc's disturbance observer (2 Hz) turns into 0.25 m/s^2 of w8_hat and a -5 % dip of the
  2.45 kg mass estimate. The output snaps to the filter when they differ by more than SNAP_POS_M /
  SNAP_VEL_M_S (1 m, 0.5 m/s: 25x the largest correction step measured in flight, so only initialisation
  and a re-anchored filter snap). output_tau_* = 0: the filter state itself.

Units SI; GPS lat/lon in degrees, altitude m AMSL. Bad values raise ValueError, state unchanged.
"""

from __future__ import annotations

import numpy as np

from autopilot.estimation.navigation import NavigationEstimator, _finite, _finite_vec
from common.frames import quat_to_rot

ISA_P0_PA = 101325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_M = 0.0065
ISA_EXPONENT = 9.80665 * 0.0289644 / (8.3144598 * ISA_LAPSE_K_M)  # g0 M / (R L) = 5.2559


def isa_altitude_m(p_abs_pa: float) -> float:
    """ISA altitude (m AMSL) of a static pressure (Pa, > 0)."""
    return ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (p_abs_pa / ISA_P0_PA) ** (1.0 / ISA_EXPONENT))


def isa_pressure_pa(alt_m: float) -> float:
    """ISA static pressure (Pa) at alt_m (m AMSL, below 11 km)."""
    return ISA_P0_PA * (1.0 - ISA_LAPSE_K_M * min(alt_m, 11000.0) / ISA_T0_K) ** ISA_EXPONENT


class AirNavigationEstimator(NavigationEstimator):
    """NavigationEstimator for a vehicle in air: baro height, GPS position and velocity (see module doc)."""

    SNAP_POS_M = 1.0  # output predictor: further than this from the filter's position -> adopt it (m)
    SNAP_VEL_M_S = 0.5  # ... or from its velocity (m/s)

    def __init__(
        self,
        sigma_baro: float = 0.15,
        sigma_gps_vel: float = 0.1,
        accel_tau_s: float = 0.3,
        output_tau_vel_s: float = 0.25,
        output_tau_pos_s: float = 0.25,
        **kw,
    ) -> None:
        """sigma_baro: barometric height noise (m); sigma_gps_vel: GPS velocity noise (m/s) used when the
        receiver gives none; accel_tau_s: low-pass time constant of the GPS acceleration (s; 0 = no
        compensation); output_tau_vel_s / output_tau_pos_s: output predictor time constants (s, see the
        module doc; 0 = off); other keywords as NavigationEstimator (water_density is ignored)."""
        self.accel_tau_s = float(accel_tau_s)
        self.output_tau_vel_s, self.output_tau_pos_s = float(output_tau_vel_s), float(output_tau_pos_s)
        if not (self.output_tau_vel_s >= 0.0 and self.output_tau_pos_s >= 0.0):
            raise ValueError("output_tau_vel_s and output_tau_pos_s must be >= 0 s")
        super().__init__(**kw)
        self.r_baro = float(sigma_baro) ** 2
        self.r_gps_vel = float(sigma_gps_vel) ** 2
        self.timeouts.setdefault("gps", 2.0)

    def reset(self) -> None:
        super().reset()
        self.a_gps = np.zeros(3)  # NED acceleration from GPS velocities, low-passed (m/s^2)
        self._v_gps: tuple[float, np.ndarray] | None = None
        self.out_pos = np.zeros(3)  # output predictor position (NED m) and velocity (NED m/s)
        self.out_vel = np.zeros(3)
        self._out_init = False

    def update_imu(self, t: float, accel_frd, gyro_frd, mag_frd_gauss=None) -> None:
        """IMU sample (body FRD: m/s^2, rad/s, gauss); the attitude levels on the compensated force."""
        acc = _finite_vec(accel_frd, 3, "accel")
        t_prev, was_init = self.t_last["imu"], self.attitude_init
        x_before = self.x[:, :2].copy()
        if not (self.accel_tau_s > 0 and was_init and np.any(self.a_gps)):
            super().update_imu(t, acc, gyro_frd, mag_frd_gauss)
        else:
            acc_att = acc - quat_to_rot(self.q).T @ self.a_gps
            super().update_imu(t, acc_att, gyro_frd, mag_frd_gauss)
            dt = 0.0 if t_prev is None else float(t) - t_prev
            if 0.0 < dt <= 0.5:  # the kernel predicted with acc_att: add back R (acc - acc_att)
                delta = quat_to_rot(self.q) @ (acc - acc_att)
                self.x[:, 0] += 0.5 * delta * dt * dt
                self.x[:, 1] += delta * dt
        dt = 0.0 if t_prev is None else float(t) - t_prev
        self._output_step(self.x[:, :2] - x_before, dt)

    def _output_step(self, predicted: np.ndarray, dt: float) -> None:
        """Output predictor: move by the filter's IMU prediction (3 x [dp, dv]) of this sample, then pull
        towards the filter state by dt / tau; snap to it when uninitialised or far off."""
        p, v = self.x[:, 0], self.x[:, 1]
        far = np.any(np.abs(self.out_pos - p) > self.SNAP_POS_M) or np.any(
            np.abs(self.out_vel - v) > self.SNAP_VEL_M_S
        )
        if not self._out_init or far or not 0.0 < dt <= 0.5:
            self.out_pos[:], self.out_vel[:] = p, v
            self._out_init = bool(np.all(self.pos_init))
            return
        self.out_pos += predicted[:, 0]
        self.out_vel += predicted[:, 1]
        kp = min(dt / self.output_tau_pos_s, 1.0) if self.output_tau_pos_s > 0 else 1.0
        kv = min(dt / self.output_tau_vel_s, 1.0) if self.output_tau_vel_s > 0 else 1.0
        self.out_pos += kp * (p - self.out_pos)
        self.out_vel += kv * (v - self.out_vel)

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(eta, nu) as NavigationEstimator, position and velocity from the output predictor."""
        eta, nu = super().estimate()
        if self._out_init and self.output_tau_pos_s > 0:
            eta[:3] = self.out_pos
        if self._out_init and self.output_tau_vel_s > 0:
            nu[:3] = quat_to_rot(self.q).T @ self.out_vel
        return eta, nu

    def _gps_accel(self, t: float, v: np.ndarray) -> None:
        prev, self._v_gps = self._v_gps, (t, v.copy())
        if prev is None or self.accel_tau_s <= 0:
            return
        dt = t - prev[0]
        if not 0.0 < dt <= 1.0:
            self.a_gps[:] = 0.0
            return
        self.a_gps += dt / (self.accel_tau_s + dt) * ((v - prev[1]) / dt - self.a_gps)

    def height_from_pressure(self, abs_pressure_pa: float) -> float:
        """NED z (m, down, relative to the home origin) of an absolute pressure (Pa)."""
        return -(isa_altitude_m(abs_pressure_pa) - self.origin.alt_m)

    def pressure_pa(self, z_ned_m: float) -> float:
        """Expected static pressure (Pa) at NED z (m): what SCALED_PRESSURE reports."""
        return isa_pressure_pa(self.origin.alt_m - z_ned_m)

    def update_pressure(self, t: float, abs_pressure_pa: float) -> None:
        """Barometer sample (Pa) -> height measurement on z."""
        t = _finite(t, "pressure t")
        pa = _finite(abs_pressure_pa, "abs_pressure_pa")
        if not 1000.0 <= pa <= 120000.0:
            raise ValueError(f"abs_pressure_pa must be 1000..120000 Pa in air, got {pa}")
        self._vertical_fix(t, self.height_from_pressure(pa), self.r_baro)

    def update_gps(
        self,
        t: float,
        lat_deg: float,
        lon_deg: float,
        alt_m: float | None = None,
        eph_m: float = 2.0,
        vel_ned=None,
        epv_m: float = 5.0,
        sigma_vel: float | None = None,
    ) -> None:
        """GPS fix: lat/lon (deg), altitude (m AMSL, optional), accuracies eph/epv (m), NED velocity (m/s,
        optional) with its 1-sigma (m/s)."""
        t = _finite(t, "gps t")
        lat, lon = _finite(lat_deg, "lat"), _finite(lon_deg, "lon")
        eph, epv = _finite(eph_m, "eph"), _finite(epv_m, "epv")
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise ValueError(f"lat/lon out of range: {lat}, {lon}")
        alt = None if alt_m is None else _finite(alt_m, "gps alt")
        vn = None if vel_ned is None else _finite_vec(vel_ned, 3, "vel_ned")
        self._tick(t, "gps")
        n, e, _ = self.origin.to_ned(lat, lon, 0.0)
        meas = [(0, n, max(eph, 0.01) ** 2), (1, e, max(eph, 0.01) ** 2)]
        if alt is not None:
            meas.append((2, -(alt - self.origin.alt_m), max(epv, 0.05) ** 2))
        ok = True
        for i, val, r in meas:
            if not self.pos_init[i]:
                self._anchor(i, val)
                self.P[i, 0, 0] = r
            else:
                ok &= self._scalar_update(i, 0, val, r, "gps")
        if vn is not None:
            self._gps_accel(t, vn)
            rv = self.r_gps_vel if sigma_vel is None else max(float(sigma_vel), 0.01) ** 2
            for i in range(3):
                ok &= self._scalar_update(i, 1, vn[i], rv, "gps")
        self._count("gps", ok)

    def vertical_speed(self) -> float:
        """Estimated NED down velocity (m/s, the output predictor's)."""
        return float(self.ned_velocity()[2])

    def ned_velocity(self) -> np.ndarray:
        """Estimated NED velocity (m/s, the output predictor's)."""
        return (self.out_vel if self._out_init and self.output_tau_vel_s > 0 else self.x[:, 1]).copy()


def gps_kwargs(eph_cm: int, epv_cm: int, vn_cms: int, ve_cms: int, vd_cms: int) -> dict:
    """Keyword arguments of AirNavigationEstimator.update_gps from HIL_GPS wire fields (65535 = unknown)."""
    kw: dict = {"vel_ned": [vn_cms * 0.01, ve_cms * 0.01, vd_cms * 0.01]}
    if eph_cm != 65535:
        kw["eph_m"] = eph_cm * 0.01
    if epv_cm != 65535:
        kw["epv_m"] = epv_cm * 0.01
    return kw
