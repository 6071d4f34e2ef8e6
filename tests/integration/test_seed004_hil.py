"""The seed-004 delivery through the real stack (hil.seed004_hil): vehicle_sim quad-x and the autopilot
(stsmc, STS_DIST = 1) in lockstep, mcast CAN, a pymavlink GCS uploading the checkpoints as a mission with
three DO_GRIPPER items, the paper's wind from the mission start.

What is asserted is what the stack does reliably (measured 16:37-16:53 UTC, docs/multicopter.md): the three
releases happen in flight in the mission's order (truth 9.46 -> 7.96 -> 4.50 -> 2.45 kg), the vehicle passes
the checkpoints, the autopilot's sts_mhat is finite, inside its bounds, converged within 5 % of 9.46 kg before
the first release (the hover calibration) and falls at every release; the mean relative error after each
release is bounded by the measured worst case with margin (60 %), NOT by the 5 % the in-process run meets:
in HIL the release identification is 10-40 % high after the second and third release (open, see the docs).
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from hil.seed004_hil import run_hil_delivery

pytestmark = [pytest.mark.integration, pytest.mark.can]

WORST_MEAN_ERROR = 0.60  # measured worst +38.7 % in 5 paper-wind runs (+31 % calm), with margin


@pytest.mark.timeout(150)
def test_seed004_delivery_through_the_stack(tmp_path, free_tcp_port, free_udp_port, mcast_bus):
    met = run_hil_delivery(
        tmp_path,
        "paper",
        t0_s=10.0,
        flight_s=26.0,
        bus=mcast_bus,
        hil_port=free_tcp_port,
        gcs_port=free_udp_port,
    )
    saved = json.loads((tmp_path / "hil_metrics.json").read_text())
    assert saved["releases_s"] == pytest.approx(met["releases_s"])
    d = np.load(tmp_path / "hil.npz")
    t_truth, m_truth, eta = d["t_truth"], d["m_truth"], d["eta"]
    # three releases, in flight (> 4 m up), in the vehicle file's order
    assert len(met["releases_s"]) == 3, met["releases_s"]
    steps = [float(m_truth[np.searchsorted(t_truth, t)]) for t in met["releases_s"]]
    assert steps == pytest.approx([7.96, 4.50, 2.45], abs=1e-6)
    for t in met["releases_s"]:
        assert -eta[np.searchsorted(t_truth, t), 2] > 4.0, f"release at {t:.1f} s not in flight"
    # the vehicle flew the checkpoints (paper z-up -> NED: y flips) within 0.5 m
    for x, y, z in [(1, 0, 5), (1, 1, 5), (0, 1, 5)]:
        closest = float(np.min(np.linalg.norm(eta[:, :3] - np.array([x, -y, -z]), axis=1)))
        assert closest < 0.5, f"checkpoint {(x, y, z)}: closest approach {closest:.2f} m"
    t_hat, m_hat = d["t_hat"], d["m_hat"]
    assert len(t_hat) > 200 and np.all(np.isfinite(m_hat)) and np.all((m_hat > 0.5) & (m_hat < 20.0))
    # hover calibration before the first release: within 5 % of 9.46 kg for the last second
    pre = (t_hat > met["releases_s"][0] - 1.0) & (t_hat < met["releases_s"][0])
    assert np.max(np.abs(m_hat[pre] / 9.46 - 1.0)) < 0.05
    # the estimate falls at every release (segment means strictly decreasing) ...
    bounds = [met["mission_start_s"] + 5.0, *met["releases_s"], float(t_hat[-1])]
    means = [float(np.mean(m_hat[(t_hat > a + 2.0) & (t_hat < b)])) for a, b in itertools.pairwise(bounds)]
    assert all(b < a for a, b in itertools.pairwise(means)), means
    # ... and its bias after each release stays inside the measured envelope (reported, not the 5 % goal)
    print(f"HIL mean mass errors after the releases: {[round(100 * e, 1) for e in met['mean_error']]} %")
    assert all(abs(e) < WORST_MEAN_ERROR for e in met["mean_error"]), met["mean_error"]


def test_mass_metrics_on_a_known_record():
    """Convergence and error windows of hil.seed004_hil.mass_metrics on a hand-made record: truth steps at
    1 s and 3 s; the estimate reaches 5 % of the first step 0.5 s late and never reaches the second."""
    from hil.seed004_hil import mass_metrics, release_times

    t = np.arange(0.0, 6.0, 0.01)
    truth = np.where(t < 1.0, 10.0, np.where(t < 3.0, 8.0, 4.0))
    est = np.where(t < 1.5, 10.0, np.where(t < 3.0, 8.2, 5.0))
    assert release_times(t, truth) == pytest.approx([1.0, 3.0])
    met = mass_metrics(t, est, t, truth, tol=0.05, window_after_s=0.5)
    assert met["convergence_s"][0] == pytest.approx(0.5, abs=0.02)
    assert met["convergence_s"][1] == float("inf")
    assert met["max_error"] == pytest.approx([0.025, 0.25])
    assert met["mean_error"] == pytest.approx([0.025, 0.25])


def test_delivery_mission_items_and_calm_before_the_wind():
    """CP0..CP4 as five waypoints (y flips to east) with a DO_GRIPPER release after CP1, CP2 and CP3; the
    paper's wind is calm before its t0_s (its e^(-0.5 t) term would blow up at negative times)."""
    from hil.seed004_hil import MAV_CMD_DO_GRIPPER, MAV_CMD_NAV_WAYPOINT, delivery_mission
    from vehicle_sim.wind_config import PaperWind

    items = delivery_mission([(0, 0, 5), (1, 0, 5), (1, 1, 5), (0, 1, 5), (0, 0, 5)])
    cmds = [it.command for it in items[1:]]
    wp, gr = MAV_CMD_NAV_WAYPOINT, MAV_CMD_DO_GRIPPER
    assert cmds == [wp, wp, gr, wp, gr, wp, gr, wp]
    assert [it.seq for it in items] == list(range(len(items)))
    east = [it.y for it in items if it.command == wp]
    assert east[2] < east[0] and all(it.z == 5.0 for it in items if it.command == wp)
    w = PaperWind(t0_s=10.0)
    assert np.all(w(0.0) == 0.0) and np.all(w(9.99) == 0.0)
    assert np.allclose(w(17.0), PaperWind()(7.0))
