"""Fault events in a scenario file reach the simulator core of both run paths
(hil.run.sim_side.build_sim_core):
at_s is scenario time (after the warm-up), and the frame the autopilot gets shows the fault in its window."""

from __future__ import annotations

import pytest

from hil.run.sim_side import build_sim_core
from hil.scenarios.model import ScenarioError, parse_scenario

BASE = {
    "name": "faults",
    "vehicle": "bluerov2-heavy",
    "duration_s": 3.0,
    "warmup_s": 0.5,
    "seed": 2,
    "reference": {"type": "steps", "eta0": [0.0] * 6, "steps": []},
}


def test_scenario_fault_events_fire_in_scenario_time_and_end():
    ev = [
        {"type": "fault", "target": "pressure", "mode": "dropout", "at_s": 1.0, "duration_s": 0.5},
        {"type": "fault", "target": "esc", "mode": "silent", "index": 3, "at_s": 0.2},
    ]
    sc = parse_scenario({**BASE, "events": ev})
    core = build_sim_core(sc, 1.0 / sc.loop_rate_hz)
    seen = []
    while core.t_rel_s < 2.0:
        frame, _truth, _due = core.sense()
        if frame.t_us % 20000 == 0 and core.t_rel_s >= 0:
            seen.append((round(core.t_rel_s, 3), frame.pressure is not None))
        core.set_commands([0.5] * core.n)
        core.advance()
    start = core.start_us * 1e-6
    labels = [(round(t - start, 3), lab, what) for t, lab, what in core.faults.log]
    assert labels == [(0.2, "esc3:silent", "start"), (1.0, "pressure:dropout", "start"),
                      (1.5, "pressure:dropout", "end")]  # fmt: skip
    gaps = [t for t, fresh in seen if not fresh]
    assert gaps and min(gaps) >= 1.0 and max(gaps) < 1.5 and all(f for t, f in seen if t >= 1.5)
    assert core.commands[3] == 0.0 and core.commands[2] == 0.5  # the silent ESC's thruster gets nothing
    assert ("fault esc3:silent") in [n for _, n in core.fired]


def test_bad_fault_event_in_a_scenario_is_one_line():
    with pytest.raises(ScenarioError, match="index is required for thruster") as e:
        parse_scenario(
            {**BASE, "events": [{"type": "fault", "target": "thruster", "mode": "dead", "at_s": 1}]}
        )
    assert "\n" not in str(e.value)
