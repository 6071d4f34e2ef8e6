"""The simulator's free-surface model (vehicle_sim.physics.surface, used by vehicle_sim.physics.dynamics)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.vehicle_sim.physics.test_dynamics import simple_vehicle
from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.physics.surface import floating_depth, solve6, submerged_fraction
from vehicles.files import VehicleFileError
from vehicles.model import load_vehicle, parse_vehicle


def test_submerged_fraction_is_linear_in_the_hull_band():
    h = 0.2
    assert submerged_fraction(0.0, h) == 0.5
    assert submerged_fraction(0.05, h) == pytest.approx(0.75)
    assert submerged_fraction(0.1, h) == 1.0 and submerged_fraction(3.0, h) == 1.0
    assert submerged_fraction(-0.1, h) == 0.0 and submerged_fraction(-5.0, h) == 0.0
    assert submerged_fraction(-1.0, 0.0) == 1.0  # no surface model


def test_solve6_matches_numpy():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(6, 6))
    a = a @ a.T + 6 * np.eye(6)
    b = rng.normal(size=6)
    x = np.empty(6)
    solve6(a.copy(), b.copy(), x)
    np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-12)


def test_ac_rov_floats_at_the_surface_instead_of_flying_out():
    """ac-rov (W 29.43 N, B 30.38 N, hull 0.203 m) released at rest 1 m deep, thrusters off. With the surface
    it rises and floats with f = W/B: CO at h (W/B - 1/2) = 0.0952 m. Without it (hull 0) it keeps rising
    (the old behaviour: several metres above the water in a minute)."""
    veh = load_vehicle("ac-rov")
    z_eq = floating_depth(veh.weight_n, veh.buoyancy_n, veh.hull_height_m)
    assert z_eq == pytest.approx(0.0952, abs=1e-4)
    p = Plant(veh, physics_rate_hz=500.0)
    p.reset(eta0=np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
    zs = []
    for _ in range(1200):
        p.advance(0.1)
        zs.append(p.eta()[2])
    zs = np.array(zs)
    assert zs.min() > -veh.hull_height_m / 2  # never fully out of the water
    assert abs(np.mean(zs[-100:]) - z_eq) < 0.003 and np.ptp(zs[-100:]) < 0.01
    free = Plant(veh.copy(hull_height_m=0.0), physics_rate_hz=500.0)
    free.reset(eta0=np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
    free.advance(60.0)
    assert free.eta()[2] < -2.0


def test_heave_acceleration_with_half_the_hull_out():
    """CO on the surface (f = 1/2), at rest, level: Z = W - B/2, M33 = m + Zw'/2 (added mass fades too)."""
    veh = load_vehicle("ac-rov")
    p = Plant(veh)
    p.reset(eta0=np.zeros(6))
    expect = (veh.weight_n - 0.5 * veh.buoyancy_n) / (veh.mass_kg + 0.5 * veh.added_mass[2, 2])
    assert p.nu_dot()[2] == pytest.approx(expect, rel=1e-9)
    p.reset(eta0=np.array([0.0, 0.0, -0.5, 0.0, 0.0, 0.0]))  # all out of the water: free fall
    assert p.nu_dot()[2] == pytest.approx(veh.g, rel=1e-12)


def test_fully_submerged_runs_are_bit_identical():
    """Under water (z >= h/2) the surface model multiplies every term by exactly 1: the same trajectory,
    bit for bit."""
    veh = load_vehicle("auv-6dof")
    runs = []
    for v in (veh, veh.copy(hull_height_m=0.0)):
        p = Plant(v)
        p.reset(eta0=np.array([0.0, 0.0, 2.0, 0.0, 0.05, 0.3]), nu0=np.array([0.3, 0.0, 0.1, 0.0, 0.0, 0.0]))
        p.set_thruster_commands(np.array([0.5, 0.1, 0.2, 0.0, -0.1, 0.05]))
        p.advance(5.0)
        runs.append(np.concatenate([p.x, p.thruster_states(), p.specific_force_body()]))
    assert np.array_equal(runs[0], runs[1])
    assert runs[0][2] > 0.095  # it stayed under water


def test_vehicle_file_surface_table():
    v = parse_vehicle({**simple_vehicle(), "surface": {"hull_height_m": 0.3}})
    assert v.hull_height_m == 0.3
    assert parse_vehicle(simple_vehicle()).hull_height_m == 0.0  # no table: no surface model
    for bad in ({"hull_height_m": -0.1}, {"hull_height_m": float("nan")}, {"hull_m": 0.3}):
        with pytest.raises(VehicleFileError, match=r"\[surface\]"):
            parse_vehicle({**simple_vehicle(), "surface": bad})
    with pytest.raises(ValueError, match="0 < W < B"):
        floating_depth(100.0, 90.0, 0.2)
