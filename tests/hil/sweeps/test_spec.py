"""The sweep spec and its refusals: bad keys, ranges and paths are one-line SpecErrors before any run."""

from __future__ import annotations

import tomllib

import pytest

from hil.sweeps.campaign import plan
from hil.sweeps.paths import PathError, apply, parse_path, resolve, variant_tables
from hil.sweeps.spec import SpecError, parse_spec

from .conftest import SCENARIO, spec_text


def _spec(text: str):
    return parse_spec(tomllib.loads(text), "spec.toml")


def test_a_spec_parses_into_axes_grid_and_criteria():
    s = _spec(spec_text(samples=4))
    assert [a.name for a in s.axes] == ["kick_n", "added_mass_scale", "scenario.controller.gains.PID_KP_Z"]
    assert s.grid_points == 2 and s.n_runs == 8
    assert str(s.criteria[0]) == "dof.z.max_abs <= 0.2"
    assert s.criteria[0].holds(0.1) and not s.criteria[0].holds(0.3) and not s.criteria[0].holds(None)


AX = '[sweep]\nscenario = "x"\n[[axes]]\n'


@pytest.mark.parametrize(
    ("patch", "message"),
    [
        ('[sweep]\nscenario = "x"\nsamples = 0\n', "samples must be an integer >= 1"),
        ('[sweep]\nscenario = "x"\npath = "sitl"\n', "sweep.path must be one of inprocess, hil"),
        ('[sweep]\nscenario = "x"\nbogus = 1\n', "unknown keys ['bogus']"),
        ('[sweep]\nscenario = "x"\ncriteria = ["rmse about 3"]\n', "must read 'METRIC OP NUMBER'"),
        (AX + 'path = "scenario.seed"\ndist = "uniform"\nlow = 2\nhigh = 1\n',
         "low must be < high"),
        (AX + 'path = "scenario.seed"\ndist = "loguniform"\nlow = 0\nhigh = 1\n',
         "loguniform needs low > 0"),
        (AX + 'path = "sim.mass"\nvalues = [1]\n', "must start with one of"),
        (AX + 'path = "model.thrusters[0].node_id"\nvalues = [1]\n',
         "a model error goes under"),
        (AX + 'path = "scenario.seed"\ndist = "gamma"\n', "dist must be one of"),
    ],
)  # fmt: skip
def test_bad_specs_are_refused_with_one_line(patch, message):
    with pytest.raises(SpecError) as e:
        _spec(patch)
    assert message in str(e.value) and "\n" not in str(e.value)


def _plan_error(extra: str) -> str:
    with pytest.raises(SpecError) as e:
        plan(_spec(spec_text(samples=2) + extra))
    assert "\n" not in str(e.value)
    return str(e.value)


def test_unknown_paths_metrics_and_out_of_range_values_are_refused_before_any_run(tmp_path):
    assert "no key 'mass'" in _plan_error('[[axes]]\npath = "vehicle.rigid_body.mass"\nvalues = [1.0]\n')
    assert "no [3]" in _plan_error('[[axes]]\npath = "scenario.events[3].duration_s"\nvalues = [1.0]\n')
    msg = _plan_error('[[axes]]\npath = "vehicle.rigid_body.mass_kg"\nvalues = [13.0, -1.0]\n')
    # grid points in mixed radix (the first grid axis slowest), 2 samples each: run 2 has mass -1
    assert "run 2 (" in msg and "mass_kg = -1.0" in msg and "must be positive" in msg
    msg = _plan_error('[[axes]]\npath = "scenario.controller.gains.PID_KP_Q"\nvalues = [1.0]\n')
    assert "no gain 'PID_KP_Q'" in msg
    s = _spec(spec_text().replace('"dof.z.max_abs",', '"dof.z.max_abz",'))
    with pytest.raises(SpecError, match=r"unknown metric 'dof\.z\.max_abz'"):
        plan(s)


def test_paths_resolve_and_apply_set_scale_add():
    scen = tomllib.loads(SCENARIO.read_text())
    veh = {"rigid_body": {"mass_kg": 10.0}, "hydrodynamics": {"added_mass": [1.0, 2.0]}}
    tables = {"scenario": scen, "vehicle": veh, "model": veh}
    assert parse_path("scenario.events[0].wrench_body[2]") == ("scenario", ("events", 0, "wrench_body", 2))
    assert resolve("scenario.events[0].wrench_body[2]", tables) == 20.0
    assert resolve("scenario.controller.gains.PID_KP_Z", tables) is None  # a gain left at its default
    with pytest.raises(PathError, match="no key 'nope'"):
        resolve("vehicle.rigid_body.nope", tables)
    t = variant_tables(
        {"scenario": scen, "vehicle": veh, "model": None},
        [("vehicle.rigid_body.mass_kg", 2.0, "add"), ("model.hydrodynamics.added_mass", 1.5, "scale")],
    )
    assert t["vehicle"]["rigid_body"]["mass_kg"] == 12.0 and veh["rigid_body"]["mass_kg"] == 10.0
    assert t["model"]["hydrodynamics"]["added_mass"] == [1.5, 3.0]  # the model starts from the vehicle flown
    assert t["vehicle"]["hydrodynamics"]["added_mass"] == [1.0, 2.0]  # the simulator keeps the truth
    assert t["model"]["rigid_body"]["mass_kg"] == 12.0
    apply(t, "scenario.controller.gains.PID_KP_Z", 5.0)
    assert t["scenario"]["controller"]["gains"] == {"PID_KP_Z": 5.0}
