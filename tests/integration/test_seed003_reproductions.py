"""Seed 003 (von Ellenrieder, Table 4) on auv-6dof: each assertion checks the paper's figure with the
tolerance and its reason written beside it, or is marked DOES NOT REPRODUCE with the value we measure, the
reason (docs/results.md) and a band around that value, so that a change is seen.

Noise seeds: the full-state runs (the paper's setting) do not read the sensors, so the noise seed does not
enter them - test_seed003_truth_runs_ignore_the_noise_seed checks that once (seeds 0 and 1 give the same
figures); the estimator runs are asserted on seeds 0 and 1. Runs: tests/integration/_seedruns.py.
"""

from __future__ import annotations

import pytest

from hil.papers import reproductions as R
from tests.integration._seedruns import Spec, figures

pytestmark = pytest.mark.integration

T4 = R.SEED003_TABLE4


def _truth(case: int, **kw) -> dict:
    return figures(Spec(f"seed003-case{case}", feedback="truth", **kw))[0]


def test_seed003_truth_runs_ignore_the_noise_seed():
    a, b = figures(*(Spec("seed003-case1", feedback="truth", seed=s) for s in (0, 1)))
    assert a["itae"] == b["itae"] and a["metrics"]["position_max_m"] == b["metrics"]["position_max_m"]


def test_seed003_case1_truth_itae():
    """Case 1, full-state feedback. Reproduces: ITAE of N within 1.2x the paper's 3.80 (ours 2.67; 20 %: the
    path speed, 1 m/s, is ours - the paper gives none - and ITAE grows with it).
    DOES NOT REPRODUCE, asserted within 10 % of what we measure: E 4.02 and psi 11.7 against 1.02 and 0.19,
    D 0.084 against 0.00 - our gains (the paper gives none; Lambda = 0.5 /s, control/backstepping.py)
    lag the turning path and heading, and ITAE weights the late errors by t."""
    it = _truth(1)["itae"]
    assert it[0] <= 1.2 * T4[1][0]
    assert it[1] == pytest.approx(4.02, rel=0.10)  # does not reproduce
    assert it[5] == pytest.approx(11.7, rel=0.10)  # does not reproduce
    assert it[2] == pytest.approx(0.084, rel=0.10)  # does not reproduce


def test_seed003_case2_bounded_and_case3_lost():
    """Case 2 (Markov disturbances). Reproduces: bounded, the paper's claim (asserted as a max position error
    below 5 cm; ours 1.6 cm, the margin for the disturbance's realisation), with the ITAE of N within 1.2x the
    paper's 4.87 (20 %: our path speed, as in case 1).
    DOES NOT REPRODUCE: case 3 (x5) loses the path here (the paper: bounded, ITAE N 33.5) - the heave trim of
    7 N plus the 2.35 N bias exceeds the 9.49 N heave limit (docs/results.md); asserted as lost (> 1 m)."""
    m2 = _truth(2)
    assert m2["metrics"]["position_max_m"] < 0.05
    assert m2["itae"][0] <= 1.2 * T4[2][0]
    assert _truth(3)["metrics"]["position_max_m"] > 1.0  # does not reproduce


def test_seed003_case4_backstepping_beats_pid_with_observer_in_n():
    """Case 4 (`pid_dob`, no disturbance). Reproduces: backstepping's ITAE of N is lower than the PID's
    (paper: 3.80 against 166; ours 2.7 against 5.9).
    DOES NOT REPRODUCE: in heading the ranking turns over - our PID's psi ITAE (1.7) is below our
    backstepping's (11.7), where the paper's PID is far worse (340): our PID has the model feed-forward and
    the observer (autopilot/control/pid_dob.py), our backstepping's gains lag the turns. Asserted as seen,
    with our PID's N ITAE within 15 % of the measured 5.9 (the paper's are too far off to bound it)."""
    i1, i4 = _truth(1)["itae"], _truth(4)["itae"]
    assert i1[0] < i4[0]
    assert i4[5] < i1[5]  # does not reproduce
    assert i4[0] == pytest.approx(5.9, rel=0.15)  # does not reproduce


def test_seed003_case1_through_the_estimator():
    """Case 1 through the autopilot's estimator (the scenario vehicle's 10 Hz, 5 mm navigation fix), noise
    seeds 0 and 1. DOES NOT REPRODUCE (the paper simulates perfect state knowledge): bounded (max position
    error below 0.2 m; ours 0.12 m) but the ITAE of N is 50-70x the paper's 3.80 (ours ~220): navigation
    noise, not the law, dominates. Asserted: ITAE N in [100, 400]."""
    for f in figures(*(Spec("seed003-case1", seed=s) for s in (0, 1))):
        assert f["metrics"]["position_max_m"] < 0.2
        assert 100.0 <= f["itae"][0] <= 400.0  # does not reproduce


#: backstepping with the actuator model fitted to auv-6dof's tanh actuators (T = 0.25 s, Kz = 4, K0 = 2,
#: BS_TF = 0.05), what it used on every vehicle before it read T from the vehicle file's thrusters
AUV_FITTED = tuple(
    sorted({**{f"BS_KZ_{d}": 4.0 for d in "XYZKMN"}, **{f"BS_K0_{d}": 2.0 for d in "XYZKMN"},
            "BS_T": 0.25, "BS_TF": 0.05}.items())
)  # fmt: skip


def test_backstepping_on_a_thruster_vehicle_with_a_payload():
    """Not a seed figure: backstepping on bluerov2-heavy (T200 thrusters) flying bluerov2-square, a 2 kg
    payload picked up at 30 s 0.2 m ahead of the centre (3.9 N m nose-down). With T, Kz and K0 from the
    vehicle's 0.05 s thrusters the pitch excursion is at most 0.6x the one of the auv-6dof-fitted model
    (measured 0.36 against 0.73 rad: the observer's K0 = 1/(2T) = 10 /s against 2 /s), and the mission still
    finishes within issue 20's 70.8 s (measured 48.5 s)."""
    new, old = figures(
        Spec("bluerov2-square", controller="backstepping", event="payload-2kg"),
        Spec("bluerov2-square", controller="backstepping", event="payload-2kg", gains=AUV_FITTED),
    )
    assert new["max_abs_att_after_event"][1] < 0.6 * old["max_abs_att_after_event"][1]
    assert new["mission"]["waypoints_reached"] == 5 and new["mission"]["time_to_finish_s"] <= 70.8
