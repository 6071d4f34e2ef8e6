"""Seed 003 backstepping: gain conditions (47)-(49), tanh saturation (9), disturbance observer (33)-(34), the
first step of (22), (23), (32) by hand, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control.backstepping import TAU_SAT_SEED003, BacksteppingController, dob_step
from autopilot.control.registry import make_controller
from autopilot.types import Reference
from vehicles.model import load_vehicle


@pytest.fixture(scope="module")
def auv():
    return load_vehicle("auv-6dof")


def test_limits_names_registry(auv):
    c = BacksteppingController(auv)
    np.testing.assert_allclose(c.u_max, TAU_SAT_SEED003)  # the vehicle's tanh curves are seed 003's tau_sat
    assert all(len(p.name) <= 16 for p in c.params())
    assert all(len(k) <= 10 for k in c.telemetry())
    assert isinstance(make_controller("backstepping", auv), BacksteppingController)


def test_defaults_follow_the_design_rules(auv):
    """Kp = M_ii Lambda^2, Kd = max(1, 2 Lambda M_ii), Kz = 1/T, BS_TF = T/5 with T the thrusters' time
    constant (auv-6dof: 0.25 s = seed 003's T), and (49) met with a margin (mu > 3 x C_d / (2 B0), not
    vacuous)."""
    c = BacksteppingController(auv)
    md = np.diag(c.model.m)
    for i, d in enumerate(("X", "Y", "Z", "K", "M", "N")):
        lam = c.get_param(f"BS_LAM_{d}")
        assert c.get_param(f"BS_KP_{d}") == pytest.approx(md[i] * lam**2)
        assert c.get_param(f"BS_KD_{d}") == pytest.approx(max(1.0, 2 * lam * md[i]))
        assert c.get_param(f"BS_KZ_{d}") == pytest.approx(1.0 / 0.25)
        assert c.get_param(f"BS_K0_{d}") == 2.0  # max(2, 1 / (2 T))
    assert c.get_param("BS_T") == 0.25 and c.get_param("BS_TF") == pytest.approx(0.05)
    bound = 0.5 * c.get_param("BS_RHO") ** 2 / (2 * c.get_param("BS_B0"))
    assert 3 * bound < c.mu() < 10 * bound
    assert c.u_cmd_range == 3.0 and c.warnings() == []  # the tanh curves' gain; the actuators fit (9)


def test_thruster_vehicle_gets_its_time_constant_and_a_warning():
    """bluerov2-heavy's T200 thrusters through an allocation: T = their 0.05 s (Kz = 1/T, K0 = 1/(2T)), and
    the mismatch with seed 003's tanh actuators is announced once (warnings() drains)."""
    c = BacksteppingController(load_vehicle("bluerov2-heavy"))
    assert c.get_param("BS_T") == pytest.approx(0.05) and c.get_param("BS_KZ_X") == pytest.approx(20.0)
    assert c.get_param("BS_K0_M") == pytest.approx(10.0)  # K0 = 1 / (2 T)
    w = c.warnings()
    assert len(w) == 1 and "not seed 003's one-DOF tanh actuators" in w[0] and "\n" not in w[0]
    assert c.warnings() == []


def test_gain_conditions_refused(auv):
    c = BacksteppingController(auv)
    with pytest.raises(ValueError, match=r"\(47\)"):
        c.set_param("BS_K0_Y", 1.0)  # lambda_min(K0) must exceed 1
    with pytest.raises(ValueError, match=r"\(48\)"):
        c.set_param("BS_KD_K", 0.5)  # lambda_D,min = 0.1 (roll linear damping): Kd > 0.9
    with pytest.raises(ValueError, match=r"\(49\)"):
        c.set_param("BS_B0", 1e-6)  # C_d / (2 B0) = 0.125 / 2e-6 >> mu
    b0 = 0.5 * sum(x * x for x in TAU_SAT_SEED003)  # the design rule B0 = 1/2 sum u_M^2
    assert c.get_param("BS_K0_Y") == 2.0 and c.get_param("BS_KD_K") == 1.0 and c.get_param("BS_B0") == b0
    assert c.mu() > 0.5 * c.get_param("BS_RHO") ** 2 / (2 * c.get_param("BS_B0"))
    c.set_param("BS_K0_Y", 1.5)


def test_tanh_saturation(auv):
    c = BacksteppingController(auv)
    u = np.array([7.0, 0.0, -9.49, 100.0, 1e-3, -4.75])
    out = c.tau_of_u(u)
    assert out[0] == pytest.approx(7.0 * math.tanh(1.0))  # u = u_M gives 0.7616 u_M
    assert out[1] == 0.0 and out[2] == pytest.approx(-9.49 * math.tanh(1.0))
    assert out[3] == pytest.approx(0.95, rel=1e-9)  # far beyond: the limit u_M
    assert out[4] == pytest.approx(1e-3, rel=1e-6)  # slope 1 at the origin


def test_observer_step_and_fixed_point(auv):
    """At v = 0, q = 0: d_hat = 0 and q_next = h K0 g(eta) (hand: q_dot = -K0 (-g)). Held at a constant v with
    a constant tau(u), q converges to the fixed point where d_hat = C v + D v + g - tau(u): the disturbance
    that explains zero acceleration."""
    c = BacksteppingController(auv)
    mdl, k0 = c.model, c.k0
    eta = np.array([0, 0, 1.0, 0.1, -0.05, 0.3])
    d0, q1 = dob_step(np.zeros(6), eta, np.zeros(6), np.zeros(6), k0, mdl, 0.01)
    np.testing.assert_array_equal(d0, 0.0)
    np.testing.assert_allclose(q1, 0.01 * k0 * mdl.g(eta))
    nu = np.array([0.5, 0.1, -0.05, 0.01, 0.02, -0.03])
    tau_u = np.array([1.0, -2.0, 0.5, 0.01, 0.2, -0.1])
    q = np.zeros(6)
    for _ in range(3000):  # 30 s at h = 0.01, K0 = 2: converged to e^-60
        d_hat, q = dob_step(q, eta, nu, tau_u, k0, mdl, 0.01)
    expect = mdl.c_times(nu) + mdl.d_matrix(nu) @ nu + mdl.g(eta) - tau_u
    np.testing.assert_allclose(d_hat, expect, rtol=1e-9, atol=1e-9)


def test_first_step_by_hand(auv):
    """At rest on the reference (eta = eta_d, v = 0, u = 0, q = 0): eta_t = s = 0, v_r = v_r_dot = 0, so (23)
    alpha2 = g(eta), d_hat = 0, tau(u) = 0 and (22) z = -g. The derivatives are 0 on the first sample and
    sech^2(0) = 1, so (32) u_c = T Kz g; the output is u_M tanh(u_c / u_M). For auv-6dof at eta = 0 only Z
    (and nothing else) has a restoring force: g_Z = -(W - B) = B - W = 7.0 N (306.0 - 299.0), so
    u_c,Z = 0.25 * 4 * 7.0 = 7.0 and tau_Z = 9.49 tanh(7.0 / 9.49)."""
    c = BacksteppingController(auv)
    eta = np.zeros(6)
    tau = c.update(0.0, eta, np.zeros(6), Reference(eta))
    g = c.model.g(eta)
    assert g[2] == pytest.approx(auv.buoyancy_n - auv.weight_n)
    assert g[2] == pytest.approx(7.0, abs=0.05)
    np.testing.assert_allclose(c.z, -g, atol=1e-12)
    np.testing.assert_allclose(c.u_c, 0.25 * 4.0 * g, atol=1e-12)
    np.testing.assert_allclose(tau[2], 9.49 * math.tanh(0.25 * 4.0 * g[2] / 9.49), rtol=1e-12)
    np.testing.assert_allclose(np.delete(tau, 2), 0.0, atol=1e-12)
    # actuator model (7): u moves towards u_c by 1 - e^(-h/T) over the sample
    assert c.u[2] == pytest.approx(c.u_c[2] * (1 - math.exp(-0.01 / 0.25)))


def test_hold_and_bad_input(auv):
    c1, c2 = BacksteppingController(auv), BacksteppingController(auv)
    ref = Reference([1.0, 0, 1.0, 0, 0, 0])
    for c in (c1, c2):
        a = c.update(0.0, np.zeros(6), np.zeros(6), ref)
    np.testing.assert_array_equal(a, c1.update(0.005, np.ones(6), np.zeros(6), ref))
    with pytest.raises(ValueError, match="non-finite"):
        c1.update(0.01, np.zeros(6), np.full(6, np.inf), ref)
    with pytest.raises(ValueError):
        c1.update(0.01, np.zeros(6), np.zeros(5), ref)
    np.testing.assert_array_equal(
        c1.update(0.01, np.zeros(6), np.zeros(6), ref), c2.update(0.01, np.zeros(6), np.zeros(6), ref)
    )
