"""Scenario files (hil.scenarios.model), the in-process runner (hil.run.inprocess) and the run folder
(hil.analysis.report,
hil.analysis.tlog, hil.commands.scenario): loading with one-line errors, reference paths, determinism,
events, reports."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hil.run.gcs_side import mission_items
from hil.scenarios.model import ScenarioError, available_scenarios, load_scenario, parse_scenario

BASE = {
    "name": "tiny",
    "vehicle": "bluerov2-heavy",
    "duration_s": 3.0,
    "warmup_s": 0.5,
    "initial": {"eta": [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]},
    "mission": {"waypoints": [[0.5, 0.0, 1.0]], "speed_m_s": 0.3},
}


def scen(**over):
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in BASE.items()}
    for k, v in over.items():
        if v is None:
            d.pop(k, None)
        else:
            d[k] = v
    return d


def test_bundled_scenarios_load():
    names = available_scenarios()
    assert {"bluerov2-square", "bluerov2-depth-step", "seed-uuv-payload"} <= set(names)
    for n in names:
        sc = load_scenario(n)
        assert sc.duration_s > 0 and (sc.mission is not None) != (sc.reference is not None)
    payload = load_scenario("seed-uuv-payload")
    assert [e["type"] for e in payload.events] == ["payload", "payload"]


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        (scen(vehicle="submarine-x"), "known: "),
        (scen(controller={"name": "magic"}), "unknown controller 'magic'; known: "),
        (scen(controller={"name": "pid", "gains": {"NOPE": 1.0}}), "has no gain 'NOPE'; known: PID_"),
        (scen(reference={"type": "steps"}), "exactly one of [mission] or [reference]"),
        (scen(mission=None), "exactly one of [mission] or [reference]"),
        (scen(mission={"waypoints": [[0, 0, 1], [1, 2]]}), "mission.waypoints[1] must be 3"),
        (scen(duration_s=-1), "duration_s must be > 0"),
        (scen(events=[{"type": "teleport", "trigger": {"at_time_s": 1}}]), "unknown type 'teleport'"),
        (scen(extra=1), "unknown keys ['extra']"),
        (scen(mission=None, reference={"type": "sine", "period_s": 0}), "period_s must be > 0"),
        (scen(mission={"waypoints": [[0, 0, 1], [1, 0, 1]], "hold_s": [3.0]}), "1 holds for 2 waypoints"),
        (scen(mission={"waypoints": [[0, 0, 1]], "hold_s": [-1.0]}), "must be >= 0"),
        # a release of more mass than the vehicle carries is refused at load time, not when it fires
        (
            scen(
                events=[
                    {
                        "type": "payload",
                        "action": "release",
                        "mass_kg": 20.0,
                        "name": "drop",
                        "trigger": {"at_time_s": 1},
                    }
                ]
            ),
            "drop: releasing 20.0 kg leaves mass",
        ),
        (
            scen(
                events=[
                    {
                        "type": "payload",
                        "action": "pickup",
                        "mass_kg": 5.0,
                        "name": "grab",
                        "trigger": {"at_time_s": 2},
                    },
                    {
                        "type": "payload",
                        "action": "release",
                        "mass_kg": 15.0,
                        "name": "drop",
                        "trigger": {"at_time_s": 1},
                    },
                ]
            ),
            "refused at load time",
        ),
    ],
)
def test_bad_scenarios_fail_with_one_line(data, needle):
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(data, "x.toml")
    msg = str(ei.value)
    assert needle in msg and "\n" not in msg


def test_holds_per_waypoint_reach_the_mission_items():
    """hold_s as a list holds only where it says (NAV_WAYPOINT param1); a number holds at every waypoint."""
    wps = [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 1.0, 1.0]]
    each = parse_scenario(scen(mission={"waypoints": wps, "hold_s": [0.0, 3.0, 0.0]}), "x.toml")
    assert [it.param1 for it in mission_items(each)[1:]] == [0.0, 3.0, 0.0]
    every = parse_scenario(scen(mission={"waypoints": wps, "hold_s": 2.0}), "x.toml")
    assert [it.param1 for it in mission_items(every)[1:]] == [2.0, 2.0, 2.0]


def test_unknown_scenario_name_lists_known_ones():
    with pytest.raises(ScenarioError, match=r"unknown scenario 'nope'; known: .*bluerov2-square"):
        load_scenario("nope")


def test_bad_toml_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("vehicle = [unclosed\n")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(f)


def test_event_times_are_shifted_to_simulator_time():
    sc = parse_scenario(scen(events=[{"type": "kick", "wrench_body": [1, 0, 0, 0, 0, 0],
                                      "trigger": {"at_time_s": 1.5}}]))  # fmt: skip
    assert sc.events_shifted(2.0)[0]["trigger"]["at_time_s"] == 3.5
    assert sc.events[0]["trigger"]["at_time_s"] == 1.5  # the scenario itself is unchanged


def test_sine_reference_derivatives_match_finite_differences():
    from hil.run.gcs_side import reference_at

    sc = parse_scenario(scen(mission=None, reference={
        "type": "sine", "rate": [0.2, 0, 0, 0, 0, 0], "amplitude": [0, 1.0, 0.3, 0, 0, 0],
        "period_s": 20.0, "yaw_along_path": True}))  # fmt: skip
    h = 1e-5
    for t in (0.0, 3.0, 7.5):
        r0, r1, rm = (reference_at(sc.reference, t + d) for d in (0.0, h, -h))
        assert np.allclose((r1.eta_r - rm.eta_r) / (2 * h), r0.eta_r_dot, atol=1e-5)
        assert np.allclose((r1.eta_r_dot[:3] - rm.eta_r_dot[:3]) / (2 * h), r0.eta_r_ddot[:3], atol=1e-4)
    assert reference_at(sc.reference, 0.0).eta_r[2] == pytest.approx(1.0)  # offset defaults to initial eta


def test_step_reference():
    from hil.run.gcs_side import reference_at

    sc = parse_scenario(scen(mission=None, reference={"type": "steps", "steps": [
        {"at_s": 1.0, "eta": [0, 0, 2, 0, 0, 0]}, {"at_s": 2.0, "eta": [0, 0, 3, 0, 0, 0]}]}))  # fmt: skip
    assert [reference_at(sc.reference, t).eta_r[2] for t in (0.5, 1.0, 1.5, 2.5)] == [1.0, 2.0, 2.0, 3.0]


def _metrics(res, sc):
    from hil.analysis.metrics import compute_metrics

    return compute_metrics(res.arrays, res.events, sc.metrics.settle_band, sc.metrics.after_s)


def test_inprocess_run_is_deterministic_and_events_act():
    from hil.run.inprocess import run_inprocess

    sc = parse_scenario(scen())
    a, b = run_inprocess(sc, progress=False), run_inprocess(sc, progress=False)
    assert json.dumps(_metrics(a, sc), sort_keys=True) == json.dumps(_metrics(b, sc), sort_keys=True)
    for k in a.arrays:
        assert np.array_equal(a.arrays[k], b.arrays[k], equal_nan=True), k
    assert len(a.arrays["t"]) == round(sc.duration_s * sc.loop_rate_hz)
    assert a.arrays["t"][0] == 0.0 and np.all(np.isfinite(a.arrays["eta_ref"]))
    # the reference the metrics use is the one the autopilot flew (to within its last pre-start update)
    assert np.max(np.abs(a.arrays["eta_ref"] - a.arrays["eta_ref_autopilot"])) < 0.005
    kick = {"type": "kick", "name": "push", "wrench_body": [0, 40.0, 0, 0, 0, 0], "duration_s": 0.5,
            "trigger": {"at_time_s": 1.0}}  # fmt: skip
    sk = parse_scenario(scen(events=[kick]))
    c = run_inprocess(sk, progress=False)
    assert c.events == [(pytest.approx(1.0, abs=0.005), "push")]
    # same seed: identical until the kick, then pushed east (+y body = east at psi ~ 0) by centimetres
    dy = c.arrays["eta"][:, 1] - a.arrays["eta"][:, 1]
    before = c.arrays["t"] < 1.0 - 1e-9
    assert np.all(dy[before] == 0.0)
    assert dy.max() > 0.02


def test_different_seed_changes_the_run():
    from hil.run.inprocess import run_inprocess

    a = run_inprocess(parse_scenario(scen(seed=1)), progress=False)
    b = run_inprocess(parse_scenario(scen(seed=2)), progress=False)
    assert not np.array_equal(a.arrays["eta"], b.arrays["eta"])


def test_cli_run_writes_a_run_folder_and_report_regenerates(tmp_path, capsys):
    from pymavlink import mavutil

    from hil.analysis import report
    from hil.commands import scenario as scenario_cli
    from hil.errors import UserError

    f = tmp_path / "tiny.toml"
    f.write_text(
        'name = "tiny"\nvehicle = "bluerov2-heavy"\nduration_s = 2.0\nwarmup_s = 0.5\n'
        "[mission]\nwaypoints = [[0.3, 0.0, 0.5]]\n"
    )
    out = tmp_path / "run"
    assert scenario_cli.main(["run", str(f), "--out", str(out), "--no-progress"]) == 0
    line = capsys.readouterr().out
    assert "x real time" in line and "pos RMSE" in line
    for name in ("arrays.npz", "metrics.json", "run.json", "telemetry.tlog", "report.md", "scenario.toml"):
        assert (out / name).is_file(), name
    pngs = sorted(p.name for p in (out / "plots").glob("*.png"))
    assert pngs == ["adaptive.png", "pose_errors.png", "thrust.png", "tracking.png", "velocity_errors.png"]
    assert all((out / "plots" / p).stat().st_size > 10_000 for p in pngs)
    md = (out / "report.md").read_text()
    assert "](plots/tracking.png)" in md and "| x |" in md
    # the tlog reads back with pymavlink: the messages a GCS would have seen
    log = mavutil.mavlink_connection(str(out / "telemetry.tlog"))
    kinds: dict[str, int] = {}
    while (m := log.recv_match()) is not None:
        kinds[m.get_type()] = kinds.get(m.get_type(), 0) + 1
        if m.get_type() == "NAMED_VALUE_FLOAT":
            assert math.isfinite(m.value)
    assert kinds.get("HEARTBEAT", 0) >= 2 and kinds.get("ATTITUDE", 0) >= 8
    assert kinds.get("LOCAL_POSITION_NED", 0) >= 8 and kinds.get("NAMED_VALUE_FLOAT", 0) > 0
    # hil report regenerates from the folder alone
    (out / "report.md").unlink()
    (out / "metrics.json").unlink()
    assert report.main([str(out)]) == 0
    assert (out / "report.md").read_text() == md
    assert json.loads((out / "metrics.json").read_text())["samples"] == 100
    with pytest.raises(UserError, match="not a run folder"):
        report.main([str(tmp_path)])
    with pytest.raises(UserError, match="unknown scenario"):
        scenario_cli.main(["run", "no-such-scenario", "--no-progress"])
