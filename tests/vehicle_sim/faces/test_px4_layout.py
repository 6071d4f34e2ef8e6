"""The PX4 thruster layout (vehicles/bluerov2-heavy-px4.toml + hil.run.px4.ca_params): thruster order and
thrust directions are those of PX4's airframe 1022 (CA_ROTORn_A*), and a pure yaw, surge or heave
demand allocated the way PX4's control allocator does (pseudo-inverse of the effectiveness matrix built from
the CA_ROTOR* parameters we give PX4) moves the simulated vehicle on that axis only. The ArduSub layout
(bluerov2-heavy.toml) driven with PX4's motor outputs turns a yaw into sway, as issue 16 saw."""

from __future__ import annotations

import numpy as np
import pytest

from hil.run.px4 import ca_params
from vehicle_sim.physics.dynamics import Plant
from vehicles.model import load_vehicle

# airframe 1022's rotor axes (PX4-Autopilot main, ROMFS/px4fmu_common/init.d-posix/airframes/
# 1022_gazebo-classic_uuv_bluerov2_heavy); CA_ROTOR7 sets no axis, PX4's default is (0, 0, -1)
AXES_1022 = [(1, -1, 0), (1, 1, 0), (1, 1, 0), (1, -1, 0), (0, 0, -1), (0, 0, 1), (0, 0, 1), (0, 0, -1)]


def _effectiveness(p: dict[str, float]) -> np.ndarray:
    """PX4's rotor effectiveness (6 x n, force and moment per unit thrust along the axis), KM = 0."""
    cols = []
    for n in range(int(p["CA_ROTOR_COUNT"])):
        a = np.array([p[f"CA_ROTOR{n}_A{x}"] for x in "XYZ"])
        a = a / np.linalg.norm(a)
        r = np.array([p[f"CA_ROTOR{n}_P{x}"] for x in "XYZ"])
        cols.append(np.concatenate([a, np.cross(r, a)]))
    return np.array(cols).T


def test_thruster_order_and_directions_are_airframe_1022s():
    v = load_vehicle("bluerov2-heavy-px4")
    assert [t.name for t in v.thrusters] == [f"t{k}" for k in range(1, 9)]
    assert [t.esc_index for t in v.thrusters] == list(range(8))
    for t, axis in zip(v.thrusters, AXES_1022, strict=True):
        np.testing.assert_allclose(t.direction, np.array(axis) / np.linalg.norm(axis), atol=1e-12)
    # the physics is bluerov2-heavy's: same positions and curves; only t1, t2, t5, t8 are reversed
    base = load_vehicle("bluerov2-heavy")
    flipped = [
        k for k, (a, b) in enumerate(zip(v.thrusters, base.thrusters)) if np.dot(a.direction, b.direction) < 0
    ]
    assert flipped == [0, 1, 4, 7]
    for a, b in zip(v.thrusters, base.thrusters):
        np.testing.assert_array_equal(a.position, b.position)
    assert v.sensors["navfix_rate_hz"] >= 10.0  # EKF2's EV_MAX_INTERVAL is 200 ms, strict


def _response(vehicle: str, wrench: np.ndarray, seconds: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(eta change x y z phi theta psi, the thrusters' body wrench at the end) after holding PX4's allocation
    of ``wrench`` on the vehicle for ``seconds``."""
    b = _effectiveness(ca_params("bluerov2-heavy-px4"))
    f = np.linalg.pinv(b) @ wrench
    f = f / np.max(np.abs(f)) * 8.0  # N per thruster at most (a quarter of a T200)
    # the T200's force is not linear in its command: the outputs through its inverse curve, as a thrust
    # linearisation does (PX4's allocator assumes a linear actuator; its loops close the rest)
    v = load_vehicle(vehicle)
    u = np.array([float(t.curve.inverse(fi)) for t, fi in zip(v.thrusters, f, strict=True)])
    plant = Plant(v)
    plant.reset(eta0=[0, 0, 5.0, 0, 0, 0])
    hold = Plant(load_vehicle(vehicle))  # the same vehicle with no command: its own drift (W - B)
    hold.reset(eta0=[0, 0, 5.0, 0, 0, 0])
    plant.set_thruster_commands(u)
    for _ in range(round(seconds / 0.004)):
        plant.advance(0.004)
        hold.advance(0.004)
    d = plant.eta() - hold.eta()
    d[3:] = (d[3:] + np.pi) % (2 * np.pi) - np.pi
    bv = np.array([np.concatenate([t.direction, np.cross(t.position, t.direction)]) for t in v.thrusters]).T
    return d, bv @ plant.thruster_forces()


@pytest.mark.parametrize(
    "axis, wrench",
    [(5, [0, 0, 0, 0, 0, 1.0]), (0, [1.0, 0, 0, 0, 0, 0]), (2, [0, 0, -1.0, 0, 0, 0])],
    ids=["yaw", "surge", "heave-up"],
)
def test_pure_demands_through_the_px4_mapping_give_only_that_motion(axis, wrench):
    d, tau = _response("bluerov2-heavy-px4", np.array(wrench))
    sign = np.sign(sum(wrench))
    # the thrusters push on the demanded axis only (the rest within 1e-6 of it)
    assert sign * tau[axis] > 1.0
    assert np.all(np.abs(np.delete(tau, axis)) < 1e-6 * abs(tau[axis])), tau
    # and the vehicle moves that way: the demanded axis at least 10 times any other after 1 s (m, rad). What
    # remains is the hydrodynamics' coupling, not the thrust (pure, above): surging 0.25 m pitches 0.016 rad
    assert sign * d[axis] > (0.2 if axis == 5 else 0.05)
    assert np.all(np.abs(np.delete(d, axis)) < abs(d[axis]) / 10), d


def test_the_ardusub_layout_turns_px4s_yaw_into_sway():
    d, _tau = _response("bluerov2-heavy", np.array([0, 0, 0, 0, 0, 1.0]))
    assert abs(d[5]) < 0.01 and abs(d[1]) > 0.05, d
