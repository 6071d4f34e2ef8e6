"""AirNavigationEstimator's output predictor (autopilot.estimation.air): the controller's position and
velocity follow the IMU without lag, while the Kalman filter's correction steps at each fix are spread over
output_tau_* (issue 6: the 10 Hz velocity-fix steps spiked stsmc's differenced-velocity observer)."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.estimation.air import AirNavigationEstimator, isa_pressure_pa
from common.geo import DEFAULT_ORIGIN

G = 9.80665
H = 0.004  # 250 Hz IMU


def _fly(est: AirNavigationEstimator, seconds: float, t0: float, accel_up=lambda t: 0.0, vd_bias=0.0):
    """Level hover: IMU at 250 Hz (specific force -(g + a_up) on body z), baro at 50 Hz, GPS at 10 Hz with
    a down-velocity bias vd_bias (m/s). Truth climbs with a_up(t). Returns (t, output vz, filter vz, truth
    vz) per IMU sample."""
    rows = []
    vz = z = 0.0
    n = round(seconds / H)
    for k in range(n):
        t = t0 + k * H
        a = accel_up(t)
        est.update_imu(t, [0.0, 0.0, -(G + a)], [0.0, 0.0, 0.0], [0.2, 0.0, 0.4])
        vz -= a * H
        z += vz * H
        if k % 5 == 0:
            est.update_pressure(t, isa_pressure_pa(DEFAULT_ORIGIN.alt_m - z))
        if k % 25 == 0:
            lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(0.0, 0.0, 0.0)
            est.update_gps(t, lat, lon, DEFAULT_ORIGIN.alt_m - z, 0.3, [0.0, 0.0, vz + vd_bias], 0.5)
        rows.append((t, est.vertical_speed(), float(est.x[2, 1]), vz))
    return np.array(rows)


def test_output_predictor_spreads_fix_steps_and_passes_imu_motion():
    est = AirNavigationEstimator()
    _fly(est, 2.0, 0.0)
    # a 5 cm/s bias on the GPS down velocity: the filter's vz steps at every fix, the output glides
    r = _fly(est, 3.0, 2.0, vd_bias=0.05)
    step_filter = float(np.max(np.abs(np.diff(r[:, 2]))))
    step_out = float(np.max(np.abs(np.diff(r[:, 1]))))
    assert step_filter > 4 * step_out, (step_filter, step_out)
    assert abs(r[-1, 1] - r[-1, 2]) < 0.01  # it follows the filter (tau 0.25 s)
    # IMU-driven motion passes at once: a 3 m/s^2 climb for 0.2 s moves both by the same 0.6 m/s
    est2 = AirNavigationEstimator()
    _fly(est2, 2.0, 0.0)
    r2 = _fly(est2, 0.2, 2.0, accel_up=lambda t: 3.0)
    assert r2[-1, 1] - r2[0, 1] == pytest.approx(r2[-1, 3] - r2[0, 3], abs=0.02)


def test_output_predictor_off_is_the_filter_state_and_bad_taus_are_refused():
    est = AirNavigationEstimator(output_tau_vel_s=0.0, output_tau_pos_s=0.0)
    _fly(est, 1.0, 0.0)
    r = _fly(est, 1.0, 1.0, vd_bias=0.05)
    assert np.allclose(r[:, 1], r[:, 2])
    with pytest.raises(ValueError, match="output_tau"):
        AirNavigationEstimator(output_tau_vel_s=-1.0)
