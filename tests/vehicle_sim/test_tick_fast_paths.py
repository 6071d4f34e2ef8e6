"""The in-process tick's fast paths (issue 4) give exactly what the code they stand in for gives: block-drawn
sensor noise, the per-tick dataclasses built without __init__, the plant's one-call truth, the fused
allocation, the compiled command checks and float32 rounding, the events' idle path, the recorder."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest


# --------------------------------------------------------------------------------------------- noise stream
def test_normal_stream_hands_out_the_generators_numbers_in_order_across_refills():
    from vehicle_sim.sensors.noise import NormalStream

    stream = NormalStream(np.random.default_rng(42), block=7)  # a small block: many refills
    ref = np.random.default_rng(42)
    sizes = [1, 3, 6, 9, 0, 12, 7, 8, 1, 15, 2, 30]
    for k in range(300):
        n = sizes[k % len(sizes)]
        if k % 4 == 0:
            assert stream.one() == float(ref.standard_normal())
        elif k % 4 == 1:
            buf, i = stream.reserve(n)
            np.testing.assert_array_equal(buf[i : i + n].copy(), ref.standard_normal(n))
        else:
            np.testing.assert_array_equal(stream.take(n).copy(), ref.standard_normal(n))


def test_sensor_suite_noise_equals_drawing_per_sample_from_the_spawned_streams():
    """Pressure noise drawn from the block stream equals two scalar draws per sample from its Generator."""
    from vehicle_sim.sensors.pressure import PressureSensor, PressureSpec
    from vehicle_sim.sensors.truth import Truth

    spec = PressureSpec(resolution_m=0.0)
    sensor = PressureSensor(spec, np.random.default_rng(3))
    ref = np.random.default_rng(3)
    for k in range(1200):  # beyond one block
        p_ned = np.array([0.0, 0.0, 1.0 + 0.01 * k])
        tr = Truth(0.02 * k, p_ned, np.array([1.0, 0, 0, 0]), np.zeros(6), np.zeros(3))
        s = sensor.sample(tr)
        p = spec.pressure_at(tr.depth_m) + spec.noise_std_pa * float(ref.standard_normal())
        temp = spec.temperature_c + spec.temperature_noise_std_c * float(ref.standard_normal())
        assert (s.abs_pressure_pa, s.temperature_c) == (p, temp)


def test_navfix_vectors_equal_the_numpy_form_and_its_attitude_the_rotation_product():
    """Compiled fix vectors: bit for bit the numpy sums of the same draws; the attitude is q R(std z) (scipy,
    to round-off) with w >= 0; the samples own their arrays."""
    from scipy.spatial.transform import Rotation

    from common.frames import euler_to_quat
    from vehicle_sim.sensors.navfix import NavFix, NavFixSpec, _quat_perturb
    from vehicle_sim.sensors.truth import Truth

    spec = NavFixSpec(position_noise_std_m=(0.05, 0.07, 0.02), attitude_noise_std_rad=0.3)
    fix = NavFix(spec, np.random.default_rng(5))
    ref = np.random.default_rng(5)
    kept = []
    for k in range(300):  # beyond one block of draws
        q = euler_to_quat(0.1 * k, -0.2, 0.3 * k)
        tr = Truth(0.1 * k, np.array([1.0, -2.0, 0.5 * k]), q, np.linspace(-1, 1, 6) * k, np.zeros(3))
        got = fix.sample(tr)
        z = ref.standard_normal(12)
        std = np.asarray(spec.position_noise_std_m)
        np.testing.assert_array_equal(got.position_ned, tr.p_ned + std * z[0:3])
        np.testing.assert_array_equal(got.velocity_body, tr.nu[:3] + spec.velocity_noise_std_m_s * z[3:6])
        np.testing.assert_array_equal(got.rates_body, tr.nu[3:6] + spec.rate_noise_std_rad_s * z[6:9])
        dtheta = spec.attitude_noise_std_rad * z[9:12]
        np.testing.assert_array_equal(got.q_wxyz, _quat_perturb(list(q), list(dtheta)))
        x, y, zq, w = (Rotation.from_quat([*q[1:], q[0]]) * Rotation.from_rotvec(dtheta)).as_quat()
        want = np.array([w, x, y, zq]) * (1.0 if w >= 0 else -1.0)
        np.testing.assert_allclose(got.q_wxyz, want, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(got.position_std, std)
        kept.append(got)
    kept[0].position_std[:] = 0.0  # one sample's array: the next samples' are their own
    np.testing.assert_array_equal(fix.sample(tr).position_std, std)


def test_field_times_rotation_is_numpys_transposed_product_bit_for_bit():
    """Imu.sample takes m_ned @ R for R.T @ m_ned (the same BLAS call, half the cost): equal bits, checked on
    many rotations and vectors (another kernel or order would differ in most of them)."""
    from vehicle_sim.sensors.truth import Truth

    rng = np.random.default_rng(11)
    for k in range(20000):
        q = rng.standard_normal(4)
        r = Truth(0.0, np.zeros(3), q / np.linalg.norm(q), np.zeros(6), np.zeros(3)).r_nb
        f = np.array([0.134, 0.008, 0.505]) if k % 2 else rng.standard_normal(3)
        assert (f @ r).tobytes() == (r.T @ f).tobytes()


def test_sensor_suite_usual_tick_shortcut_gives_the_frames_of_asking_every_gate():
    """The IMU-only shortcut (no slower gate asked before its time) gives the frames of asking every gate
    each tick, also on irregular and coarse ticks."""
    from vehicle_sim.sensors.suite import SensorSuite
    from vehicle_sim.sensors.truth import Truth

    fast, ref = SensorSuite(seed=4), SensorSuite(seed=4)
    gates = ref._g
    rng = np.random.default_rng(0)
    t_us = 0
    for k in range(3000):
        t_us += 4000 if k % 97 else int(rng.integers(1, 60000))  # mostly the IMU tick, now and then not
        tr = Truth(t_us * 1e-6, np.array([0.0, 0.0, 0.1 + 1e-4 * k]), np.array([1.0, 0, 0, 0]), np.zeros(6),
                   np.array([0.0, 0.0, -9.8]))  # fmt: skip
        got = fast.sample(t_us, tr)
        due = [g.due(t_us) for g in gates]  # every gate asked, every tick
        want_imu = ref.imu.sample(tr, due[1]) if due[0] else None
        want = (
            want_imu,
            ref.pressure.sample(tr) if due[2] else None,
            ref.navfix.sample(tr) if due[3] else None,
            ref.gps.sample(tr) if due[4] else None,
        )
        for a, b in zip((got.imu, got.pressure, got.navfix, got.gps), want):
            assert (a is None) == (b is None)
            if a is not None:
                for f in dataclasses.fields(a):
                    np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name))


# --------------------------------------------------------------------------------------------- dataclasses
def test_sample_records_are_slotted_dataclasses():
    from vehicle_sim.sensors.imu import ImuSample
    from vehicle_sim.sensors.pressure import PressureSample
    from vehicle_sim.sensors.suite import SensorFrame
    from vehicle_sim.sensors.truth import Truth

    a, q, nu = np.arange(3.0), np.array([1.0, 0, 0, 0]), np.arange(6.0)
    records = [Truth(1.0, a, q, nu, a), ImuSample(1.0, a, a, a, False, True), PressureSample(1.0, 1e5, 15.0),
               SensorFrame(4000)]  # fmt: skip
    for r in records:
        assert not hasattr(r, "__dict__")  # slots: cheap to build once per tick
    assert records[0].q_wxyz is q and records[1].mag_fresh is False and records[3].imu is None
    assert dataclasses.replace(records[3], imu=records[1]).imu is records[1]


def test_reference_make_equals_the_checked_constructor():
    from autopilot.types import Reference

    e, d, dd = np.arange(6.0), np.ones(6), np.zeros(6)
    fast, ref = Reference(e, d, dd), Reference(e, d, dd)
    for name in ("eta_r", "eta_r_dot", "eta_r_ddot"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name))
    np.testing.assert_array_equal(dataclasses.replace(fast, eta_r=np.zeros(6)).eta_r_dot, d)  # a dataclass


def test_truth_r_nb_equals_the_quaternion_formula():
    from common.frames import euler_to_quat
    from vehicle_sim.sensors.truth import Truth

    for k in range(50):
        q = euler_to_quat(0.1 * k, -0.05 * k, 0.3 * k) * (1.0 + 1e-3 * k)  # not normalised either
        w, x, y, z = (float(v) for v in q)
        ref = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])  # fmt: skip
        tr = Truth(0.0, np.zeros(3), q, np.zeros(6), np.zeros(3))
        np.testing.assert_array_equal(tr.r_nb, ref)
        np.testing.assert_array_equal(Truth(0.0, np.zeros(3), list(q), np.zeros(6), np.zeros(3)).r_nb, ref)


# --------------------------------------------------------------------------------------------- plant
@pytest.fixture(scope="module")
def rov():
    from vehicles.model import load_vehicle

    return load_vehicle("bluerov2-heavy")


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
    """keep_truth: advance() writes the next truth; every writer of state, commands, environment or vehicle
    drops it (a stale one would differ from the truth computed afresh), and it is handed out as a copy."""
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
        for p in (kept, fresh):
            change(p)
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


def test_simulator_core_set_commands_keeps_its_checks(rov):
    from vehicle_sim.physics.dynamics import Plant
    from vehicle_sim.sensors.suite import SensorSuite
    from vehicle_sim.simulator import SimulatorCore

    n = len(rov.thrusters)
    core = SimulatorCore(Plant(rov), SensorSuite(), n)
    c = np.full(n, 0.25)
    c[0], c[1], c[2] = math.nan, 3.0, -math.inf
    core.set_commands(c)
    want = np.full(n, 0.25)
    want[0], want[1], want[2] = 0.0, 1.0, 0.0
    np.testing.assert_array_equal(core.commands, want)
    np.testing.assert_array_equal(core.plant.thruster_commands(), want)
    with pytest.raises(ValueError, match="thruster commands"):
        core.set_commands(np.zeros(n + 1))
    with pytest.raises(ValueError, match="finite"):
        core.plant.set_thruster_commands(np.full(n, math.nan))


def test_simulator_core_repeated_commands_reach_a_reset_plant_and_keep_their_bits(rov):
    """The same-commands shortcut: nothing changes while the plant holds them; a reset plant (zeros), other
    bits (-0.0), a list or float32 input and an active fault all go the full way."""
    from vehicle_sim.faults.board import FaultSpec
    from vehicle_sim.physics.dynamics import Plant
    from vehicle_sim.sensors.suite import SensorSuite
    from vehicle_sim.simulator import SimulatorCore

    n = len(rov.thrusters)
    core = SimulatorCore(Plant(rov), SensorSuite(), n)
    c = np.linspace(-0.5, 0.5, n)
    core.set_commands(c)
    c[0] = 0.9  # the caller's array: the core and the plant keep their own copies
    np.testing.assert_array_equal(core.plant.thruster_commands(), np.linspace(-0.5, 0.5, n))
    core.set_commands(np.linspace(-0.5, 0.5, n))
    core.plant.reset()
    assert not core.plant.thruster_commands().any()
    core.set_commands(np.linspace(-0.5, 0.5, n))  # the same commands again: the reset plant gets them
    np.testing.assert_array_equal(core.plant.thruster_commands(), np.linspace(-0.5, 0.5, n))
    core.set_commands(np.zeros(n))
    core.set_commands(np.full(n, -0.0))  # equal to 0.0 but other bits: set, as before
    assert np.signbit(core.commands).all() and np.signbit(core.plant.thruster_commands()).all()
    core.set_commands([0.25] * n)
    core.set_commands(np.full(n, 0.25, dtype=np.float32))
    np.testing.assert_array_equal(core.plant.thruster_commands(), np.full(n, 0.25))
    core.faults.apply(FaultSpec("thruster", "dead", index=1), 0.0)
    core.set_commands(np.full(n, 0.25))  # the same commands, but a fault shapes them
    assert core.plant.thruster_commands()[1] == 0.0 and core.commands[1] == 0.0


def test_command_kernels_agree_with_numpy():
    from common.checks import all_finite, all_in_unit, clip_unit

    rng = np.random.default_rng(11)
    specials = [math.nan, math.inf, -math.inf, 1.0, -1.0, -0.0, 1.0000000000000002, -1.0000000000000002]
    for k in range(400):
        a = rng.uniform(-1.3, 1.3, 1 + k % 9)
        if k % 3 == 0:
            a[k % a.shape[0]] = specials[k % len(specials)]
        assert all_finite(a) == bool(np.isfinite(a).all())
        assert all_in_unit(a) == bool(-1.0 <= a.min() and a.max() <= 1.0)
        b = a.copy()
        clip_unit(b)
        np.testing.assert_array_equal(b, np.clip(a, -1.0, 1.0))
        assert np.array_equal(np.signbit(b), np.signbit(np.clip(a, -1.0, 1.0)))


# --------------------------------------------------------------------------------------------- allocation
def test_fused_tau_to_commands_equals_the_two_steps(rov):
    from autopilot.allocation.thrusters import ThrustAllocator

    alloc = ThrustAllocator(rov)
    rng = np.random.default_rng(5)
    for k in range(300):
        tau = rng.normal(0, 10 ** (k % 4), 6)
        f, s = alloc.allocate_with_scale(tau)
        c_ref = alloc.commands(f)
        c, s2 = alloc.tau_to_commands(tau)
        assert s == s2 == alloc.last_scale
        np.testing.assert_array_equal(c, c_ref)
    mask = np.ones(alloc.n, dtype=bool)
    mask[2] = False
    alloc.set_enabled(mask)
    c, _ = alloc.tau_to_commands(np.array([10.0, 0, 5.0, 0, 0, 1.0]))
    assert c[2] == 0.0
    for bad, msg in ((np.array([math.nan, 0, 0, 0, 0, 0]), "tau is not finite"), (np.zeros(5), "6 elements")):
        with pytest.raises(ValueError, match=msg):
            alloc.tau_to_commands(bad)


# --------------------------------------------------------------------------------------------- runner
def test_recorder_back_fills_columns_that_appear_or_pause():
    from hil.run.inprocess import _Recorder

    class Out:
        eta = nu = tau = np.zeros(6)
        commands = np.zeros(2)
        ref = None
        scale = 1.0

    rec = _Recorder(2)
    teles = [{"a": 1.0}, {"a": 2.0, "b": 20.0}, {"b": 30.0}, {"a": 4.0, "b": 40.0}, {"c": 5.0}]
    for k, tele in enumerate(teles):
        rec.add(0.02 * k, np.zeros(6), np.zeros(6), Out(), np.zeros(2), tele)
    arr = rec.arrays()
    nan = math.nan
    np.testing.assert_array_equal(arr["tele_a"], [1.0, 2.0, nan, 4.0, nan])
    np.testing.assert_array_equal(arr["tele_b"], [nan, 20.0, 30.0, 40.0, nan])
    np.testing.assert_array_equal(arr["tele_c"], [nan, nan, nan, nan, 5.0])


def test_events_idle_path_restores_the_base_wrench(rov):
    from vehicle_sim.physics.dynamics import Plant
    from vehicle_sim.physics.events import EventRunner

    plant = Plant(rov)
    base = np.array([1.0, 0, 0, 0, 0, 0.5])
    ev = EventRunner([], base_tau_body=base)
    assert ev.update(plant) == []
    np.testing.assert_array_equal(plant.tau_dist_body, base)
    plant.set_environment(tau_dist_body=np.zeros(6))  # someone else changed it: the next update restores it
    ev.update(plant)
    np.testing.assert_array_equal(plant.tau_dist_body, base)
    ev.base_tau_body[0] = 7.0  # the wrench handed to the plant is a copy, not the runner's own array
    assert plant.tau_dist_body[0] == 1.0


# --------------------------------------------------------------------------------------------- estimator
def test_update_imu_without_copies_leaves_the_callers_arrays_alone():
    from autopilot.estimation.navigation import NavigationEstimator

    a, b = NavigationEstimator(), NavigationEstimator()
    rng = np.random.default_rng(4)
    for k in range(200):
        acc = np.array([0.0, 0.0, -9.8]) + rng.normal(0, 0.05, 3)
        gyr = rng.normal(0, 0.01, 3)
        mag = np.array([0.13, 0.01, 0.5]) if k % 5 == 0 else None
        kept = (acc.copy(), gyr.copy())
        a.update_imu(0.004 * k, acc, gyr, mag)
        b.update_imu(0.004 * k, list(acc), list(gyr), None if mag is None else list(mag))  # copied path
        np.testing.assert_array_equal(acc, kept[0])
        np.testing.assert_array_equal(gyr, kept[1])
        assert a.omega is not gyr
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)
