"""Issue 5: the seeds' scenarios, each asserted against the paper's figure with the tolerance written in the
test. Where a finding does not reproduce, the test asserts what we do see (docs/results.md explains why).

Runs are in-process (lockstep, the autopilot's estimator unless `feedback="truth"`, which is the seeds'
full-state setting); one HIL-path run checks that both paths give the same metrics within 1 %. Durations are
the scenarios' own except where a test says it shortens them (the h sweep, the HIL check).
"""

from __future__ import annotations

import re

import pytest

from hil.analysis.metrics import compute_metrics
from hil.papers import reproductions as R
from hil.scenarios.model import load_scenario

pytestmark = pytest.mark.integration

_CACHE: dict = {}


def _run(name: str, feedback: str = "estimate", **kw):
    key = (name, feedback, tuple(sorted(kw.items())))
    if key not in _CACHE:
        _CACHE[key] = R.run(name, feedback=feedback, **kw)
    return _CACHE[key]


# seed 000/001: tests/integration/test_seed000_reproductions.py


# ------------------------------------------------------------------------------------------------ seed 002
@pytest.mark.parametrize("kind", ["nominal", "buoyancy"])
def test_seed002_l1_settles_and_ignores_buoyancy(kind):
    """Table 3, L1 on ac-rov: depth settling (5 % of 0.8 m) no worse than the paper's 75 s; overshoot below
    5 % (paper 0 %); the buoyancy change leaves the settling time unchanged (paper: 75 s both). Pitch:
    the paper's 40 s does not reproduce (we see ~54 s after the ramp start): asserted <= 1.5x the paper's."""
    r, _m = _run(f"seed002-{kind}", controller="l1")
    m = R.seed002_metrics(r.arrays, r.events, kind)
    paper = R.SEED002_TABLE3[kind]["l1"]
    assert m["z"]["settling_s"] is not None and m["z"]["settling_s"] <= paper["z"]["settling_s"]
    assert m["z"]["overshoot_pct"] < 5.0 and m["theta"]["overshoot_pct"] < 5.0
    assert (
        m["theta"]["settling_s"] is not None
        and m["theta"]["settling_s"] <= 1.5 * paper["theta"]["settling_s"]
    )
    if kind == "buoyancy":
        r0, _ = _run("seed002-nominal", controller="l1")
        m0 = R.seed002_metrics(r0.arrays, r0.events, "nominal")
        assert m["z"]["settling_s"] == pytest.approx(m0["z"]["settling_s"], rel=0.1)


def test_seed002_kick_l1_recovers_faster_than_ansf():
    """Table 3 punctual disturbance: L1 recovers within 1.5x the paper's 10 s and faster than ANSF (paper:
    10 s against 15 s). The kick (2 N down for 1 s at t = 120 s) gives 15-20 cm with L1 (paper: 15 cm)."""
    rl, _ = _run("seed002-kick", controller="l1")
    ra, _ = _run("seed002-kick", controller="ansf")
    ml = R.seed002_metrics(rl.arrays, rl.events, "kick")
    ma = R.seed002_metrics(ra.arrays, ra.events, "kick")
    assert 0.10 <= ml["z"]["peak"] <= 0.25
    assert ml["z"]["recovery_s"] is not None and ml["z"]["recovery_s"] <= 1.5 * 10.0
    assert ma["z"]["recovery_s"] is None or ma["z"]["recovery_s"] > ml["z"]["recovery_s"]
    assert ml["z"]["rmse"] < ma["z"]["rmse"]


def test_seed002_ansf_table1_gains_limit_cycle():
    """Not reproduced: with Table 1's gains (K_D K_P < K_I on both DOFs, docs/controllers.md) ANSF does not
    settle in depth within the run (paper: 85 s); it oscillates, so L1 is faster, as in the paper, but by
    more than the paper's 10 s. Asserted as seen."""
    r, _ = _run("seed002-nominal", controller="ansf")
    m = R.seed002_metrics(r.arrays, r.events, "nominal")
    zs = m["z"]["settling_s"]
    assert zs is None or zs > R.SEED002_TABLE3["nominal"]["ansf"]["z"]["settling_s"]
    assert m["z"]["overshoot_pct"] > 20.0


# ------------------------------------------------------------------------------------------------ seed 003
def test_seed003_case1_truth_itae():
    """Table 4 case 1 with full-state feedback (the paper's setting): ITAE of N no worse than 1.2x the
    paper's 3.80. E and psi do not reproduce (ours ~4.0 and ~11.7 against 1.02 and 0.19: the default gains
    of autopilot/control/backstepping.py, Lambda = 0.5/s, lag the turning path; docs/controllers.md):
    asserted as seen. The errors stay below 2 cm and 5 mrad."""
    _r, m = _run("seed003-case1", feedback="truth")
    itae = R.seed003_itae(m)
    paper = R.SEED003_TABLE4[1]
    assert itae[0] <= 1.2 * paper[0]
    assert itae[1] < 6.0 and itae[5] < 15.0 and itae[2] < 0.5
    assert m["position_max_m"] < 0.02 and m["dof"]["psi"]["max_abs"] < 0.005


def test_seed003_case2_bounded_and_case3_lost():
    """Case 2 (Markov disturbances): bounded, errors < 2 cm, ITAE of N within 1.2x the paper's 4.87.
    Not reproduced: case 3 (x5) loses the path here (the paper: bounded, ITAE N 33.5: our heave trim of 7 N
    plus the 2.35 N bias exceeds the 9.49 N heave limit, docs/results.md). Asserted as seen."""
    _r2, m2 = _run("seed003-case2", feedback="truth")
    assert m2["position_max_m"] < 0.02
    assert R.seed003_itae(m2)[0] <= 1.2 * R.SEED003_TABLE4[2][0]
    _r3, m3 = _run("seed003-case3", feedback="truth")
    assert m3["position_max_m"] > 1.0


def test_seed003_case4_pid_with_observer():
    """Case 4, `pid_dob` (PID + the observer (33)-(34), no disturbance). The paper's part that holds:
    backstepping's ITAE of N is lower than the PID's (ours 2.7 against 5.9). What does not: the paper's PID
    ITAE (N 166, E 643, psi 340) is 30-200x ours - our PID has the model feed-forward and stays within
    3 cm, and its heading ITAE is even below our backstepping's (1.7 against 11.7, whose gains lag the turns).
    Asserted as seen, with the paper's figures as the upper bound."""
    _r1, m1 = _run("seed003-case1", feedback="truth")
    _r4, m4 = _run("seed003-case4", feedback="truth")
    i1, i4 = R.seed003_itae(m1), R.seed003_itae(m4)
    assert m4["position_max_m"] < 0.05
    assert i1[0] < i4[0]
    assert all(i4[k] <= R.SEED003_TABLE4[4][k] for k in (0, 1, 5))
    assert i4[5] < i1[5]


def test_seed003_case1_through_the_estimator():
    """The same case through the autopilot's estimator (fine navigation fix of the scenario's vehicle file):
    bounded (errors < 0.2 m) but ITAE ~60-100x the paper's: navigation noise, not the law, dominates."""
    _r, m = _run("seed003-case1")
    assert m["position_max_m"] < 0.2
    assert R.seed003_itae(m)[0] > R.SEED003_TABLE4[1][0]


# ------------------------------------------------------------------------------------------------ HIL path
@pytest.mark.can
def test_seed000_hil_path_matches_inprocess(tmp_path, mcast_bus, free_tcp_port, free_udp_ports):
    """seed000-sampling cut to 60 s (through the pick-up at A') through both paths: the metrics agree within
    1 % (issue 5)."""
    from hil.run.hil_path import run_hil
    from hil.run.inprocess import run_inprocess

    sc = load_scenario("seed000-sampling")
    sc.duration_s = 60.0
    sc.text = re.sub(r"(?m)^duration_s = .*$", "duration_s = 60.0", sc.text)
    inproc = run_inprocess(sc, progress=False)
    hil = run_hil(sc, tmp_path / "hil", bus=mcast_bus, progress=False, hil_port=free_tcp_port,
                  gcs_port=free_udp_ports(1)[0])  # fmt: skip
    assert [n for _, n in hil.events] == [n for _, n in inproc.events] == ["sample picked up at A'"]
    mi = compute_metrics(inproc.arrays, inproc.events, sc.metrics.settle_band)
    mh = compute_metrics(hil.arrays, hil.events, sc.metrics.settle_band)
    assert mh["position_rmse_m"] == pytest.approx(mi["position_rmse_m"], rel=0.01)
    for d in ("x", "y", "z", "psi"):
        assert mh["dof"][d]["rmse"] == pytest.approx(mi["dof"][d]["rmse"], rel=0.01), d
    si, sh = R.seed000_metrics(inproc.arrays, inproc.events), R.seed000_metrics(hil.arrays, hil.events)
    assert sh["events"][0]["pos_max_m"] == pytest.approx(si["events"][0]["pos_max_m"], rel=0.01)


def _shortened(name: str, duration_s: float, *subs: tuple[str, str]):
    """A bundled scenario with another duration and text substitutions (vehicle paths as bundled)."""
    import tomllib
    from pathlib import Path

    import hil.scenarios.model as hs

    text = re.sub(r"(?m)^duration_s = .*$", f"duration_s = {duration_s}", load_scenario(name).text)
    for old, new in subs:
        assert old in text
        text = text.replace(old, new)
    out = hs.parse_scenario(tomllib.loads(text), f"{name}.toml", Path(str(hs.bundled_dir())))
    out.text = text
    return out


@pytest.mark.can
@pytest.mark.parametrize(
    "name,duration_s,subs",
    [
        # both ramps moved forward (depth 0-8 s, pitch 10-20 s) so the attitude set-points take part
        (
            "seed002-nominal",
            25.0,
            [
                ("at_s = 0.0, over_s = 40.0", "at_s = 0.0, over_s = 8.0"),
                ("at_s = 100.0, over_s = 40.0", "at_s = 10.0, over_s = 10.0"),
            ],
        ),
        ("seed003-case2", 20.0, []),  # 100 Hz set-points, Markov disturbances
    ],
)
def test_reference_path_hil_matches_inprocess(name, duration_s, subs, tmp_path, mcast_bus, free_tcp_port,
                                              free_udp_ports):  # fmt: skip
    """A reference path through the HIL path: the runner streams it as stamped OFFBOARD set-points over
    MAVLink; every set-point arrives before its step (late = 0) and the metrics agree with the in-process
    run within 1 % (issue 5; in practice they are identical)."""
    from hil.run.hil_path import run_hil
    from hil.run.inprocess import run_inprocess

    sc = _shortened(name, duration_s, *subs)
    inproc = run_inprocess(sc, progress=False)
    hil = run_hil(sc, tmp_path / "hil", bus=mcast_bus, progress=False, hil_port=free_tcp_port,
                  gcs_port=free_udp_ports(1)[0])  # fmt: skip
    ob = hil.info["offboard"]
    assert ob["late"] == 0 and ob["bad_value"] == 0 and ob["lost"] == 0
    assert ob["applied"] >= 2 * round(duration_s * sc.loop_rate_hz)
    mi = compute_metrics(inproc.arrays, inproc.events, sc.metrics.settle_band)
    mh = compute_metrics(hil.arrays, hil.events, sc.metrics.settle_band)
    for d in sc.metrics.dofs:
        for k in ("rmse", "itae", "max_abs"):
            assert mh["dof"][d][k] == pytest.approx(mi["dof"][d][k], rel=0.01), (d, k)
    if name == "seed002-nominal":  # the pitch set-points were followed (10 deg; L1 lags by ~4 deg at 25 s)
        assert hil.arrays["eta"][-1, 4] > 0.07
        assert hil.arrays["eta_ref"][-1, 4] == pytest.approx(0.1745, abs=1e-4)


# ------------------------------------------------------------------------------------------------ hil compare
def test_hil_compare_runs_skips_and_plots(tmp_path, capsys):
    """`hil compare` on seed002-nominal cut to 15 s: l1 and pid run, quad_pid (a multicopter controller) is
    skipped with the reason, the overlay plots and compare.json are written; an unknown name is one line."""
    from hil.commands.compare import main
    from hil.errors import UserError

    text = load_scenario("seed002-nominal").text.replace("duration_s = 200.0", "duration_s = 15.0")
    f = tmp_path / "short.toml"
    f.write_text(text)
    assert main([str(f), "--controllers", "l1,pid,quad_pid", "--out", str(tmp_path / "cmp")]) == 0
    out = capsys.readouterr().out
    assert "| l1 | ok |" in out and "| pid | ok |" in out and "quad_pid | skipped" in out
    for name in ("compare_tracking.png", "compare_errors.png", "compare.json"):
        assert (tmp_path / "cmp" / name).stat().st_size > 0
    with pytest.raises(UserError, match="unknown controller"):
        main([str(f), "--controllers", "nope"])
