"""Seed 000/001 (Jordan and Bustamante, DTAC): each figure of section 7 checked against the paper with the
tolerance written here, or marked "does not reproduce" with what we measure, its reason (docs/results.md)
and an assertion on that value's band, so a change is seen.

Paper's figures and tolerances (hil.papers.reproductions.SEED000_PAPER): Fig. 3's peak path errors read off
its axes to one tick (pick-up 0.02 m / 0.02 rad, ticks 0.01 m / 0.01 rad; deposit 0.02 m / 0.01 rad, ticks
0.01 m / 5 mrad). Our 2 cm navigation fix (the paper gives no noise figures) sets a noise floor of 2-3 cm
everywhere in the run, so what is compared with Fig. 3 is the error an event adds over the same run's floor
(seed000_metrics: pos_added_m, att_added_rad). Every test runs on two sensor-noise seeds.

In-process runs (lockstep, the autopilot's estimator). To stay within the CI budget the missions are cut to
100 s (through the 20 s window after the deposit at ~78 s) and the h sweep to 45 s (through the pick-up at
~33 s); the tests say which figure each cut keeps.
"""

from __future__ import annotations

import copy

import pytest

from hil.analysis.metrics import pose_errors
from hil.papers import reproductions as R
from hil.scenarios.model import load_scenario

pytestmark = pytest.mark.integration

SEEDS = (0, 1)
P = R.SEED000_PAPER
_CACHE: dict = {}


def _run(name: str, seed: int, duration_s: float = 100.0):
    key = (name, seed, duration_s)
    if key not in _CACHE:
        sc = copy.deepcopy(load_scenario(name))
        sc.seed = seed
        r, _m = R.run(sc, duration_s=duration_s)
        _CACHE[key] = (r, R.seed000_metrics(r.arrays, r.events))
    return _CACHE[key]


def _sweep(seed: int | None, feedback: str, hs) -> dict[float, dict]:
    key = ("sweep", seed, feedback, tuple(hs))
    if key not in _CACHE:
        rows = R.seed000_h_sweep(hs=hs, duration_s=45.0, feedback=feedback, seed=seed)
        _CACHE[key] = {r["h_s"]: r for r in rows}
    return _CACHE[key]


@pytest.mark.parametrize("seed", SEEDS)
def test_seed000_paper_gains_pick_up(seed):
    """The paper's gains at h = 0.2 s (seed000-sampling), start-up and pick-up at A'.

    Reproduces: start-up within the paper's "about 5 s" (0.2 rad off in roll, pitch and yaw at t = 0, as Fig.
    3's start-up column; measured 0.38 s); the pick-up adds <= Fig. 3's 0.02 m + one tick over the floor
    (measured 0 m: the heave error stays at the noise floor); the vertical thrust moves by the sample's
    weight and takes half of it within two samples (0.4 s: "immediately"; measured 0.16-0.19 s).
    Does not reproduce: the pitch peak, 0.055-0.063 rad against 0.02 rad. Reason: the sample's 34.7 N m acts
    open-loop until the law measures it (p_hat, eq. 45) and corrects it one sample later; asserted inside
    the drift band of one to two samples, 1/2 a h^2 .. 1/2 a (2h)^2 = 0.031 .. 0.124 rad
    (seed000_physics), and above Fig. 3's figure + one tick."""
    r, s = _run("seed000-sampling", seed)
    ph = R.seed000_physics(load_scenario("seed000-sampling"))
    assert [n for _, n in r.events] == ["sample picked up at A'", "equipment deposited at B'"]
    assert s["startup_s"] is not None and 0.0 < s["startup_s"] <= P["startup_s"]
    pick = s["events"][0]
    assert pick["pos_added_m"] <= P["pick"]["pos_err_m"] + P["pick"]["tick_m"]
    # does not reproduce (measured 0.055-0.063 rad): inside the open-loop drift band
    assert ph["pitch_1h"] <= pick["att_max_rad"] <= ph["pitch_2h"]
    assert pick["att_added_rad"] > P["pick"]["att_err_rad"] + P["pick"]["tick_rad"]
    assert pick["peak_dof"][4] == pick["att_max_rad"]  # the pitch, as the moment says
    assert pick["thrust_vertical_change_n"] < -20.0  # heavier: the vertical thrusters push up (NED -z)
    assert pick["thrust_vertical_react_s"] is not None and pick["thrust_vertical_react_s"] <= 0.4


@pytest.mark.parametrize("seed", SEEDS)
def test_seed000_paper_gains_deposit_and_no_adaptation(seed):
    """The paper's gains at h = 0.2 s, deposit at B' and Fig. 6.

    Reproduces: the deposit's attitude adds <= Fig. 3's 0.01 rad + 5 mrad (measured 0.004-0.010 rad); the
    thrust reacts within two samples.
    Does not reproduce: the deposit's heave peak, 0.049-0.058 m against 0.02 m. Reason: the 196 N released
    drift 0.022-0.087 m over one to two samples, and the heave loop rings (M_z / M_lo,z = 3.2 with seed-uuv's
    chosen added mass puts the fallback loop's largest |pole| at 0.99-1.01; seed000_physics); asserted inside
    that drift band and above Fig. 3 + one tick.
    Does not reproduce: Fig. 6 (U_8 moving). With h Kp = h K*_v = I every sample takes the fallback (72)
    and the gradient (57) is zero (READINGS.md): fallback rate 1, U_i = 0 (round-off)."""
    _r, s = _run("seed000-sampling", seed)
    ph = R.seed000_physics(load_scenario("seed000-sampling"))
    drop = s["events"][1]
    assert drop["att_added_rad"] <= P["drop"]["att_err_rad"] + P["drop"]["tick_rad"]
    assert drop["thrust_vertical_react_s"] is not None and drop["thrust_vertical_react_s"] <= 0.4
    assert drop["thrust_vertical_change_n"] > 20.0  # lighter: less upward thrust
    # does not reproduce (measured 0.049-0.058 m): inside the drift band, in heave
    assert ph["heave_1h"] <= drop["pos_max_m"] <= ph["heave_2h"]
    assert drop["pos_max_m"] > P["drop"]["pos_err_m"] + P["drop"]["tick_m"]
    assert drop["peak_dof"][2] == drop["pos_max_m"]
    assert ph["pole_z_pick"] > 1.0 > ph["pole_z_drop"] > 0.95 > 0.9 > ph["pole_pitch"]
    assert s["fallback_rate"] == 1.0 and s["u_norm_end"] < 1e-9


@pytest.mark.parametrize("seed", SEEDS)
def test_seed000_adaptive_variant(seed):
    """seed000-adaptive: the same mission at h = 0.1 s with the paper's gains (h Kp = h K*_v = I/2).

    Reproduces: the real roots (46) are used (fallback on < 5 % of the samples; measured 0 %) and the U_i
    move (Fig. 6; the scale of Fig. 6 is not in the text, so only "they move" is checked: all U_i together
    above 0.01, measured ~0.1 at 100 s); the errors each event adds are within Fig. 3's peaks + one tick in
    every DOF (measured pick-up 0 m / 0.013-0.015 rad, deposit 0.010 m / 0 rad); the start-up within 5 s;
    the whole run holds (within 0.05 m / 0.05 rad after 5 s: the paper's "a few centimeters or a few
    hundredths of a radian").
    Does not reproduce as a learnt model: the U_i stay far from their ideal values (-D, -C_i, -B, tens to
    hundreds): all together below 5 (Gamma_i = I, (91), moves them slowly)."""
    r, s = _run("seed000-adaptive", seed)
    assert s["fallback_rate"] < 0.05
    assert 0.01 < s["u_norm_end"] < 5.0 and s["u8_norm_max"] > 0.0
    pick, drop = s["events"]
    assert pick["pos_added_m"] <= P["pick"]["pos_err_m"] + P["pick"]["tick_m"]
    assert pick["att_added_rad"] <= P["pick"]["att_err_rad"] + P["pick"]["tick_rad"]
    assert drop["pos_added_m"] <= P["drop"]["pos_err_m"] + P["drop"]["tick_m"]
    assert drop["att_added_rad"] <= P["drop"]["att_err_rad"] + P["drop"]["tick_rad"]
    assert s["startup_s"] is not None and s["startup_s"] <= P["startup_s"]
    a = r.arrays
    e = abs(pose_errors(a["eta"], a["eta_ref"])[a["t"] >= 5.0])
    assert R.seed000_verdict(float(e[:, :3].max()), float(e[:, 3:].max())) == "holds"


@pytest.mark.parametrize("seed", SEEDS)
def test_seed000_large_h_degrades_but_is_not_lost(seed):
    """Section 5.5 (45 s: the first leg, the dive and the pick-up). h = 0.4 s breaks (67) (2/h = Kp) and is
    refused, naming the condition. Does not reproduce READINGS' loss from h = 0.28 s: at 0.28 and 0.35 s the
    loop is bounded (not lost: below 1 m and 30 deg) but does not hold either: the pitch after the pick-up
    reaches 0.086-0.09 rad at 0.28 s and 0.41-0.44 rad at 0.35 s (the open-loop drift grows as h^2; it is
    not monotone in h, docs/results.md). Asserted: 'degraded' at both, the pitch inside [0.05, 0.2] rad at
    0.28 s and [0.2, 30 deg] at 0.35 s."""
    rows = _sweep(seed, "estimate", (0.28, 0.35, 0.4))
    assert "(67)" in rows[0.4]["refused"]
    for h, lo, hi in ((0.28, 0.05, 0.2), (0.35, 0.2, P["lost_att_rad"])):
        assert rows[h]["verdict"] == "degraded", (h, rows[h])
        assert rows[h]["att_dof"] == "theta" and lo < rows[h]["att_max_rad"] < hi, (h, rows[h])


def test_seed000_large_h_true_state_agrees_with_the_estimator():
    """Before naming noise as the reason READINGS' loss at h = 0.28 s does not appear: the true state (no
    noise, no estimator) on the same plant gives the same verdict at 0.28 and 0.35 s, with the pitch peak
    within 25 % of the estimator's (measured: 0.087 against 0.086-0.090 rad; 0.38 against 0.41-0.44 rad).
    So the estimator and its noise are not the cause; the plant is (docs/results.md)."""
    est = _sweep(0, "estimate", (0.28, 0.35, 0.4))
    tru = _sweep(None, "truth", (0.28, 0.35))
    for h in (0.28, 0.35):
        assert tru[h]["verdict"] == est[h]["verdict"] == "degraded"
        assert tru[h]["att_max_rad"] == pytest.approx(est[h]["att_max_rad"], rel=0.25)
