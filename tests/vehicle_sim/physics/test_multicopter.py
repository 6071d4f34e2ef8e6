"""The quaternion quadrotor plant (vehicle_sim.physics.multicopter) against closed-form cases (seed 004 eqs.
5-8)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle_sim.physics.multicopter import DrydenWind, MulticopterPlant, paper_wind
from vehicles.files import VehicleFileError
from vehicles.multicopter import load_multicopter, parse_multicopter

QUAD = load_multicopter("quad-x")


def ideal(**changes):
    """quad-x without drag, hub force and motor lag (closed forms become exact)."""
    base = dict(
        drag_area=np.zeros(3), rot_drag_coeff=np.zeros(3), hub_force_coeff=0.0, motor_time_constant_s=0.0
    )
    base.update(changes)
    return QUAD.copy(**base)


def test_quad_x_file_reads_paper_table_2_and_loads():
    assert QUAD.mass_kg == pytest.approx(2.45)
    assert QUAD.total_mass_kg == pytest.approx(9.46)
    assert np.allclose(np.diag(QUAD.inertia), [21.6e-3, 21.6e-3, 43.2e-3])
    assert QUAD.rotor_inertia == pytest.approx(3.357e-5)
    assert QUAD.arm_m == pytest.approx(0.45)
    assert all(math.isclose(np.linalg.norm(r.position[:2]), 0.45) for r in QUAD.rotors)
    assert sum(r.spin for r in QUAD.rotors) == 0


def test_bad_vehicle_file_gives_one_line_error():
    data = {
        "kind": "multicopter",
        "rigid_body": {"mass_kg": 1.0, "inertia_kg_m2": [0.01, 0.01, 0.02]},
        "motor": {"arm_m": 0.2, "thrust_coeff": 1e-5, "drag_coeff": 1e-7, "omega_max_rad_s": 1000.0},
        "rotors": [{"position_m": [0.1, 0.1, 0], "spin": 2}] * 4,
    }
    with pytest.raises(VehicleFileError, match="spin"):
        parse_multicopter(data)
    with pytest.raises(VehicleFileError, match="unknown vehicle"):
        load_multicopter("no-such-quad")


def test_hover_thrust_equals_weight_and_the_vehicle_stays_put():
    p = MulticopterPlant(ideal())
    p.reset(eta0=[0, 0, -10, 0, 0, 0], hover=True)
    assert np.sum(p.thruster_forces()) == pytest.approx(9.46 * 9.81, rel=1e-9)
    assert np.allclose(p.nu_dot(), 0.0, atol=1e-9)
    assert np.allclose(p.specific_force_body(), [0.0, 0.0, -9.81], atol=1e-9)
    p.advance(2.0)
    assert np.allclose(p.eta(), [0, 0, -10, 0, 0, 0], atol=1e-6)


def test_free_fall_without_drag():
    p = MulticopterPlant(ideal())
    p.reset(eta0=[0, 0, -100, 0, 0, 0])
    p.advance(1.5)
    assert p.eta()[2] == pytest.approx(-100 + 0.5 * 9.81 * 1.5**2, abs=1e-6)
    assert p.velocity_ned()[2] == pytest.approx(9.81 * 1.5, abs=1e-6)
    assert np.allclose(p.specific_force_body(), 0.0, atol=1e-9)  # the accelerometer reads 0 in free fall


def test_yaw_from_rotor_drag_torque():
    """CCW rotors (spin -1) faster than CW ones: N = -sum spin_i kQ w_i^2 > 0, r_dot = N / Iz."""
    p = MulticopterPlant(ideal())
    p.reset(eta0=[0, 0, -10, 0, 0, 0])
    c = np.array([0.7 if r.spin < 0 else 0.6 for r in QUAD.rotors])
    p.set_thruster_commands(c)
    p.advance(0.001)  # rotor speeds jump to the set-point (no lag)
    w = p.rotor_speeds()
    n = -sum(r.spin * QUAD.drag_coeff * wi**2 for r, wi in zip(QUAD.rotors, w))
    assert n > 0
    iz = QUAD.inertia_at(p.mass_kg)[2, 2]
    assert p.nu_dot()[5] == pytest.approx(n / iz, rel=1e-3)
    assert p.tau_thrusters()[3:5] == pytest.approx([0.0, 0.0], abs=1e-12)


def test_gyroscopic_moment_couples_roll_rate_into_pitch():
    """With a net rotor momentum h = JR sum spin_i w_i along body z and a roll rate p: q_dot = p h / Iy."""
    p = MulticopterPlant(ideal())
    c = np.array([0.8 if r.spin > 0 else 0.5 for r in QUAD.rotors])
    p.reset(eta0=[0, 0, -10, 0, 0, 0], nu0=[0, 0, 0, 1.0, 0, 0])
    p.set_thruster_commands(c)
    p.advance(0.001)
    p.set_state(np.concatenate([p.x[:10], [1.0, 0.0, 0.0]]))
    w = p.rotor_speeds()
    hz = QUAD.rotor_inertia * sum(r.spin * wi for r, wi in zip(QUAD.rotors, w))
    iy = QUAD.inertia_at(p.mass_kg)[1, 1]
    assert hz != 0
    assert p.nu_dot()[4] == pytest.approx(1.0 * hz / iy, rel=1e-6)
    q0 = MulticopterPlant(ideal(rotor_inertia=0.0))
    q0.reset(eta0=[0, 0, -10, 0, 0, 0], nu0=[0, 0, 0, 1.0, 0, 0])
    q0.set_thruster_commands(c)
    assert q0.nu_dot()[4] == pytest.approx(0.0, abs=1e-12)


def test_motor_first_order_lag():
    p = MulticopterPlant(QUAD)
    p.reset(eta0=[0, 0, -10, 0, 0, 0])
    p.set_thruster_commands([0.5] * 4)
    p.advance(QUAD.motor_time_constant_s)
    assert p.rotor_speeds() == pytest.approx([0.5 * QUAD.omega_max * (1 - math.exp(-1))] * 4, rel=2e-3)


def test_aerodynamic_drag_and_hub_force_from_air_relative_velocity():
    """Hovering in a 5 m/s north wind: u_dot = (1/2 rho C_u 25 + k_h sum(w) 5) / m (air pushes north)."""
    p = MulticopterPlant(QUAD.copy(motor_time_constant_s=0.0), wind=lambda t: np.array([5.0, 0, 0, 0, 0, 0]))
    p.reset(eta0=[0, 0, -10, 0, 0, 0], hover=True)
    m = p.mass_kg
    expect = (
        0.5 * QUAD.rho_kg_m3 * QUAD.drag_area[0] * 25 + QUAD.hub_force_coeff * p.rotor_speeds().sum() * 5
    ) / m
    assert p.nu_dot()[0] == pytest.approx(expect, rel=1e-9)
    assert p.wind_now()[0] == 5.0


def test_ground_stops_a_fall_and_friction_stops_sliding():
    p = MulticopterPlant(QUAD)
    p.reset(eta0=[0, 0, -1.0, 0, 0, 0])
    p.advance(3.0)
    assert 0.0 <= p.eta()[2] < 0.01 and p.on_ground()
    assert abs(p.velocity_ned()[2]) < 1e-3
    p.set_state(np.concatenate([p.x[:7], [2.0, 0, 0, 0, 0, 0]]))  # sliding at 2 m/s
    p.advance(2.0)
    assert abs(p.velocity_ned()[0]) < 0.05
    assert p.eta()[0] < 2.0 * 2.0  # decelerated, not coasting


def test_payload_release_changes_mass_and_inertia_and_refuses_when_empty():
    p = MulticopterPlant(QUAD)
    p.reset(eta0=[0, 0, -5, 0, 0, 0], hover=True)
    masses = [p.mass_kg]
    for _ in range(3):
        p.release_payload()
        masses.append(p.mass_kg)
    assert masses == pytest.approx([9.46, 7.96, 4.50, 2.45])
    assert p.inertia[0, 0] == pytest.approx(21.6e-3)
    x_before = p.x
    with pytest.raises(ValueError, match="no payload"):
        p.release_payload()
    assert p.mass_kg == pytest.approx(2.45) and np.array_equal(p.x, x_before)
    q = MulticopterPlant(QUAD)
    with pytest.raises(ValueError, match="not attached"):
        q.release_payload("m9")
    assert q.release_payload("m2").mass_kg == pytest.approx(3.46)


def test_bad_commands_are_refused_and_change_nothing():
    p = MulticopterPlant(QUAD)
    p.set_thruster_commands([0.3] * 4)
    for bad in ([np.nan] * 4, [0.1] * 3, [np.inf, 0, 0, 0]):
        with pytest.raises(ValueError):
            p.set_thruster_commands(bad)
    assert p.thruster_commands() == pytest.approx([0.3] * 4)
    with pytest.raises(ValueError):
        p.advance(-1.0)
    p.set_thruster_commands([-1.0] * 4)  # motors do not reverse
    p.advance(0.2)
    assert np.all(p.rotor_speeds() == 0.0)


def test_paper_wind_gusts_and_dryden_is_seeded():
    w7, w16 = paper_wind(7.0), paper_wind(16.0)
    assert w7[2] == pytest.approx(-10.0 + 15 * math.exp(-81 / 8), abs=1e-9)  # updraft at t = 7 s (NED -z)
    assert w16[2] > 14.0  # downdraft at t = 16 s
    kw = dict(sigma=[1.0, 1.0, 0.5], length_scale=[5.0, 5.0, 5.0], airspeed=5.0)  # 1 s correlation time
    a, b, c = DrydenWind(seed=3, **kw), DrydenWind(seed=3, **kw), DrydenWind(seed=4, **kw)
    ts = np.arange(0, 60, 0.01)
    sa = np.array([a(t)[:3] for t in ts])
    sb = np.array([b(t)[:3] for t in ts])
    sc = np.array([c(t)[:3] for t in ts])
    assert np.array_equal(sa, sb) and not np.allclose(sa, sc)
    assert 0.3 < np.std(sa[:, 2]) < 1.0  # sigma_w = 0.5 m/s (one realisation, loose)
    with pytest.raises(ValueError):
        DrydenWind(sigma=[-1, 0, 0])
