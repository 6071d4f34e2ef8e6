"""A model-only error: the autopilot builds its model from the copy ([autopilot] vehicle), the simulator
flies the vehicle file unchanged."""

from __future__ import annotations

import numpy as np

from hil.run.inprocess import build_autopilot
from hil.run.sim_side import build_sim_core
from hil.sweeps.variant import load_base, materialize
from vehicles.model import load_vehicle

from .conftest import SCENARIO


def test_a_model_error_reaches_the_autopilot_only(tmp_path):
    base = load_base(str(SCENARIO))
    sc = materialize(base, [("model.hydrodynamics.added_mass", 1.2, "scale")], tmp_path)
    truth = load_vehicle("bluerov2-heavy")
    assert sc.vehicle == base.scenario["vehicle"] and sc.autopilot_vehicle.startswith(str(tmp_path))
    ap = build_autopilot(sc)
    sim = build_sim_core(sc, ap.period)
    assert np.allclose(ap.vehicle.added_mass, 1.2 * truth.added_mass)
    assert np.array_equal(sim.plant.vehicle.added_mass, truth.added_mass)
    plain = materialize(base, [], tmp_path)
    assert plain.autopilot_vehicle is None and np.array_equal(build_autopilot(plain).vehicle.added_mass,
                                                              truth.added_mass)  # fmt: skip
