"""`hil scenario run seed004-delivery` (the scenario file, in-process): the run folder's metrics show the
paper's estimator biased by the wind (> 15 %, reported), the disturbance observer within 5 % of the true mass
and converged within 2 s of each release, adaptation beating adaptation off in z, and the plots written.
The calm-air claims on the same flights are in tests/autopilot/control/test_stsmc.py (run_delivery
directly)."""

from __future__ import annotations

import json

import pytest

from hil.scenarios import kind_of
from hil.scenarios.delivery import KIND, load_delivery, parse_delivery
from hil.scenarios.model import ScenarioError, available_scenarios, load_scenario

pytestmark = [pytest.mark.integration]


def test_seed004_delivery_scenario_run(tmp_path, capsys):
    from hil.commands.scenario import main

    out = tmp_path / "run"
    assert main(["run", "seed004-delivery", "--out", str(out), "--no-progress"]) == 0
    line = capsys.readouterr().out
    assert "seed004-delivery [inprocess]" in line and "mass error <=" in line
    runs = json.loads((out / "metrics.json").read_text())["runs"]
    dob, plain, off = (
        runs["adaptive + disturbance observer"],
        runs["adaptive (paper)"],
        runs["adaptation off"],
    )
    assert max(plain["max_mass_error"]) > 0.15  # the paper's estimator absorbs the downdraft (18 %)
    assert dob["within_tolerance"] and max(dob["max_mass_error"]) < 0.05
    assert dob["converged_within"] and all(c < 2.0 for c in dob["convergence_s"])
    assert dob["rmse"]["z"] < 0.6 * off["rmse"]["z"]
    report = (out / "report.md").read_text()
    assert "adaptive (paper)" in report and "18." in report  # the plain bias is reported
    for f in ("tracking.png", "mass.png", "runs.npz"):
        assert (out / f).stat().st_size > 1000


def test_delivery_scenarios_are_kept_apart_and_bad_files_give_one_line():
    assert kind_of("seed004-delivery") == kind_of("seed004-delivery-calm") == KIND
    assert "seed004-delivery" not in available_scenarios()  # the vehicle-scenario loader never sees it
    with pytest.raises(ScenarioError, match="run it with `hil scenario run`"):
        load_scenario("seed004-delivery")
    sc = load_delivery("seed004-delivery-calm")
    assert sc.wind == {"model": "none"} and [r[0] for r in sc.releases] == [8.0, 13.0, 18.0]
    good = {"kind": "multicopter-delivery", "vehicle": "quad-x", "duration_s": 24.0,
            "reference": {"checkpoints_zup_m": [[0, 0, 5]]}}  # fmt: skip
    for bad, needle in (
        ({"events": [{"type": "release", "at_s": 8.0, "payload": "m9"}]}, "payload 'm9' is not in quad-x"),
        ({"events": [{"type": "release", "at_s": t} for t in (1.0, 2.0, 3.0, 4.0)]}, "carries 3 payloads"),
        (
            {"events": [{"type": "release", "at_s": t, "payload": "m2"} for t in (1.0, 2.0)]},
            "m2 released more",
        ),
        ({"wind": {"model": "gale"}}, "model 'gale' unknown"),
        ({"runs": [{"controller": "stsmc", "gains": {"NOPE": 1}}]}, "has no gain 'NOPE'"),
        ({"reference": {"checkpoints_zup_m": [[0, 5]]}}, "checkpoints_zup_m must be"),
        ({"vehicle": "bluerov2-heavy"}, "kind must be 'multicopter'"),
    ):
        with pytest.raises(ScenarioError, match=needle) as e:
            parse_delivery({**good, **bad}, "x.toml")
        assert "\n" not in str(e.value)
