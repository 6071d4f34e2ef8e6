"""The seed reproduction runs of tests/integration/test_seed00[23]_reproductions.py: in-process runs reduced
to their figures of merit, several at once on a pool of two worker processes (the CI machine's two cores), so
that asserting every finding on two noise seeds costs little more wall time than one.

A run is a Spec (scenario name, feedback, noise seed, controller, gains, vehicle substitutions); figures()
runs the specs not yet cached and returns their figures (small dicts, cheap to send between processes).
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from typing import Any, NamedTuple

import numpy as np

from hil.papers import reproductions as R
from hil.papers.ardusub_compare import mission_figures
from hil.scenarios.model import load_scenario

WORKERS = 2
_CACHE: dict[Spec, dict[str, Any]] = {}


class Spec(NamedTuple):
    name: str
    feedback: str = "estimate"
    seed: int = 0
    controller: str | None = None
    gains: tuple[tuple[str, float], ...] = ()
    vehicle: str = ""  # "" = the scenario's; "table1-damping" = R.ACROV_TABLE1_DAMPING
    event: str = ""  # "" = the scenario's events; else a key of EVENTS, which replaces them


#: Extra events: a 2 kg payload picked up at t = 30 s, 0.2 m ahead of and 0.1 m below the centre (on
#: bluerov2-heavy a 3.9 N m pitch moment; docs/controllers.md, backstepping).
EVENTS = {
    "payload-2kg": {"type": "payload", "action": "pickup", "name": "2 kg payload", "mass_kg": 2.0,
                    "position_m": [0.2, 0.0, 0.1], "trigger": {"at_time_s": 30.0}},
}  # fmt: skip


def _figures(spec: Spec) -> dict[str, Any]:
    sc = load_scenario(spec.name)
    if spec.vehicle == "table1-damping":
        sc = R.vehicle_variant(sc, R.ACROV_TABLE1_DAMPING, spec.vehicle)
    sc.seed = spec.seed
    if spec.controller is not None or spec.gains:
        sc = R.variant(sc, controller=spec.controller, gains=dict(spec.gains) or None)
    if spec.event:
        sc.events = [dict(EVENTS[spec.event])]
    r, m = R.run(sc, feedback=spec.feedback)
    out: dict[str, Any] = {"metrics": m, "events": [n for _, n in r.events]}
    if r.events:  # the largest |roll|, |pitch| after the first event (rad)
        after = r.arrays["t"] >= r.events[0][0]
        out["max_abs_att_after_event"] = [float(abs(r.arrays["eta"][after, k]).max()) for k in (3, 4)]
    if sc.mission is not None:  # hil.papers.ardusub_compare's figures: RMSE, time to finish, thrust used
        wps = np.array(sc.mission.waypoints, dtype=float)
        out["mission"] = mission_figures(r.arrays["t"], r.arrays["eta"][:, :3], r.arrays["forces"], wps, 0.0)
    if spec.name.startswith("seed002-"):
        out["seed002"] = R.seed002_metrics(r.arrays, r.events, spec.name.split("-", 1)[1])
    if spec.name.startswith("seed003-"):
        out["itae"] = R.seed003_itae(m)
    return out


def figures(*specs: Spec) -> list[dict[str, Any]]:
    """The figures of each spec, in order; the missing ones run on the pool (fork: the parent's imports and
    compiled kernels are inherited)."""
    todo = [s for s in dict.fromkeys(specs) if s not in _CACHE]
    if len(todo) == 1:
        _CACHE[todo[0]] = _figures(todo[0])
    elif todo:
        with ProcessPoolExecutor(
            min(WORKERS, len(todo)), mp_context=multiprocessing.get_context("fork")
        ) as ex:
            for s, f in zip(todo, ex.map(_figures, todo), strict=True):
                _CACHE[s] = f
    return [_CACHE[s] for s in specs]
