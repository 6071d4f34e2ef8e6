"""common.frames: rotations, Jacobian, quaternions, and g(eta) against the simulator's dynamics,
quat_to_rot_into."""

from __future__ import annotations

import numpy as np
import pytest

from common.frames import (
    cross3,
    euler_to_quat,
    jacobian,
    jacobian_inv,
    quat_to_euler,
    quat_to_rot,
    restoring_forces,
    rot_nb,
    wrap_angle,
)
from tests.bits import same_bits


def test_rotation_and_jacobian_consistency():
    rng = np.random.default_rng(2)
    for _ in range(20):
        att = rng.uniform([-1, -1.2, -3], [1, 1.2, 3])
        q = euler_to_quat(*att)
        np.testing.assert_allclose(quat_to_rot(q), rot_nb(*att), atol=1e-12)
        np.testing.assert_allclose(quat_to_euler(q), att, atol=1e-9)
        eta = np.concatenate((rng.normal(size=3), att))
        np.testing.assert_allclose(jacobian(eta) @ jacobian_inv(eta), np.eye(6), atol=1e-9)
        a, b = rng.normal(size=3), rng.normal(size=3)
        np.testing.assert_allclose(cross3(a, b), np.cross(a, b), atol=1e-12)
    assert wrap_angle(3 * np.pi) == pytest.approx(-np.pi)
    np.testing.assert_allclose(wrap_angle(np.array([0.1, 2 * np.pi + 0.1])), [0.1, 0.1])


def test_restoring_forces_match_the_plant():
    """At rest with thrusters off, the plant's nu_dot must be -M^-1 g(eta) with our g(eta)."""
    from vehicle_sim.physics.dynamics import Plant
    from vehicles.model import load_vehicle

    veh = load_vehicle("bluerov2-heavy")
    plant = Plant(veh)
    eta = np.array([0.0, 0.0, 2.0, 0.3, -0.2, 1.0])
    plant.reset(eta)
    g = restoring_forces(eta, veh.weight_n, veh.buoyancy_n, veh.r_g, veh.r_b)
    np.testing.assert_allclose(plant.nu_dot(), -np.linalg.solve(veh.mass_matrix, g), atol=1e-9)


def test_quat_to_rot_into_is_quat_to_rot():
    from common.frames import quat_to_rot, quat_to_rot_into

    rng = np.random.default_rng(2)
    r = np.empty((3, 3))
    for _ in range(2000):
        q = rng.normal(size=4)
        quat_to_rot_into(q, r)
        assert same_bits(r, quat_to_rot(q))
