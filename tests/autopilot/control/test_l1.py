"""Seed 002 L1 adaptive controller: A_m, k_g, Lyapunov P, the piecewise-constant law recovering a constant
disturbance in one sample, the projection operator, the gradient law's bounds, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.control.l1 import L1Controller, proj
from autopilot.control.registry import make_controller
from autopilot.types import Reference
from vehicles.model import load_vehicle


@pytest.fixture(scope="module")
def rov():
    return load_vehicle("ac-rov")


def test_table2_defaults_names(rov):
    c = L1Controller(rov)
    assert c.get_param("L1_K_Z") == 0.4 and c.get_param("L1_K_M") == 0.3
    assert c.get_param("L1_GAM_Z") == 10000.0 and c.get_param("L1_GAM_M") == 1300.0
    assert np.all(c.theta == 0) and np.all(c.sigma == 0)
    assert all(len(p.name) <= 16 for p in c.params())
    assert all(len(k) <= 10 for k in c.telemetry())
    assert isinstance(make_controller("l1", rov), L1Controller)
    with pytest.raises(ValueError, match="L1_LAW"):
        c.set_param("L1_LAW", 0.5)


def test_reference_model_by_hand(rov):
    """M_z = 3 + 1.5 = 4.5 kg, M_th = 0.01608 + 0.101 = 0.11708 kg m^2; w_m = 0.5: k_m1 = M w_m^2, so the
    prefilter k_g = -(C A_m^-1 B_m)^-1 = k_m1 = [1.125, 0.02927]; A_m Hurwitz; P solves A_m' P + P A_m =
    -Q."""
    c = L1Controller(rov)
    np.testing.assert_allclose(c.m_j, [4.5, 0.11708])
    np.testing.assert_allclose(np.diag(c.k_g), [1.125, 0.11708 * 0.25], rtol=1e-12)
    assert np.all(np.linalg.eigvals(c.a_m).real < 0)
    q = c.get_param("L1_Q")
    np.testing.assert_allclose(c.a_m.T @ c.p + c.p @ c.a_m, -q * np.eye(4), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(c.p) > 0)


def test_first_samples_by_hand(rov):
    """At rest at the surface, r_z = 0.8: x_hat = x so sigma_hat = 0; tau = J' (u_m + u_a) = 0 on the first
    sample (u_a starts at 0, u_m = -k_m x = 0). The filter (30) then steps u_a = h k k_g r = 0.02 * 0.4 *
    1.125 * 0.8 = 0.0072 N, which is the next sample's tau_Z when nothing has moved."""
    c = L1Controller(rov)
    ref = Reference([0, 0, 0.8, 0, 0, 0])
    tau0 = c.update(0.0, np.zeros(6), np.zeros(6), ref)
    np.testing.assert_allclose(tau0, 0.0, atol=1e-15)
    assert c.u_a[0] == pytest.approx(0.0072)
    tau1 = c.update(0.02, np.zeros(6), np.zeros(6), ref)
    assert tau1[2] == pytest.approx(0.0072, rel=1e-6)


def test_piecewise_constant_law_recovers_a_constant_disturbance(rov):
    """Plant = the reference model with a constant matched sigma (N, N m), stepped exactly:
    x_n+1 = e^(A_m h) x_n + Phi (B_m (u_a + sigma)). After one sample x_tilde = -Phi B_m sigma, so
    sigma_hat = -B_m^+ Phi^-1 x_tilde = sigma exactly."""
    c = L1Controller(rov)
    sigma = np.array([-0.95, 0.03])
    ref = Reference([0, 0, 0.5, 0, 0.1, 0])
    x = np.array([0.2, 0.05, 0.01, -0.002])

    def call(t, x):
        eta = np.array([0, 0, x[0], 0, x[1], 0])
        th = x[1]
        nu = np.array([0, 0, x[2] / np.cos(th), 0, x[3], 0])  # z_dot = cos(th) w (u = v = 0), th_dot = q
        return c.update(t, eta, nu, ref)

    for n in range(3):
        call(0.02 * n, x)
        u_a = c.u + (c.km1 * x[:2] + c.km2 * x[2:])  # applied u minus u_m = -k_m x
        x = c.e_at @ x + c.phi @ (c.b_m @ (u_a + sigma))
        if n >= 1:
            np.testing.assert_allclose(c.sigma, sigma, rtol=1e-6, atol=1e-9)


def test_projection_operator():
    th = np.array([0.0, 0.99, 1.0, -1.0, 1.0])
    y = np.array([1.0, 1.0, 1.0, -1.0, -1.0])
    out = proj(th, y, bound=1.0, eps=0.1)
    assert out[0] == 1.0  # inside: unchanged
    assert 0.0 < out[1] < 1.0  # in the boundary layer, outward: faded
    assert out[2] == 0.0 and out[3] == 0.0  # at the bound, outward: stopped
    assert out[4] == -1.0  # at the bound, inward: unchanged


def test_gradient_law_stays_in_bounds(rov):
    c = L1Controller(rov)
    c.set_param("L1_LAW", 1.0)
    c.set_param("L1_SGMAX", 0.5)
    ref = Reference([0, 0, 0.8, 0, 0, 0])
    x_z = 0.0
    for n in range(50):  # a plant that does not move: the predictor error grows, the estimates hit the bounds
        c.update(0.02 * n, np.array([0, 0, x_z, 0, 0, 0]), np.zeros(6), ref)
    assert np.all(np.abs(c.sigma) <= 0.5 + 1e-12)
    assert np.all(np.abs(c.theta) <= c.get_param("L1_THMAX") + 1e-12)


def test_more_dofs_and_bad_input(rov):
    auv = load_vehicle("auv-6dof")
    c = L1Controller(auv, dofs=(0, 1, 2, 3, 4, 5))
    tau = c.update(0.0, np.zeros(6), np.zeros(6), Reference(np.zeros(6)))
    assert tau.shape == (6,)
    with pytest.raises(ValueError, match="dofs"):
        L1Controller(rov, dofs=(2, 2))
    c1 = L1Controller(rov)
    ref = Reference([0, 0, 0.8, 0, 0, 0])
    c1.update(0.0, np.zeros(6), np.zeros(6), ref)
    ua = c1.u_a.copy()
    with pytest.raises(ValueError, match="non-finite"):
        c1.update(0.02, np.full(6, np.nan), np.zeros(6), ref)
    np.testing.assert_array_equal(c1.u_a, ua)


def test_projection_bound_is_announced_once():
    """Gradient law (L1_LAW 1) with tiny bounds: the estimates ride them; one warning per estimate and DOF
    (drained), none while they stay there."""
    from vehicles.model import load_vehicle

    c = L1Controller(load_vehicle("ac-rov"))
    c.set_param("L1_LAW", 1.0)
    c.set_param("L1_SGMAX", 1e-3)
    c.set_param("L1_THMAX", 1e-3)
    ref = Reference([0, 0, 0.8, 0, 0, 0])
    eta, nu = np.array([0, 0, 0.5, 0, 0.05, 0]), np.zeros(6)
    for k in range(50):
        c.update(k * c.h, eta, nu, ref)
    w = c.warnings()
    assert w and all("projection bound" in x for x in w) and len(w) == len(set(w)) <= 4
    assert np.all(np.abs(c.sigma) <= 1e-3) and np.all(np.abs(c.theta) <= 1e-3)
    for k in range(50, 60):
        c.update(k * c.h, eta, nu, ref)
    assert c.warnings() == []
