"""A small `hil tune` study on the short test scenario: the tuned gains beat the defaults on the training
runs and on held-out samples, the parameter file is one the autopilot reads, and the study resumes."""

from __future__ import annotations

import json

import optuna

from autopilot.gcs.params import ParamRegistry
from hil.sweeps.spec import load_spec
from hil.sweeps.tune import run_tune

from .conftest import SCENARIO

SPEC = f"""
[sweep]
name = "tune-test"
scenario = "{SCENARIO}"
seed = 3

[[axes]]
path = "scenario.events[0].wrench_body[2]"
dist = "uniform"
low = 10.0
high = 40.0
name = "kick_n"

[tune]
trials = {{trials}}
train_samples = 2
holdout_samples = 3
objective = [{{{{ metric = "dof.z.itae", weight = 1.0 }}}},
             {{{{ metric = "thrust.total_impulse_n_s", weight = 0.001 }}}}]
constraints = ["position_max_m <= 1.0"]

[tune.params]
PID_KP_Z = {{{{ low = 5.0, high = 200.0, log = true }}}}
PID_KD_Z = {{{{ low = 5.0, high = 200.0, log = true }}}}
"""


def test_a_small_study_beats_the_defaults_on_held_out_samples_and_resumes(write_spec, tmp_path):
    out = tmp_path / "study"
    r = run_tune(load_spec(write_spec(SPEC.format(trials=5))), out, workers=0, progress=False)
    assert r["trials"] == 5
    # the first trial is the defaults, so "best <= defaults" is given; the study must do strictly better
    assert r["train_objective_tuned"] < 0.9 * r["train_objective_defaults"]
    assert r["holdout_objective_tuned"] < r["holdout_objective_defaults"]
    assert r["defaults"] == {"PID_KP_Z": 32.18, "PID_KD_Z": 64.36}  # the controller's own defaults
    params = json.loads((out / "tuned.params.json").read_text())
    assert ParamRegistry._read_file(out / "tuned.params.json") == r["tuned"] and params["_format"] == 2
    assert "held-out objective (3 runs)" in (out / "report.md").read_text()
    assert len((out / "holdout.csv").read_text().splitlines()) == 1 + 2 * 3
    r2 = run_tune(load_spec(write_spec(SPEC.format(trials=7))), out, workers=0, progress=False)
    study = optuna.load_study(study_name="tune-test", storage=f"sqlite:///{out / 'study.db'}")
    assert r2["trials"] == len(study.trials) == 7  # resumed: 2 more trials, not 7 new ones
    assert r2["train_objective_tuned"] <= r["train_objective_tuned"]
