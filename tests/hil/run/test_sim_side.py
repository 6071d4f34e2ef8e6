"""hil.run.sim_side: the sensor gate of a built sim core runs once at the start tick."""

from __future__ import annotations

import numpy as np

from hil.scenarios.model import parse_scenario
from tests.hil.run._scenarios import BASE


def test_sense_gate_runs_once_at_the_start_tick():
    from hil.run.sim_side import build_sim_core
    from vehicle_sim.simulator import SimulatorCore

    sc = parse_scenario(BASE)
    core = build_sim_core(sc, 1.0 / sc.loop_rate_hz)
    seen = []
    core.gate = lambda: seen.append(core.t_us)
    while core.t_us < core.start_us + 3 * core.period_us:
        core.sense()
        core.set_commands(np.zeros(core.n))
        core.advance()
    assert seen == [core.start_us]
    assert core.sense.__func__ is SimulatorCore.sense  # after the start: no gate check per tick
