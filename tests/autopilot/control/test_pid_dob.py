"""pid_dob: the baseline PID with seed 003's disturbance observer (33)-(34), hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.control.pid import PIDController
from autopilot.control.registry import make_controller
from autopilot.types import Reference
from vehicles.model import load_vehicle


@pytest.fixture
def auv():
    return load_vehicle("auv-6dof")


def test_observer_gain_condition_refused(auv):
    ctl = make_controller("pid_dob", auv)
    with pytest.raises(ValueError, match=r"\(47\)"):
        ctl.set_param("PDOB_K0", 1.0)
    assert ctl.get_param("PDOB_K0") == 2.0


def test_first_observer_step_by_hand(auv):
    """At rest on the reference with nu = [0.5, 0, 0, 0, 0, 0]: the first sample has no observer step
    (d_hat = 0, tau = tau_PID + C(v) v_r); the second, h = 0.01 s later, has q = 0 before the step, so
    d_hat = q + K0 M v = 2 * M[:, 0] * 0.5 (hand: X = 2 * (30.48 + 0.93) * 0.5 = 31.41 N) and
    tau = sat(tau_PID + C(v) v_r - d_hat) per DOF (X clipped at -7.00 N, the actuator limit)."""
    ctl = make_controller("pid_dob", auv)
    pid = PIDController(auv, h=0.01)
    eta = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    nu = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    ref = Reference(eta, np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0]))
    tau0 = ctl.update(0.0, eta, nu, ref)
    assert np.all(ctl.d_hat == 0.0)
    expect0 = np.clip(pid.update(0.0, eta, nu, ref) + ctl.model.c_times(nu, nu), -ctl.u_max, ctl.u_max)
    assert tau0 == pytest.approx(expect0)
    tau1 = ctl.update(0.01, eta, nu, ref)
    m = np.asarray(auv.mass_matrix, dtype=float)
    assert ctl.d_hat == pytest.approx(2.0 * m[:, 0] * 0.5)
    assert ctl.d_hat[0] == pytest.approx(31.41, abs=0.01)
    assert tau1[0] == pytest.approx(-7.00)  # 2.0 * 31.41 * 0.5 far beyond the 7 N of X: saturated
    tele = ctl.telemetry()
    assert tele["pd_dx"] == pytest.approx(ctl.d_hat[0]) and len(max(tele, key=len)) <= 10


def test_observer_learns_a_constant_disturbance(auv):
    """Closed loop (vehicle_sim Plant, true state, the vehicle file's 0.25 s actuators) holding a point with
    a constant body disturbance d: d_hat converges to d (within 5 % of its largest entry) and the position
    error stays below 5 cm after 20 s."""
    from autopilot.allocation.thrusters import ThrustAllocator
    from vehicle_sim.physics.dynamics import Plant

    plant = Plant(auv)
    eta0 = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    plant.reset(eta0)
    d = np.array([1.0, -1.5, 0.8, 0.02, 0.3, -0.2])
    plant.set_environment(tau_dist_body=d)
    ctl = make_controller("pid_dob", auv)
    alloc = ThrustAllocator(auv)
    ref = Reference(eta0)
    err = 0.0
    for k in range(3000):  # 30 s at h = 0.01 s
        tau = ctl.update(k * 0.01, plant.eta(), plant.nu(), ref)
        f, scale = alloc.allocate_with_scale(tau)
        ctl.notify_saturation(scale)
        plant.set_thruster_commands(alloc.commands(f))
        plant.advance(0.01)
        if k * 0.01 > 20.0:
            err = max(err, float(np.linalg.norm(plant.eta()[:3] - eta0[:3])))
    np.testing.assert_allclose(ctl.d_hat, d, atol=0.05 * np.abs(d).max())
    assert err < 0.05
