"""Seed 002 (Maalouf et al., Table 3) on ac-rov: each assertion checks the paper's figure with the tolerance
and its reason written beside it, or is marked DOES NOT REPRODUCE with the value we measure, the reason
(docs/results.md) and a band around that value, so that a change is seen. Every assertion holds on the noise
seeds 0 and 1 (the autopilot's estimator: sensor noise enters the loop). Runs: tests/integration/_seedruns.py.
"""

from __future__ import annotations

import math

import pytest

from hil.papers import reproductions as R
from tests.integration._seedruns import Spec, figures

pytestmark = pytest.mark.integration

SEEDS = (0, 1)
DEG = math.pi / 180.0
KD2 = (("ANSF_KD_M", 2.0), ("ANSF_KD_Z", 2.0))


def _t3(name: str, controller: str, **kw) -> list[dict]:
    return [f["seed002"] for f in figures(*(Spec(name, seed=s, controller=controller, **kw) for s in SEEDS))]


@pytest.mark.parametrize("kind", ["nominal", "buoyancy"])
def test_seed002_l1_depth_and_pitch(kind):
    """Table 3, L1 from the float depth (the paper's start, at rest at the surface).
    Reproduces: depth settling within the paper's 75 s (ours ~45 s); overshoot, depth and pitch, below 5 %
    (paper 0 %; 5 % is the band of the settling definition; ours 0.6-2 %, the estimator's depth noise past the
    reference); depth RMSE within 10 % of the paper's (0.244 / 0.261 m; ours 0.248 / 0.253 m; 10 %: the paper
    gives no run length, and most of the figure is the ramp's own 0.182 m); with the buoyancy change the depth
    settling time within 10 % of the nominal one (paper: 75 s in both).
    DOES NOT REPRODUCE: pitch settling 54-59 s after the ramp start against the paper's 40 s (our chosen k_m
    and the missing ramp feed-forward in (30) lag the ramp by 2-3 deg): asserted in [48, 66] s. Pitch RMSE
    7.8 deg against 5.1: perfect tracking alone scores 7.5 deg over our 200 s run (the run's length, not the
    law): asserted within 0.1-1 deg above that floor."""
    paper = R.SEED002_TABLE3[kind]["l1"]
    runs = _t3(f"seed002-{kind}", "l1")
    for m in runs:
        z, th = m["z"], m["theta"]
        assert z["settling_s"] is not None and z["settling_s"] <= paper["z"]["settling_s"]
        assert z["overshoot_pct"] < 5.0 and th["overshoot_pct"] < 5.0
        assert z["rmse"] == pytest.approx(paper["z"]["rmse"], rel=0.10)
        assert th["settling_s"] is not None and 48.0 <= th["settling_s"] <= 66.0  # does not reproduce
        assert th["rmse_ref"] + 0.1 * DEG < th["rmse"] < th["rmse_ref"] + 1.0 * DEG  # does not reproduce
    if kind == "buoyancy":
        for m, m0 in zip(runs, _t3("seed002-nominal", "l1"), strict=True):
            assert m["z"]["settling_s"] == pytest.approx(m0["z"]["settling_s"], rel=0.1)


def test_seed002_l1_true_state_matches_the_estimator():
    """From the float depth the estimator adds no start-up transient: the true-state run's depth settling and
    RMSE are within 5 % of the estimator runs' (so docs/results.md's explanation of the depth RMSE holds for
    the shipped runs). 5 %: the spread of the two noise seeds is 1 %."""
    (t,) = figures(Spec("seed002-nominal", feedback="truth", controller="l1"))
    for m in _t3("seed002-nominal", "l1"):
        assert m["z"]["settling_s"] == pytest.approx(t["seed002"]["z"]["settling_s"], rel=0.05)
        assert m["z"]["rmse"] == pytest.approx(t["seed002"]["z"]["rmse"], rel=0.05)


def test_seed002_kick_l1_against_ansf():
    """Table 3 punctual disturbance (2 N down for 1 s at t = 120 s; the force is ours, chosen for the paper's
    ~15 cm).
    Reproduces: L1 recovers faster than ANSF (paper: 10 s against 15 s) and its RMSE after the kick is lower
    (paper: 0.027 against 0.058 m).
    DOES NOT REPRODUCE, asserted as measured: the peak 0.18 m (paper 15 cm; in [0.16, 0.20]); L1's recovery
    12.0-12.3 s (paper 10 s; in [11, 13.5]) and its overshoot on the way back 32-38 % of the peak (paper 6 %;
    in [25, 45]) - the filter k_z = 0.4 /s returns the disturbance estimate slowly after the kick ends; L1's
    RMSE after the kick 0.037-0.039 m (paper 0.027; in [0.033, 0.044]), from the larger peak and overshoot."""
    for ml, ma in zip(_t3("seed002-kick", "l1"), _t3("seed002-kick", "ansf"), strict=True):
        zl, za = ml["z"], ma["z"]
        assert za["recovery_s"] is None or za["recovery_s"] > zl["recovery_s"]
        assert zl["rmse"] < za["rmse"]
        assert 0.16 <= zl["peak"] <= 0.20  # does not reproduce
        assert zl["recovery_s"] is not None and 11.0 <= zl["recovery_s"] <= 13.5  # does not reproduce
        assert 25.0 <= zl["overshoot_pct"] <= 45.0  # does not reproduce
        assert 0.033 <= zl["rmse"] <= 0.044  # does not reproduce


@pytest.mark.parametrize("vehicle", ["", "table1-damping"])
def test_seed002_ansf_table1_gains_limit_cycle(vehicle):
    """DOES NOT REPRODUCE: with Table 1's gains (K_D K_P < K_I on both DOFs) ANSF does not
    settle in depth within the paper's 85 s: it limit-cycles, with a depth overshoot of 64-67 % on the shipped
    ac-rov (box skin friction) and 45-57 % on the plant whose damping is Table 1's initial estimates (exact
    cancellation at the start): asserted in [35, 80] % on both, so the cycle is the gains', not the
    plant's. With K_D = 2 (Routh met; not the paper's gains) the depth settles within the paper's ANSF figure,
    85 s, on both (ours 53-55 s): the law itself can meet Table 3 once the gains meet Routh."""
    for m in _t3("seed002-nominal", "ansf", vehicle=vehicle):
        zs = m["z"]["settling_s"]
        assert zs is None or zs > R.SEED002_TABLE3["nominal"]["ansf"]["z"]["settling_s"]
        assert 35.0 <= m["z"]["overshoot_pct"] <= 80.0  # does not reproduce
    for m in _t3("seed002-nominal", "ansf", vehicle=vehicle, gains=KD2):
        paper = R.SEED002_TABLE3["nominal"]["ansf"]["z"]["settling_s"]
        assert m["z"]["settling_s"] is not None and m["z"]["settling_s"] <= paper
