"""Acceptance tests of the 6-DOF plant (vehicle_sim.physics.dynamics). Linearised models are in each
docstring. The truth vector, the kept truth and the duration check."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.frames import euler_to_quat, quat_to_rot, unit_quat_to_euler
from vehicle_sim.physics.dynamics import Plant
from vehicles.model import load_vehicle, parse_vehicle
from vehicles.thrust_curves import T200Curve


def simple_vehicle(**over) -> dict:
    """A diagonal test body with one surge thruster on the x axis (linear curve, 20 N max)."""
    d = {
        "name": "test-box",
        "rigid_body": {
            "mass_kg": 10.0,
            "inertia_kg_m2": [0.2, 0.3, 0.4],
            "r_g_m": [0.0, 0.0, 0.0],
            "r_b_m": [0.0, 0.0, 0.0],
            "volume_m3": 0.01,
        },
        "environment": {"rho_kg_m3": 1000.0, "g_m_s2": 10.0},  # W = B = 100 N
        "hydrodynamics": {
            "added_mass": [2.0, 3.0, 4.0, 0.05, 0.06, 0.07],
            "damping_linear": [5.0, 6.0, 7.0, 0.5, 0.6, 0.7],
            "damping_quadratic": [40.0, 50.0, 60.0, 1.0, 1.1, 1.2],
        },
        "thrusters": [
            {
                "name": "surge",
                "position_m": [-0.3, 0.0, 0.0],
                "direction": [1.0, 0.0, 0.0],
                "curve": {"type": "linear", "k_n_per_v": 1.0, "v_max_v": 20.0},
                "time_constant_s": 0.1,
            }
        ],
    }
    for k, v in over.items():
        sec, key = k.split("__")
        d[sec][key] = v
    return d


def neutral(name: str = "bluerov2-heavy"):
    """A bundled vehicle made exactly neutrally buoyant (B = W)."""
    v = load_vehicle(name)
    return v.copy(volume_m3=v.weight_n / (v.rho_kg_m3 * v.g))


def test_terminal_surge_velocity_matches_damping_solution():
    """Steady surge under constant thrust X: D_l u + D_q u|u| = X,
    so u = (-Dl + sqrt(Dl^2 + 4 Dq X)) / (2 Dq)."""
    veh = parse_vehicle(simple_vehicle())
    p = Plant(veh)
    p.set_thruster_commands([0.6])  # X = 0.6 * 20 = 12 N
    p.advance(30.0)
    x_force = 12.0
    dl, dq = 5.0, 40.0
    u_exp = (-dl + math.sqrt(dl * dl + 4 * dq * x_force)) / (2 * dq)
    assert p.nu()[0] == pytest.approx(u_exp, rel=0.01)
    assert np.allclose(p.nu()[1:], 0.0, atol=1e-9)
    assert p.thruster_forces()[0] == pytest.approx(x_force, rel=1e-6)


def test_terminal_heave_velocity_bluerov2_vertical_thrusters():
    """BlueROV2 Heavy, four vertical T200 at c: Z = 4 F_T200(c) + (W - B); Zw w + Zww w^2 = Z (w > 0 down)."""
    veh = load_vehicle("bluerov2-heavy")
    p = Plant(veh)
    c = np.array([0, 0, 0, 0, 0.3, 0.3, 0.3, 0.3])
    p.set_thruster_commands(c)
    p.advance(20.0)
    z_force = 4 * float(T200Curve().force(0.3)) + veh.weight_n - veh.buoyancy_n
    dl, dq = 33.0, 190.0
    w_exp = (-dl + math.sqrt(dl * dl + 4 * dq * z_force)) / (2 * dq)
    assert p.nu()[2] == pytest.approx(w_exp, rel=0.01)
    assert abs(p.eta()[3]) < 1e-6 and abs(p.eta()[4]) < 1e-6


def test_neutral_vehicle_at_rest_stays_put():
    """B = W, CB above CG, zero inputs: the equilibrium is exact; drift < 1 mm in 60 s."""
    p = Plant(neutral())
    p.reset(eta0=[1.0, 2.0, 3.0, 0.0, 0.0, 0.7])
    p.advance(60.0)
    assert np.linalg.norm(p.x[:3] - [1.0, 2.0, 3.0]) < 1e-3
    assert p.t == pytest.approx(60.0)


def test_roll_righting_period_matches_linearised_model():
    """Roll released at 20 deg. Linearised: (Ix + Kp') phi_dd + Kp phi_d + W BG phi = 0, BG = |z_g - z_b|,
    so the damped period is 2 pi / (wn sqrt(1 - zeta^2)), wn = sqrt(W BG / (Ix + Kp')),
    zeta = Kp / (2 sqrt((Ix + Kp') W BG)). Roll damping of the BlueROV2 file is reduced (Kp = 0.1, Kpp = 0) so
    the motion oscillates; the 20 deg amplitude lengthens the period by ~phi0^2/16 = 0.8%."""
    v = neutral()
    dl = v.damping_linear.copy()
    dq = v.damping_quadratic.copy()
    dl[3, 3], dq[3, 3] = 0.1, 0.0
    v = v.copy(damping_linear=dl, damping_quadratic=dq)
    p = Plant(v)
    p.reset(eta0=[0, 0, 0, math.radians(20.0), 0, 0])
    ts, phis = [], []
    for _ in range(4000):  # 16 s in IMU periods
        p.advance(0.004)
        ts.append(p.t)
        phis.append(p.eta()[3])
    phis = np.array(phis)
    ts = np.array(ts)
    idx = np.where(np.sign(phis[:-1]) != np.sign(phis[1:]))[0]
    # linear interpolation of the crossings
    tc = ts[idx] - phis[idx] * (ts[idx + 1] - ts[idx]) / (phis[idx + 1] - phis[idx])
    period = 2 * float(np.mean(np.diff(tc)))
    j = v.inertia[0, 0] + v.added_mass[3, 3]
    k = v.weight_n * abs(v.r_g[2] - v.r_b[2])
    wn = math.sqrt(k / j)
    zeta = 0.1 / (2 * math.sqrt(j * k))
    t_lin = 2 * math.pi / (wn * math.sqrt(1 - zeta**2))
    assert len(tc) >= 4
    assert period == pytest.approx(t_lin, rel=0.05)
    assert abs(phis[-1]) < math.radians(20.0) * 0.7  # it decays (rights itself)


def test_kinetic_energy_conserved_without_damping_and_forces():
    """D = 0, tau = 0, W = B with r_g = r_b (no restoring), coupled M_A (auv-6dof) and an off-centre CG:
    T = 1/2 nu' M nu is invariant (C_RB and C_A skew); RK4 at 1 kHz keeps it to 1e-6 over 100 s."""
    v = load_vehicle("auv-6dof")
    r = np.array([0.01, -0.02, 0.03])
    v = v.copy(
        r_g=r, r_b=r.copy(), volume_m3=v.weight_n / (v.rho_kg_m3 * v.g),
        damping_linear=np.zeros((6, 6)), damping_quadratic=np.zeros((6, 6)),
        hull_height_m=0.0,  # no free surface: the body starts at z = 0 and must stay fully submerged
    )  # fmt: skip
    p = Plant(v)
    p.reset(nu0=[0.5, -0.2, 0.1, 0.3, -0.2, 0.25])
    e0 = p.kinetic_energy()
    p.advance(100.0)
    assert abs(p.kinetic_energy() - e0) / e0 < 1e-6
    assert np.linalg.norm(p.quaternion()) == pytest.approx(1.0, abs=1e-12)
    assert not np.allclose(p.nu(), [0.5, -0.2, 0.1, 0.3, -0.2, 0.25], atol=1e-3)  # it did tumble


def test_passive_vehicle_drifts_with_current():
    """A neutral passive body in a constant NED current: nu_r -> 0, so the NED velocity -> v_c."""
    p = Plant(neutral())
    p.reset(eta0=[0, 0, 5.0, 0, 0, math.radians(60.0)])
    vc = np.array([0.3, -0.2, 0.0])
    p.set_environment(current_ned=vc)
    p.advance(60.0)
    v_ned = p.rotation() @ p.nu()[:3]
    assert np.allclose(v_ned, vc, atol=0.003)
    x0 = p.x[:2]
    p.advance(10.0)
    assert np.allclose((p.x[:2] - x0) / 10.0, vc[:2], rtol=0.01)


def test_at_rest_accelerometer_reads_minus_g_and_tilt():
    v = neutral()
    p = Plant(v)
    assert np.allclose(p.specific_force_body(), [0, 0, -v.g], atol=1e-9)
    p.reset(eta0=[0, 0, 0, 0, math.radians(30), 0])
    f = p.specific_force_body()
    # pitch up 30 deg: gravity has a -x body component; f = -R^T g
    assert f[0] == pytest.approx(v.g * math.sin(math.radians(30)), abs=1e-3)
    assert f[2] == pytest.approx(-v.g * math.cos(math.radians(30)), abs=1e-3)


def test_nu_dot_matches_finite_difference():
    p = Plant(load_vehicle("seed-uuv"))
    p.reset(eta0=[0, 0, 2, 0.1, -0.05, 0.3], nu0=[0.3, 0.1, -0.05, 0.05, 0.02, -0.1])
    p.set_thruster_commands(np.linspace(-0.5, 0.5, 8))
    p.advance(0.5)
    a = p.nu_dot()
    nu0 = p.nu()
    p.advance(0.001)
    fd = (p.nu() - nu0) / 0.001
    assert np.allclose(a, fd, rtol=0.02, atol=1e-3)


def test_thruster_lag_and_rate_limit():
    """First-order lag: s(T) = 1 - e^-1 of a step; rate limit bounds |ds/dt|."""
    p = Plant(parse_vehicle(simple_vehicle()))
    p.set_thruster_commands([1.0])
    p.advance(0.1)
    assert p.thruster_states()[0] == pytest.approx(1 - math.exp(-1), rel=1e-4)
    d = simple_vehicle()
    d["thrusters"][0]["rate_limit_per_s"] = 2.0
    p = Plant(parse_vehicle(d))
    p.set_thruster_commands([1.0])
    p.advance(0.1)
    assert p.thruster_states()[0] == pytest.approx(0.2, rel=1e-6)


def test_bad_inputs_raise_and_do_not_corrupt_state():
    p = Plant(parse_vehicle(simple_vehicle()))
    p.set_thruster_commands([0.5])
    x0 = p.x
    for bad in ([float("nan")], [float("inf")], [0.1, 0.2], "x"):
        with pytest.raises(ValueError):
            p.set_thruster_commands(bad)
    with pytest.raises(ValueError):
        p.advance(-1.0)
    with pytest.raises(ValueError):
        p.advance(float("nan"))
    with pytest.raises(ValueError):
        p.set_environment(current_ned=[0, float("nan"), 0])
    assert np.array_equal(p.x, x0)
    assert p.thruster_commands()[0] == 0.5
    p.set_thruster_commands([7.0])
    assert p.thruster_commands()[0] == 1.0  # clipped


def test_set_vehicle_keeps_state():
    p = Plant(neutral())
    p.reset(nu0=[0.2, 0, 0, 0, 0, 0])
    p.advance(1.0)
    x = p.x
    heavier = p.vehicle.copy(mass_kg=p.vehicle.mass_kg + 1.0)
    p.set_vehicle(heavier)
    assert np.array_equal(p.x, x) and p.t == pytest.approx(1.0)
    p.advance(2.0)
    assert p.nu()[2] > 0  # now sinks


def test_quaternion_euler_roundtrip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        e = rng.uniform([-3, -1.5, -3], [3, 1.5, 3])
        q = euler_to_quat(*e)
        assert np.allclose(unit_quat_to_euler(q), e, atol=1e-9)
        r = quat_to_rot(q)
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-12)


def test_bench_reports_figures(capsys):
    """The benchmark runs and prints us/step and the real-time factor (figures only, no timing assert)."""
    from vehicle_sim.physics.bench import bench_physics, main

    r = bench_physics("bluerov2-heavy", sim_seconds=0.2, repeats=2)
    assert r["n_thrusters"] == 8 and r["us_per_step"] > 0 and r["real_time_factor"] > 0
    main(["ac-rov", "0.1"])
    out = capsys.readouterr().out
    assert "us/step" in out and "real-time factor" in out


def test_plant_truth_vector_is_state_and_specific_force_bit_for_bit(rov):
    from vehicle_sim.physics.dynamics import Plant

    plant = Plant(rov)
    plant.reset(np.array([0.0, 0.0, 1.0, 0.1, -0.1, 0.5]), np.array([0.2, 0.0, 0.1, 0.01, 0.0, 0.05]))
    plant.set_thruster_commands(np.linspace(-0.5, 0.5, plant.n_thrusters))
    for _ in range(40):
        v = plant.truth_vector()
        np.testing.assert_array_equal(v[:13], plant.x)
        np.testing.assert_array_equal(v[13:], plant.specific_force_body())
        plant.advance(0.004)


def test_plant_kept_truth_equals_a_fresh_one_after_every_input_change(rov):
    """keep_truth: advance() writes the next truth (and the thruster forces at the new state); every writer
    of state, commands, environment or vehicle drops it (a stale one would differ from the truth or forces
    computed afresh), and it is handed out as a copy."""
    from vehicle_sim.physics.dynamics import Plant
    from vehicle_sim.physics.events import PayloadChange, Trigger

    kept, fresh = Plant(rov), Plant(rov)
    kept.keep_truth = True
    payload = PayloadChange("pick", Trigger(at_time_s=0.0), mass_kg=2.0, position_m=np.array([0.1, 0.0, 0.1]))
    n = kept.n_thrusters
    changes = [
        lambda p: p.set_thruster_commands(np.linspace(-0.6, 0.8, n)),
        lambda p: p.set_environment(current_ned=np.array([0.3, -0.2, 0.05])),
        lambda p: p.set_environment(tau_dist_body=np.array([5.0, 0.0, -3.0, 0.0, 1.0, 0.5])),
        lambda p: p.set_state(np.r_[1.0, 2.0, 3.0, 0.9, 0.1, -0.2, 0.3, 0.5, 0.0, 0.1, 0.02, 0.0, -0.1]),
        lambda p: p.set_vehicle(payload.apply_vehicle(p.vehicle)),
        lambda p: p.reset(np.array([0.0, 0.0, 2.0, 0.1, 0.0, 1.0]), np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.2])),
    ]  # fmt: skip
    for change in changes:
        for p in (kept, fresh):
            p.advance(0.004)
        np.testing.assert_array_equal(kept.truth_vector(), fresh.truth_vector())
        np.testing.assert_array_equal(kept.thruster_forces(), fresh.thruster_forces())
        for p in (kept, fresh):
            change(p)
        np.testing.assert_array_equal(kept.thruster_forces(), fresh.thruster_forces())
        np.testing.assert_array_equal(kept.truth_vector(), fresh.truth_vector())
    kept.advance(0.004)
    fresh.advance(0.004)
    v = kept.truth_vector()
    v[:] = np.nan  # the caller's copy: the kept one is untouched
    np.testing.assert_array_equal(kept.truth_vector(), fresh.truth_vector())
    np.testing.assert_array_equal(kept.x, fresh.x)  # the fused advance steps exactly as the plain one


def test_plant_advance_still_refuses_a_bad_duration_after_good_ones(rov):
    from vehicle_sim.physics.dynamics import Plant

    plant = Plant(rov)
    plant.advance(0.004)
    plant.advance(0.004)
    assert plant.t == pytest.approx(0.008)
    for bad in (math.nan, -0.004, math.inf):
        with pytest.raises(ValueError, match="duration_s"):
            plant.advance(bad)
    plant.advance(0.002)
    assert plant.t == pytest.approx(0.010)


def test_held_steps_and_ran_truth_stand_for_an_advance_after_new_commands(rov):
    """held_steps: the last advance's substeps, also after an input dropped the kept truth (kept_steps: 0
    then); run_truth on truth_arrays with that count then ran_truth: the plain advance's state, clock, truth
    and forces, bit for bit (the same kernel); nothing known before the first advance or for one of 0."""
    from vehicle_sim.physics.dynamics import Plant, run_truth

    a, b = Plant(rov), Plant(rov)
    for p in (a, b):
        p.keep_truth = True
        assert p.held_steps(0.004) == 0
        p.advance(0.004)
    n = a.kept_steps(0.004)
    assert n > 0 and a.held_steps(0.004) == n and a.held_steps(0.002) == 0
    for cmd in (np.linspace(-0.6, 0.8, a.n_thrusters), np.full(a.n_thrusters, 1.0), np.zeros(a.n_thrusters)):
        for p in (a, b):
            p.set_thruster_commands(cmd)
        assert a.kept_steps(0.004) == 0 and a.held_steps(0.004) == n
        b.advance(0.004)
        y, c, dt, prm, out, _ = a.truth_arrays()
        run_truth(y, c, n, dt, prm, out)
        a.ran_truth(n)
        assert a.t == b.t and a.kept_steps(0.004) == n
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.truth_vector(), b.truth_vector())
        np.testing.assert_array_equal(a.thruster_forces(), b.thruster_forces())
    a.advance(0.0)
    assert a.held_steps(0.0) == 0
