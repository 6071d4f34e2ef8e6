"""Pure parts of issue 5's reproductions: the papers' metrics on hand-built signals, the ramps and sine_path
references, relative vehicle paths in scenarios, variants and the compare table."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from hil.commands.compare import table
from hil.papers import reproductions as R
from hil.run.gcs_side import reference_at, sine_path_reference
from hil.scenarios.model import ScenarioError, load_scenario, parse_scenario


def test_seed002_step_metrics_hand_case():
    """y ramps 0 -> 1 over [0, 10] s, overshoots to 1.1 at 12 s, back at 1 from 14 s (sampled at 0.5 s).
    Band 0.06: the last sample outside is 12.5 s (1.075), so it stays inside from 13 s (1.05)."""
    t = np.arange(0.0, 20.01, 0.5)
    y = np.where(
        t <= 10, t / 10, np.where(t <= 12, 1 + 0.05 * (t - 10), np.maximum(1.1 - 0.05 * (t - 12), 1.0))
    )
    m = R.seed002_dof_metrics(t, y, 1.0, 0.0, 1.0, 0.06)
    assert m["overshoot_pct"] == pytest.approx(10.0)
    assert m["settling_s"] == pytest.approx(13.0)
    assert m["rmse"] == pytest.approx(math.sqrt(np.mean((y - 1.0) ** 2)))


def test_seed002_overshoot_counts_the_way_in():
    """The reference ramps 0 -> 1 over [0, 10] s; y runs 0.3 ahead of it at 5 s (0.8 against 0.5) and never
    passes 1: the overshoot is 30 % with the reference given, 0 % against the final set-point alone. rmse_ref
    is the reference's own RMS distance from 1 (what perfect tracking would score)."""
    t = np.arange(0.0, 20.01, 0.5)
    ref = np.minimum(t / 10, 1.0)
    y = ref.copy()
    y[t == 5.0] = 0.8
    with_ref = R.seed002_dof_metrics(t, y, 1.0, 0.0, 1.0, 0.06, y_ref=ref)
    assert with_ref["overshoot_pct"] == pytest.approx(30.0)
    assert R.seed002_dof_metrics(t, y, 1.0, 0.0, 1.0, 0.06)["overshoot_pct"] == pytest.approx(0.0)
    assert with_ref["rmse_ref"] == pytest.approx(math.sqrt(np.mean((ref - 1.0) ** 2)))


def test_seed002_kick_metrics_hand_case():
    """Final 0.8; a kick at 5 s takes y to 0.95 (peak 0.15), then 0.78 (2 cm past, 13 %), then 0.8."""
    t = np.arange(0.0, 20.01, 1.0)
    y = np.full_like(t, 0.8)
    y[6], y[7], y[8] = 0.95, 0.85, 0.78
    m = R.seed002_dof_metrics(t, y, 0.8, 0.0, 0.8, 0.04, t_event=5.0)
    assert m["peak"] == pytest.approx(0.15)
    assert m["recovery_s"] == pytest.approx(3.0)  # outside at 6, 7 (0.05 > 0.04); inside from 8 s
    assert m["overshoot_pct"] == pytest.approx(100 * 0.02 / 0.15)
    assert (
        R.seed002_dof_metrics(t, np.full_like(t, 0.9), 0.8, 0.0, 0.8, 0.04, t_event=5.0)["recovery_s"] is None
    )


def test_seed000_metrics_thrust_reaction_and_windows():
    t = np.arange(0.0, 40.0, 0.2)
    n = len(t)
    eta, ref = np.zeros((n, 6)), np.zeros((n, 6))
    eta[t < 3.0, 0] = 0.1  # start-up: 0.1 m until 3 s
    eta[(t >= 20.0) & (t < 21.0), 2] = 0.03  # 3 cm after the event at 20 s
    forces = np.zeros((n, 8))
    forces[t >= 20.4, 4] = 10.0  # the vertical thruster steps 0.4 s after the event
    a = {"t": t, "eta": eta, "eta_ref": ref, "forces": forces}
    s = R.seed000_metrics(a, [(20.0, "pick")])
    assert s["startup_s"] == pytest.approx(3.0)
    ev = s["events"][0]
    assert ev["pos_max_m"] == pytest.approx(0.03)
    assert ev["thrust_vertical_change_n"] == pytest.approx(10.0)
    assert ev["thrust_vertical_react_s"] == pytest.approx(0.4)
    assert ev["thrust_horizontal_react_s"] is None  # no change at all


def test_ramps_reference_and_parse_errors():
    text = """
name = "r"
vehicle = "ac-rov"
duration_s = 10.0
[reference]
type = "ramps"
eta0 = [0, 0, 0, 0, 0, 0]
ramps = [{ at_s = 1.0, over_s = 4.0, eta = [0, 0, 0.8, 0, 0, 0] }]
"""
    sc = parse_scenario(tomllib.loads(text))
    r = reference_at(sc.reference, 3.0)
    assert r.eta_r[2] == pytest.approx(0.4) and r.eta_r_dot[2] == pytest.approx(0.2)
    assert reference_at(sc.reference, 0.5).eta_r[2] == 0.0
    end = reference_at(sc.reference, 6.0)
    assert end.eta_r[2] == pytest.approx(0.8) and end.eta_r_dot[2] == 0.0
    bad = text.replace("over_s = 4.0, ", "")
    with pytest.raises(ScenarioError, match="ramps"):
        parse_scenario(tomllib.loads(bad))


def test_sine_path_reference_matches_seed003_geometry():
    p = {
        "length_m": 111.0,
        "amplitude_m": 3.65,
        "periods": 2.0,
        "speed_m_s": 1.0,
        "ramp_s": 10.0,
        "depth_m": 2.0,
    }
    r0 = sine_path_reference(p, 0.0)
    assert r0.eta_r[5] == pytest.approx(math.atan(3.65 * 4 * math.pi / 111.0))
    r = sine_path_reference(p, 30.0)  # cruising: x = 25 m
    k = 4 * math.pi / 111.0
    assert r.eta_r[0] == pytest.approx(25.0) and r.eta_r[1] == pytest.approx(3.65 * math.sin(k * 25.0))
    assert r.eta_r[5] == pytest.approx(math.atan2(3.65 * k * math.cos(k * 25.0), 1.0))
    h = 1e-5  # the heading rate is the derivative of the heading
    d = (sine_path_reference(p, 30.0 + h).eta_r[5] - sine_path_reference(p, 30.0 - h).eta_r[5]) / (2 * h)
    assert r.eta_r_dot[5] == pytest.approx(d, rel=1e-5)


def test_relative_vehicle_path_is_resolved_beside_the_scenario():
    sc = load_scenario("seed000-sampling")
    assert sc.vehicle.endswith("hil/scenarios/vehicles/seed-uuv-ideal.toml") and sc.vehicle.startswith("/")
    from vehicles.model import load_vehicle

    v = load_vehicle(sc.vehicle)
    assert v.name == "seed-uuv" and all(t.time_constant_s == 0.0 for t in v.thrusters)


def test_variant_refuses_gains_that_break_a_condition():
    sc = load_scenario("seed000-sampling")
    with pytest.raises(ValueError, match=r"\(67\)"):
        R.variant(sc, h=0.45)
    v = R.variant(sc, controller="pid", duration_s=5.0)
    assert v.controller.name == "pid" and v.controller.h is None and v.duration_s == 5.0
    assert sc.controller.name == "dtac" and sc.duration_s == 150.0  # the original is untouched


def test_compare_table_marks_skipped_rows():
    rows = [{"controller": "quad_pid", "status": "skipped", "reason": "for multicopters", "metrics": None}]
    text = table(rows, ["z"])
    assert "skipped: for multicopters" in text and text.count("\n") == 2
