"""Events: payload pick-up/release (seed 000), buoyancy change and kick (seed 002), Markov bias (seed 003);
the position trigger's distance and the idle path's base wrench."""

from __future__ import annotations

import numpy as np
import pytest

from vehicle_sim.physics.dynamics import Plant
from vehicle_sim.physics.events import (
    EventError,
    EventRunner,
    Kick,
    Trigger,
    event_from_dict,
    events_from_list,
)
from vehicles.model import load_vehicle

PICKUP = {  # seed 000: 10 kgf sample at A' (point mass at (0.6, 0, 0.25) reproduces eq. 86)
    "type": "payload", "name": "sample at A'", "action": "pickup", "mass_kg": 10.0,
    "position_m": [0.6, 0.0, 0.25], "volume_m3": 0.004,
    "added_mass_delta": [6.3, 15.4, 0.115, 0.115, 0.261, 0.276], "trigger": {"at_time_s": 1.0},
}  # fmt: skip
RELEASE = {  # seed 000: 20 kgf equipment deposited at B' (eq. 87)
    "type": "payload", "name": "equipment at B'", "action": "release", "mass_kg": 20.0,
    "position_m": [0.0, 0.0, 0.25], "added_mass_delta": [12.6, 30.8, 0.23, 0.23, 0.521, 0.551],
    "trigger": {"on_command": "drop"},
}  # fmt: skip


def test_payload_changes_match_seed_000_mass_variations():
    """M_RB diagonal changes by Mb_delta+ (86) on pick-up and by -Mb_delta- (87) on release;
    M_A by (88)/(89)."""
    v0 = load_vehicle("seed-uuv")
    v1 = event_from_dict(PICKUP).apply_vehicle(v0)
    assert np.allclose(np.diag(v1.m_rb - v0.m_rb), [10, 10, 10, 0.625, 4.225, 3.6])
    assert np.allclose(np.diag(v1.added_mass - v0.added_mass), [6.3, 15.4, 0.115, 0.115, 0.261, 0.276])
    v2 = event_from_dict(RELEASE).apply_vehicle(v1)
    assert np.allclose(np.diag(v2.m_rb - v1.m_rb), [-20, -20, -20, -1.25, -1.25, 0])
    # lower bound (85) holds for the body at O minus the equipment
    assert np.allclose(np.diag(v0.m_rb) - [20, 20, 20, 1.25, 1.25, 0], [60, 60, 60, 5, 10, 10])
    # CG moves towards the payload
    assert v1.r_g[0] > v0.r_g[0] and v1.mass_kg == pytest.approx(90.0)
    assert v1.buoyancy_n - v0.buoyancy_n == pytest.approx(0.004 * 1025 * 9.81)


def test_pickup_then_release_same_payload_restores_vehicle():
    v0 = load_vehicle("seed-uuv")
    rel = dict(PICKUP, action="release")
    v2 = event_from_dict(rel).apply_vehicle(event_from_dict(PICKUP).apply_vehicle(v0))
    for a, b in ((v2.r_g, v0.r_g), (v2.inertia, v0.inertia), (v2.added_mass, v0.added_mass)):
        assert np.allclose(a, b, atol=1e-12)


def test_buoyancy_change_seed_002():
    """+0.2 N of buoyancy (seed 002): B - W rises by 0.2 N; with thrust off the AC-ROV rises faster."""
    v0 = load_vehicle("ac-rov")
    ev = event_from_dict({"type": "buoyancy", "delta_n": 0.2, "trigger": {"at_time_s": 0.0}})
    v1 = ev.apply_vehicle(v0)
    assert (v1.buoyancy_n - v1.weight_n) - (v0.buoyancy_n - v0.weight_n) == pytest.approx(0.2)
    p0, p1 = Plant(v0), Plant(v1)
    p0.advance(5.0)
    p1.advance(5.0)
    assert p1.nu()[2] < p0.nu()[2] < 0  # both rise (w < 0 is up), the lighter one faster


def test_kick_impulse_changes_momentum():
    """Kick of X for T on a body at rest with damping removed: delta u = X T / (m + Xu') (impulse)."""
    v = load_vehicle("bluerov2-heavy")
    v = v.copy(volume_m3=v.weight_n / (v.rho_kg_m3 * v.g), damping_linear=np.zeros((6, 6)),
               damping_quadratic=np.zeros((6, 6)))  # fmt: skip
    p = Plant(v)
    runner = EventRunner([event_from_dict({"type": "kick", "wrench_body": [20, 0, 0, 0, 0, 0],
                                           "duration_s": 0.2, "trigger": {"at_time_s": 0.5}})])  # fmt: skip
    for _ in range(500):
        runner.update(p)
        p.advance(0.004)
    du = 20 * 0.2 / (v.mass_kg + v.added_mass[0, 0])
    assert p.nu()[0] == pytest.approx(du, rel=1e-6)
    assert runner.fired == [(pytest.approx(0.5), "kick")]
    assert np.allclose(p.tau_dist_body, 0)


def test_triggers_time_place_command():
    tr = Trigger(at_position_ned=np.array([5.0, 0, 2.0]), radius_m=0.5)
    assert not tr.is_met(0.0, np.array([4.0, 0, 2.0]), set())
    assert tr.is_met(0.0, np.array([4.7, 0.1, 2.1]), set())
    assert Trigger(on_command="grab").is_met(0.0, np.zeros(3), {"grab"})
    assert Trigger(at_time_s=3.0).is_met(3.0, np.zeros(3), set())
    v = load_vehicle("seed-uuv")
    p = Plant(v)
    runner = EventRunner(events_from_list([PICKUP, RELEASE]))
    runner.update(p)
    assert p.vehicle.mass_kg == 80.0
    p.advance(1.0)
    assert runner.update(p) == ["sample at A'"] and p.vehicle.mass_kg == 90.0
    assert runner.update(p) == []
    runner.command("drop")
    assert runner.update(p) == ["equipment at B'"] and p.vehicle.mass_kg == pytest.approx(70.0)
    assert runner.pending == []


def test_markov_bias_event_reproducible():
    def run(seed):
        p = Plant(load_vehicle("auv-6dof"))
        ev = {
            "type": "markov_bias",
            "rate_per_s": 1.0,
            "amplitude": [0.35, 0.47, 0.47, 0.05, 0.24, 0.24],
            "b0": [-0.35, -0.47, -0.47, -0.05, -0.24, -0.24],
            "seed": seed,
            "trigger": {"at_time_s": 0},
        }
        r = EventRunner([event_from_dict(ev)])
        taus = []
        for _ in range(100):
            r.update(p)
            taus.append(p.tau_dist_body)
            p.advance(0.01)
        return np.array(taus), p.x

    t1, x1 = run(7)
    t2, x2 = run(7)
    t3, _ = run(8)
    assert np.array_equal(t1, t2) and np.array_equal(x1, x2)
    assert not np.allclose(t1, t3)
    assert np.allclose(t1[0], [-0.35, -0.47, -0.47, -0.05, -0.24, -0.24])


@pytest.mark.parametrize(
    "bad",
    [
        {"type": "teleport", "trigger": {"at_time_s": 1}},
        {"type": "kick", "wrench_body": [1, 2], "trigger": {"at_time_s": 1}},
        {"type": "kick", "wrench_body": [0] * 6},
        {"type": "kick", "wrench_body": [0] * 6, "trigger": {"when": 3}},
        {"type": "payload", "action": "throw", "mass_kg": 1, "trigger": {"at_time_s": 1}},
        {"type": "buoyancy", "delta_n": "lots", "trigger": {"at_time_s": 1}},
        {"type": "buoyancy", "delta_n": 1, "colour": "red", "trigger": {"at_time_s": 1}},
    ],
)
def test_bad_event_tables_give_one_line_errors(bad):
    with pytest.raises(EventError) as e:
        event_from_dict(bad)
    assert "\n" not in str(e.value)


def test_release_more_than_carried_is_refused():
    v = load_vehicle("ac-rov")
    ev = event_from_dict(
        {"type": "payload", "action": "release", "mass_kg": 5.0, "trigger": {"at_time_s": 0}}
    )
    with pytest.raises(EventError):
        ev.apply_vehicle(v)
    assert isinstance(
        event_from_dict({"type": "kick", "wrench_body": [0] * 6, "trigger": {"at_time_s": 0}}), Kick
    )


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


def test_position_trigger_decides_like_linalg_norm():
    from vehicle_sim.physics.events import Trigger

    rng = np.random.default_rng(11)
    target = np.array([6.0, 0.0, 3.0])
    for _ in range(2000):
        pos = target + rng.standard_normal(3) * rng.choice([1e-3, 0.1, 1.0])
        d = float(np.linalg.norm(pos - target))
        for r in (d, np.nextafter(d, 0.0), np.nextafter(d, 1.0), 0.1):
            trig = Trigger(at_position_ned=target, radius_m=float(r))
            assert trig.is_met(0.0, pos, set()) == (d <= r)
