"""Seed 000 adaptive speed-gradient controller: stability conditions (67)-(69), hand-computed steps of
(22)-(46), (57), (72), the fallback identity of READINGS.md, projection, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control.dtac import CASE_KV, CASE_MLO, DTACController
from autopilot.control.registry import make_controller
from autopilot.control.regressors import dtac_regressors
from autopilot.types import Reference
from common.frames import jacobian, jacobian_inv
from vehicles.model import load_vehicle


@pytest.fixture(scope="module")
def uuv():
    return load_vehicle("seed-uuv")


def test_case_study_defaults_and_names(uuv):
    c = DTACController(uuv)
    assert c.h == 0.2
    np.testing.assert_array_equal(c.kp, 5.0)
    np.testing.assert_array_equal(c.kv, CASE_KV)
    np.testing.assert_array_equal(c.m_lo, CASE_MLO)
    assert np.all(c.u == 0.0)
    assert all(len(p.name) <= 16 for p in c.params())
    assert all(len(k) <= 10 for k in c.telemetry())
    assert isinstance(make_controller("dtac", uuv), DTACController)


def test_stability_conditions_refused(uuv):
    c = DTACController(uuv)
    with pytest.raises(ValueError, match=r"\(67\)"):
        c.set_param("DT_KP_X", 10.0)  # 2/h = 10 is not > 10
    with pytest.raises(ValueError, match=r"\(69\)"):
        c.set_param("DT_KV_Z", 600.0)  # 2/h M_lo = 600 is not > 600
    with pytest.raises(ValueError, match=r"\(67\)"):
        c.set_param("DT_H", 0.5)  # 2/h = 4 < Kp = 5
    with pytest.raises(ValueError, match=r"\(69\)"):
        c.set_param("DT_MLO_K", 2.0)  # 2/h M_lo = 20 < Kv = 25
    assert c.get_param("DT_KP_X") == 5.0 and c.get_param("DT_H") == 0.2 and c.get_param("DT_MLO_K") == 5.0
    c.set_param("DT_KP_X", 9.9)
    c.set_param("DT_H", 0.1)
    assert c.h == 0.1
    with pytest.raises(ValueError, match="DT_BREAD"):
        c.set_param("DT_BREAD", 0.5)


def test_on_reference_at_rest_gives_zero(uuv):
    c = DTACController(uuv)
    eta = np.array([1.0, 2.0, 3.0, 0.0, 0.0, 0.5])
    np.testing.assert_allclose(c.update(0.0, eta, np.zeros(6), Reference(eta)), 0.0, atol=1e-12)


def test_case_gains_first_step_is_the_fallback(uuv):
    """eta = nu = 0, eta_r = [0.1, 0 ...] at rest, h = 0.2, Kp = 5, Kv_X = 300, M_lo_X = 60:
    e = -0.1, w = Kp e = -0.5, s = 0 (nu = 0 so e_n+1 = e_n), p_hat = 0, r = 0.
    tau1 = -Kv w = 150 N. b = 2h (1 - h Kv/M_lo) w = 0; c = h^2 w^2 = 0.04 * 0.25 = 0.01 (the (I - h Kp) e
    terms vanish); b'b - 4ac = -0.0016 < 0 -> (72): tau2 = -M_lo b / (2a) = 0. tau = [150, 0, ...]; a_n = 0: U
    stays 0."""
    c = DTACController(uuv)
    tau = c.update(0.0, np.zeros(6), np.zeros(6), Reference([0.1, 0, 0, 0, 0, 0]))
    np.testing.assert_allclose(tau, [150.0, 0, 0, 0, 0, 0], atol=1e-9)
    assert c.fallback and c.disc == pytest.approx(-0.0016)
    assert np.all(c.u == 0.0)


def test_real_root_step_by_hand(uuv):
    """Same state at h = 0.1 (h K*_v = 0.5 in X): b_X = 2h (0.5 w) = -0.05, a = 0.01,
    c = h^2 w^2 + 2 ((1 - h Kp) e)(h w) = 0.0025 + 2 (-0.05)(-0.05) = 0.0075; b'b - 4ac = 0.0025 - 0.0003 =
    0.0022. sigma = sqrt(0.0022 / 6) / (2a) = 0.957427; 1'b < 0 so the smaller root takes sigma < 0:
    x = -b/(2a) - sigma 1 = [2.5 - 0.957427, -0.957427, ...], tau2 = M_lo x; tau1 = -Kv w = 150 (X).
    Adaptive law: at phi = theta = 0, g1 = [0, 0, 1, 0, 0, 0] and g2 = [0, 0, 0, 0, 0, 1], and nu = 0 kills
    every other phi_i, so only column 3 of U_14 and column 6 of U_15 move, both by 2 h Gamma a_n,
    a_n = M_lo^-1 [(I - h K*_v) w + h M_lo^-1 tau2]."""
    c = DTACController(uuv)
    c.set_param("DT_H", 0.1)
    tau = c.update(0.0, np.zeros(6), np.zeros(6), Reference([0.1, 0, 0, 0, 0, 0]))
    assert not c.fallback and c.disc == pytest.approx(0.0022)
    sig = math.sqrt(0.0022 / 6) / 0.02
    assert sig == pytest.approx(0.957427, rel=1e-5)
    x = np.array([2.5 - sig, -sig, -sig, -sig, -sig, -sig])
    mlo = np.array(CASE_MLO)
    np.testing.assert_allclose(c.tau2, mlo * x, rtol=1e-9)
    np.testing.assert_allclose(tau, mlo * x + [150.0, 0, 0, 0, 0, 0], rtol=1e-9)
    # x solves (41): a x'x + b'x + c = 0
    b = np.array([-0.05, 0, 0, 0, 0, 0])
    assert 0.01 * x @ x + b @ x + 0.0075 == pytest.approx(0.0, abs=1e-12)
    w = np.array([-0.5, 0, 0, 0, 0, 0])
    kvs = np.array(CASE_KV) / mlo
    an = ((1 - 0.1 * kvs) * w + 0.1 * x) / mlo
    expect = np.zeros((15, 6, 6))
    expect[13, :, 2] = 2 * 0.1 * an
    expect[14, :, 5] = 2 * 0.1 * an
    np.testing.assert_allclose(c.u, expect, atol=1e-12)


def test_fallback_identity_of_the_readings(uuv):
    """With h Kp = I, h K*_v = I and the corrected b the fallback is taken on every step and
    tau = -(1/h) M_lo (w + s) - p_hat, whatever the U_i (READINGS.md); the gradient (57) vanishes."""
    c = DTACController(uuv)
    c.u[:] = np.random.default_rng(1).normal(0, 3.0, c.u.shape)  # some non-zero adaptive state
    u0 = c.u.copy()
    ref = Reference([1.0, -0.5, 2.0, 0.0, 0.05, 0.3], [0.2, 0.1, 0.0, 0, 0, 0.01], [0.01, 0, 0, 0, 0, 0])
    eta0, nu0 = np.array([0.9, -0.4, 2.1, 0.02, 0.0, 0.25]), np.array([0.1, 0.0, 0.05, 0.01, 0.0, 0.0])
    tau0 = c.update(0.0, eta0, nu0, ref)
    eta1, nu1 = np.array([0.93, -0.41, 2.08, 0.01, 0.01, 0.27]), np.array([0.15, 0.02, 0.01, 0.0, 0.02, 0.01])
    tau1 = c.update(0.2, eta1, nu1, ref)
    assert c.fallback and c.n_fallback == 2
    np.testing.assert_allclose(c.u, u0, atol=1e-12)
    h, kp, mlo = 0.2, 5.0, np.array(CASE_MLO)
    e = eta1 - ref.eta_r
    ji = jacobian_inv(eta1)
    w = nu1 - ji @ ref.eta_r_dot + ji @ (kp * e)
    eta_p = eta1 + h * jacobian(eta1) @ nu1
    er1 = ref.eta_r + h * ref.eta_r_dot + 0.5 * h * h * ref.eta_r_ddot
    erd1 = ref.eta_r_dot + h * ref.eta_r_ddot
    ji1 = jacobian_inv(eta_p)
    s = ji @ ref.eta_r_dot - ji1 @ erd1 - ji @ (kp * e) + ji1 @ (kp * (eta_p - er1))
    p_hat = mlo * (nu1 - nu0) / h - tau0
    np.testing.assert_allclose(tau1, -mlo * (w + s) / h - p_hat, rtol=1e-9, atol=1e-9)


def test_printed_reading_of_b_differs(uuv):
    """DT_BREAD = 1 uses b = 2h (I - hK*v) w + 2h M^-1 (p - r): with U_14 = I, r = g1 = [0, 0, 1, 0, 0, 0]
    at rest on the reference, w = 0, p_hat = 0, so b_Z = -2h/60 (printed) against -2h^2/60 (corrected)."""
    eta = np.zeros(6)
    out = {}
    for bread in (0.0, 1.0):
        c = DTACController(uuv)
        c.set_param("DT_BREAD", bread)
        c.set_param("DT_GAMMA", 0.0)
        c.u[13] = np.eye(6)
        out[bread] = (c.update(0.0, eta, np.zeros(6), Reference(eta)), c)
    h, a = 0.2, 0.04
    # corrected: c = h^2 q^2 = 0.04 / 3600, b = 2h^2 q, q = -1/60: b'b - 4ac = 0 -> real double root,
    # x = -b / (2a) = -q -> tau2_Z = -M_lo q = +1 cancels tau1_Z = -r_Z = -1: with p_hat = 0 the controller
    # trusts the measured acceleration over its model r, tau_Z = 0.
    tau_c, cc = out[0.0]
    assert cc.disc == pytest.approx(0.0, abs=1e-15)
    assert cc.tau2[2] == pytest.approx(1.0, rel=1e-6)
    assert tau_c[2] == pytest.approx(0.0, abs=1e-6)
    # printed: b_Z = 2h q, b'b - 4ac = 4h^2 q^2 (1 - h^2) > 0: the real root -> different tau
    tau_p, cp = out[1.0]
    q = -1.0 / 60.0
    assert cp.disc == pytest.approx(4 * h * h * q * q * (1 - h * h))
    assert not np.allclose(tau_p, tau_c)
    assert cp.tau2[2] != pytest.approx(cc.tau2[2], abs=1e-3)
    del a


def test_projection_holds_and_warns_once(uuv):
    c = DTACController(uuv)
    c.set_param("DT_H", 0.1)
    c.set_param("DT_GAMMA", 1e5)
    c.set_param("DT_UMAX", 1.0)
    ref = Reference([0.1, 0, 0, 0, 0, 0])
    c.update(0.0, np.zeros(6), np.zeros(6), ref)
    assert c.u_norms().max() <= 1.0 + 1e-12
    w1 = c.warnings()
    assert len(w1) == 2 and "U_14" in w1[0] and "U_15" in w1[1] and "DT_UMAX" in w1[0]
    assert c.warnings() == []  # drained
    c.update(0.1, np.zeros(6), np.zeros(6), ref)
    assert c.warnings() == []  # still at the bound: not announced again
    assert c.telemetry()["dt_proj"] >= 2
    c.set_param("DT_LEAK", 0.5)
    c.set_param("DT_GAMMA", 0.0)
    c.update(0.2, np.zeros(6), np.zeros(6), ref)
    assert c.u_norms().max() == pytest.approx(0.5)


def test_regressors_hand_case():
    eta = np.array([0, 0, 0, math.pi / 2, 0.0, 0])  # rolled 90 deg: g1 = [0, 1, 0]
    nu = np.array([1.0, -2.0, 0, 0, 0, 0.5])
    phi = dtac_regressors(eta, nu)
    np.testing.assert_allclose(phi[1], -2.0 * nu)  # nu_2 nu
    np.testing.assert_allclose(phi[6], nu)
    np.testing.assert_allclose(phi[8], 2.0 * nu)  # |nu_2| nu
    np.testing.assert_allclose(phi[13], [0, 1, 0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(phi[14], [0, 0, 0, 0, 1, 0], atol=1e-12)


def test_hold_and_bad_input(uuv):
    c1, c2 = DTACController(uuv), DTACController(uuv)
    ref = Reference([0.2, 0, 0.3, 0, 0, 0])
    for c in (c1, c2):
        a = c.update(0.0, np.zeros(6), np.zeros(6), ref)
    np.testing.assert_array_equal(a, c1.update(0.1, np.ones(6), np.zeros(6), ref))  # held until t + h
    with pytest.raises(ValueError, match="non-finite"):
        c1.update(0.2, np.full(6, np.nan), np.zeros(6), ref)
    with pytest.raises(ValueError, match="6 elements"):
        c1.update(0.2, np.zeros(4), np.zeros(6), ref)
    np.testing.assert_array_equal(
        c1.update(0.2, np.zeros(6), np.zeros(6), ref), c2.update(0.2, np.zeros(6), np.zeros(6), ref)
    )


def test_discriminant_identity_behind_the_recipe(uuv):
    """The derivation of RECIPE_HK (autopilot/control/dtac.py): (b'b - 4ac) / (4 h^2) = |(I - h K*_v) w|^2 +
    |(I - h Kp) e|^2 - |e_n+1|^2 with e_n+1 the prediction (19), on a random state and U_i, at h = 0.1 and
    0.2 (case-study gains)."""
    rng = np.random.default_rng(7)
    for h in (0.1, 0.2):
        c = DTACController(uuv, h=h)
        c.set_param("DT_GAMMA", 0.0)
        c.u[:] = rng.normal(0, 2.0, c.u.shape)
        ref = Reference(rng.normal(0, 0.3, 6), rng.normal(0, 0.1, 6), rng.normal(0, 0.02, 6))
        eta, nu = rng.normal(0, 0.3, 6), rng.normal(0, 0.1, 6)
        c.update(0.0, eta, nu, ref)
        kp, kvs = c.kp, c.kv / c.m_lo
        e = eta - ref.eta_r
        ji = jacobian_inv(eta)
        w = nu - ji @ ref.eta_r_dot + ji @ (kp * e)
        e1 = eta + h * jacobian(eta) @ nu - (ref.eta_r + h * ref.eta_r_dot + 0.5 * h * h * ref.eta_r_ddot)
        wv, ep = (1 - h * kvs) * w, (1 - h * kp) * e
        expect = 4 * h * h * (wv @ wv + ep @ ep - e1 @ e1)
        assert c.disc == pytest.approx(expect, rel=1e-9, abs=1e-12)


def test_recipe_on_other_vehicles_takes_the_real_branch():
    """Other vehicles: M_lo = diag(M_RB) (section 6 step 1), h Kp = h K*_v = I/2; a step off the reference at
    rest takes the real roots (46) and moves U_14 (the g1 column), where the case-study point would not."""
    v = load_vehicle("bluerov2-heavy")
    c = DTACController(v)
    np.testing.assert_allclose(c.m_lo, np.diag(v.m_rb))
    np.testing.assert_allclose(c.h * c.kp, 0.5)
    np.testing.assert_allclose(c.h * c.kv / c.m_lo, 0.5)
    c.update(0.0, np.zeros(6), np.zeros(6), Reference([0.1, 0, 0, 0, 0, 0]))
    assert not c.fallback and c.disc > 0.0 and np.abs(c.u[13]).max() > 0.0


def test_recipe_models_the_thrusters_lag_and_the_case_study_does_not():
    """DT_TACT of the recipe is the vehicle file's thruster lag (seed-uuv's ideal thrusters keep the paper's
    tau_n-1); the modelled applied thrust is the mean of that first-order lag over the interval, checked
    against a fine Euler integration of T x' = u - x."""
    v = load_vehicle("bluerov2-heavy")
    c = DTACController(v)
    lag = c._values["DT_TACT"]
    assert lag == pytest.approx(v.thrusters[0].time_constant_s) and lag > 0.0
    assert DTACController(load_vehicle("seed-uuv"))._values["DT_TACT"] == 0.0
    c.tau_act = np.zeros(6)
    c.tau = np.array([10.0, 0, 0, 0, 0, 0])
    dt, n = 0.2, 200_000
    x, acc = 0.0, 0.0
    for _ in range(n):
        acc += x * (dt / n)
        x += (10.0 - x) * (dt / n) / lag
    mean = c._applied_mean(dt)
    assert mean[0] == pytest.approx(acc / dt, rel=1e-4)
    assert c.tau_act[0] == pytest.approx(x, rel=1e-4)
