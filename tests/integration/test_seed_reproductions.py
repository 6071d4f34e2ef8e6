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


# Seed 002 and seed 003: tests/integration/test_seed002_reproductions.py, test_seed003_reproductions.py.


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
