"""RigidBodyPlant.state_ok (the simulator's per-tick health check), compiled, against its numpy oracle."""

from __future__ import annotations

import numpy as np

from vehicle_sim.physics.dynamics import NX, Plant
from vehicles.model import load_vehicle


def _oracle(x: np.ndarray) -> bool:
    return bool(np.isfinite(x).all() and x[3:7] @ x[3:7] > 0.0)


def test_state_ok_matches_the_numpy_check_on_random_and_broken_states():
    plant = Plant(load_vehicle("bluerov2-heavy"))
    rng = np.random.default_rng(3)
    cases = [rng.normal(size=NX) * 10 ** rng.uniform(-3, 3) for _ in range(200)]
    for k in range(NX):
        for bad in (np.nan, np.inf, -np.inf):
            x = rng.normal(size=NX)
            x[k] = bad
            cases.append(x)
    zero_q = rng.normal(size=NX)
    zero_q[3:7] = 0.0
    tiny_q = rng.normal(size=NX)
    tiny_q[3:7] = 1e-200  # squares underflow to 0 in both
    cases += [zero_q, tiny_q]
    for x in cases:
        plant._y[:NX] = x
        plant._y[NX:] = np.nan  # thruster states are not part of the check
        assert plant.state_ok() == _oracle(x), x
    assert not _oracle(zero_q) and not _oracle(tiny_q) and any(_oracle(x) for x in cases)
