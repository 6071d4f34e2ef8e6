"""Seed 002 ANSF (Fossen): regressor (18), control (15), adaptation (21)-(22) on hand cases, Table 1 defaults
and their Routh warning, more DOFs, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.control.ansf import ANSFController, restoring_regressor
from autopilot.control.registry import make_controller
from autopilot.types import Reference
from vehicles.model import load_vehicle


@pytest.fixture(scope="module")
def rov():
    return load_vehicle("ac-rov")


def test_table1_defaults_names(rov):
    c = ANSFController(rov)
    np.testing.assert_allclose(c.theta, [[1.0, 0.2, -0.7], [0.117, 0.01, 0.055]])
    assert c.get_param("ANSF_KP_Z") == 0.42 and c.get_param("ANSF_KI_M") == 0.055
    assert all(len(p.name) <= 16 for p in c.params())
    assert all(len(k) <= 10 for k in c.telemetry())
    assert isinstance(make_controller("ansf", rov), ANSFController)


def test_routh_warning_for_table1(rov):
    """K_D K_P > K_I fails for Table 1: z 0.05 * 0.42 = 0.021 < 0.055, theta 0.05 * 0.2 = 0.01 < 0.055."""
    c = ANSFController(rov)
    w = c.warnings()
    assert len(w) == 2 and "Z" in w[0] and "Routh" in w[0]
    assert c.telemetry()["an_routh"] == 0.0
    assert c.warnings() == []
    c.set_param("ANSF_KD_Z", 0.5)
    c.set_param("ANSF_KD_M", 0.5)
    assert c.telemetry()["an_routh"] == 1.0


def test_regressor_at_zero_and_pitched():
    np.testing.assert_allclose(restoring_regressor(np.zeros(6)), [0, 0, -1, 0, 0, 0], atol=1e-15)
    r = restoring_regressor(np.array([0, 0, 0, 0, np.pi / 6, 0]))
    assert r[2] == pytest.approx(-np.cos(np.pi / 6)) and r[4] == pytest.approx(0.5)


def test_control_and_adaptation_by_hand(rov):
    """z = 0.1 m below a 0 m reference, at rest, level: e_z = 0.1, a^n_z = -K_P e = -0.042 (integral 0 on
    the first sample), a^b_z = -0.042 (J = I), Phi_z = [-0.042, 0, -1], theta_z = [1, 0.2, -0.7]:
    tau_Z = -0.042 + 0 + 0.7 = 0.658 N. y_A = c0 e = 0.01; theta_dot = -Gamma Phi' y_A = -0.2 * 0.01 * Phi:
    after h = 0.02 s, M_z = 1 + 0.2*0.01*0.042*0.02 = 1 + 1.68e-6, G = -0.7 + 0.2*0.01*0.02 = -0.7 + 4e-5."""
    c = ANSFController(rov)
    tau = c.update(0.0, np.array([0, 0, 0.1, 0, 0, 0]), np.zeros(6), Reference(np.zeros(6)))
    assert tau[2] == pytest.approx(0.658)
    np.testing.assert_allclose(np.delete(tau, 2), 0.0, atol=1e-15)
    assert c.theta[0, 0] == pytest.approx(1.0 + 1.68e-6, rel=1e-12)
    assert c.theta[0, 1] == pytest.approx(0.2)
    assert c.theta[0, 2] == pytest.approx(-0.7 + 4e-5, rel=1e-12)
    np.testing.assert_allclose(c.theta[1], [0.117, 0.01, 0.055])  # pitch untouched: no pitch error
    assert c.integral[0] == pytest.approx(0.1 * 0.02)


def test_more_dofs_and_bad_input(rov):
    auv = load_vehicle("auv-6dof")
    c = ANSFController(auv, dofs=(0, 1, 2, 3, 4, 5))
    assert c.theta.shape == (6, 3)
    assert c.update(0.0, np.zeros(6), np.zeros(6), Reference(np.ones(6) * 0.1)).shape == (6,)
    c1 = ANSFController(rov)
    ref = Reference([0, 0, 0.5, 0, 0, 0])
    c1.update(0.0, np.zeros(6), np.zeros(6), ref)
    th = c1.theta.copy()
    with pytest.raises(ValueError, match="non-finite"):
        c1.update(0.02, np.zeros(6), np.full(6, np.nan), ref)
    np.testing.assert_array_equal(c1.theta, th)


def test_guard_is_announced_once():
    """ANSF_PMAX guard: an estimate driven into it is held there, with one warning (drained)."""
    from vehicles.model import load_vehicle

    c = ANSFController(load_vehicle("ac-rov"))
    c.set_param("ANSF_PMAX", 1.5)
    ref = Reference([0, 0, 0.8, 0, 0, 0])
    eta, nu = np.array([0, 0, -2.0, 0, 0.3, 0]), np.array([0, 0, -1.0, 0, 0.5, 0])
    for k in range(400):
        c.update(k * c.h, eta, nu, ref)
    w = [x for x in c.warnings() if "guard" in x]  # (Table 1's Routh warnings come too)
    assert w == ["ansf: M_Z estimate held at guard ANSF_PMAX=1.5"]
    assert np.all(np.abs(c.theta) <= 1.5)
    c.update(400 * c.h, eta, nu, ref)
    assert not [x for x in c.warnings() if "guard" in x]
