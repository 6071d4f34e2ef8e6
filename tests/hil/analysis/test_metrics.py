"""hil.analysis.metrics on synthetic runs whose metrics are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.analysis.metrics import compute_metrics, pose_errors, time_to_stay_inside, velocity_errors

DT = 0.02


def run(t, eta, ref, nu=None, ref_dot=None, forces=None):
    n = len(t)
    return {
        "t": t,
        "eta": eta,
        "eta_ref": ref,
        "nu": np.zeros((n, 6)) if nu is None else nu,
        "eta_ref_dot": np.zeros((n, 6)) if ref_dot is None else ref_dot,
        "forces": np.zeros((n, 2)) if forces is None else forces,
        "scale": np.ones(n),
    }


def test_constant_error_gives_rmse_max_and_itae():
    t = np.arange(0, 10 + DT / 2, DT)
    eta = np.zeros((len(t), 6))
    eta[:, 1] = 0.2  # 0.2 m east error all along
    m = compute_metrics(run(t, eta, np.zeros_like(eta)))
    y = m["dof"]["y"]
    assert y["rmse"] == pytest.approx(0.2)
    assert y["max_abs"] == pytest.approx(0.2)
    assert y["itae"] == pytest.approx(0.2 * 10**2 / 2, rel=1e-6)  # integral of t * 0.2 over [0, 10]
    assert m["dof"]["x"]["rmse"] == 0.0
    assert y["settling_time_s"] is None and y["settled"] is False  # never inside a 5 cm band


def test_attitude_errors_are_wrapped():
    eta = np.zeros((3, 6))
    ref = np.zeros((3, 6))
    eta[:, 5], ref[:, 5] = math.pi - 0.01, -math.pi + 0.01
    assert pose_errors(eta, ref)[:, 5] == pytest.approx([-0.02] * 3)


def test_first_order_step_settling_time_and_no_overshoot():
    tau, step, band = 2.0, 1.0, 0.05
    t = np.arange(0, 30, DT)
    ref = np.zeros((len(t), 6))
    ref[t >= 5.0, 2] = step
    eta = np.zeros_like(ref)
    after = t >= 5.0
    eta[after, 2] = step * (1 - np.exp(-(t[after] - 5.0) / tau))
    m = compute_metrics(run(t, eta, ref), settle_band=band)
    z = m["dof"]["z"]
    assert z["settling_time_s"] == pytest.approx(tau * math.log(step / band), abs=2 * DT)
    assert z["overshoot_pct"] == pytest.approx(0.0, abs=1e-9)
    assert m["set_point_jumps"] == [pytest.approx(5.0, abs=DT)]
    assert m["dof"]["x"]["settling_time_s"] is None  # x had no step


def test_underdamped_step_overshoot_matches_second_order_formula():
    zeta, wn = 0.3, 1.0
    t = np.arange(0, 60, DT)
    wd = wn * math.sqrt(1 - zeta**2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    ref = np.zeros((len(t) + 1, 6))
    ref[1:, 0] = 1.0
    eta = np.zeros_like(ref)
    eta[1:, 0] = y
    tt = np.concatenate([[-DT], t])
    m = compute_metrics(run(tt, eta, ref))
    expected = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    assert m["dof"]["x"]["overshoot_pct"] == pytest.approx(expected, rel=0.01)


def test_recovery_time_after_an_event():
    t = np.arange(0, 20, DT)
    eta = np.zeros((len(t), 6))
    hit = t >= 8.0
    eta[hit, 2] = 0.3 * np.exp(-(t[hit] - 8.0) / 1.0)  # kicked 0.3 m at t = 8, decays with 1 s
    m = compute_metrics(run(t, eta, np.zeros_like(eta)), events=[(8.0, "kick")], settle_band=0.03)
    rec = m["dof"]["z"]["events"][0]
    assert rec["event"] == "kick"
    assert rec["recovery_time_s"] == pytest.approx(math.log(0.3 / 0.03), abs=2 * DT)
    assert rec["peak_error_after"] == pytest.approx(0.3)


def test_time_to_stay_inside_none_when_still_outside_at_the_end():
    t = np.arange(0, 5, DT)
    assert time_to_stay_inside(t, np.ones_like(t), 0.1, 0.0, 10.0) is None
    assert time_to_stay_inside(t, np.zeros_like(t), 0.1, 0.0, 10.0) == 0.0


def test_velocity_error_zero_when_body_velocity_matches_reference_rate():
    from common.frames import jacobian

    eta = np.array([[1.0, 2.0, 3.0, 0.1, -0.2, 0.7]] * 4)
    nu = np.array([[0.3, -0.1, 0.05, 0.01, 0.02, -0.03]] * 4)
    ref_dot = np.array([jacobian(e) @ v for e, v in zip(eta, nu)])
    assert np.allclose(velocity_errors(eta, nu, ref_dot), 0.0, atol=1e-12)
    assert not np.allclose(velocity_errors(eta, nu, np.zeros_like(ref_dot)), 0.0)


def test_thrust_impulse_and_peak():
    t = np.arange(0, 10 + DT / 2, DT)
    f = np.zeros((len(t), 2))
    f[:, 0] = 3.0
    f[:, 1] = -2.0
    eta = np.zeros((len(t), 6))
    th = compute_metrics(run(t, eta, eta, forces=f))["thrust"]
    assert th["per_thruster"][0]["impulse_n_s"] == pytest.approx(30.0)
    assert th["per_thruster"][1]["peak_abs_n"] == pytest.approx(2.0)
    assert th["total_impulse_n_s"] == pytest.approx(50.0)


def test_nan_reference_samples_are_ignored():
    t = np.arange(0, 4, DT)
    eta = np.zeros((len(t), 6))
    ref = np.zeros_like(eta)
    ref[:10] = np.nan  # disarmed: no reference
    eta[:10, 0] = 100.0
    m = compute_metrics(run(t, eta, ref))
    assert m["dof"]["x"]["max_abs"] == 0.0
