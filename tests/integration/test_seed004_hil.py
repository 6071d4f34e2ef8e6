"""The seed-004 delivery through the real stack (hil.papers.seed004_hil): vehicle_sim quad-x and the autopilot
(stsmc) in lockstep, mcast CAN, a pymavlink GCS uploading the checkpoints as a mission with three DO_GRIPPER
items, calm air or the paper's wind from the mission start.

Asserted (issue 6's acceptance, through the stack): the mass estimate sts_mhat is within 5 % of the truth
mass within 2 s after each release and stays there until the next one (hil.papers.seed004_hil.mass_metrics
convergence < 2 s), in calm air and in the paper's wind with the disturbance observer (STS_DIST = 1); in calm
air the adaptive controller's truth altitude RMSE is below half the non-adaptive one's (STS_ADAPT = 0 with
the take-off mass 9.46 kg, STS_DIST = 0: the paper's Fig. 3 red curve). Measured 18:50-19:00 UTC (load 1-2):
convergence 0.42-0.45 / 1.22-1.30 / 0.75-0.78 s, worst error after 2 s 0.6-1.8 %; altitude RMSE 0.08 m
adaptive against 0.43 m without adaptation (docs/multicopter.md).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil.papers.seed004_hil import run_hil_delivery

pytestmark = [pytest.mark.integration, pytest.mark.can]

TOL, WITHIN_S = 0.05, 2.0  # issue 6: within 5 % of the true mass within 2 s after each release


def _fly(tmp_path, wind, gains, ports, bus, flight_s=26.0):
    tcp, udp = ports
    return run_hil_delivery(
        tmp_path, wind, t0_s=10.0, flight_s=flight_s, gains=gains, bus=bus, hil_port=tcp, gcs_port=udp
    )


def _assert_delivery_flown(tmp_path, met):
    """Three releases in flight in the file's order, the checkpoints passed, sts_mhat finite and bounded."""
    saved = json.loads((tmp_path / "hil_metrics.json").read_text())
    assert saved["releases_s"] == pytest.approx(met["releases_s"])
    d = np.load(tmp_path / "hil.npz")
    t_truth, m_truth, eta = d["t_truth"], d["m_truth"], d["eta"]
    assert len(met["releases_s"]) == 3, met["releases_s"]
    steps = [float(m_truth[np.searchsorted(t_truth, t)]) for t in met["releases_s"]]
    assert steps == pytest.approx([7.96, 4.50, 2.45], abs=1e-6)
    for t in met["releases_s"]:
        assert -eta[np.searchsorted(t_truth, t), 2] > 4.0, f"release at {t:.1f} s not in flight"
    for x, y, z in [(1, 0, 5), (1, 1, 5), (0, 1, 5)]:  # paper z-up -> NED: y flips
        closest = float(np.min(np.linalg.norm(eta[:, :3] - np.array([x, -y, -z]), axis=1)))
        assert closest < 0.5, f"checkpoint {(x, y, z)}: closest approach {closest:.2f} m"
    t_hat, m_hat = d["t_hat"], d["m_hat"]
    assert len(t_hat) > 200 and np.all(np.isfinite(m_hat)) and np.all((m_hat > 0.5) & (m_hat < 20.0))
    # hover calibration before the first release: within 5 % of 9.46 kg for the last second
    pre = (t_hat > met["releases_s"][0] - 1.0) & (t_hat < met["releases_s"][0])
    assert np.max(np.abs(m_hat[pre] / 9.46 - 1.0)) < TOL


def _assert_mass_within_5_percent_within_2_s(met):
    pct = lambda xs: [round(100 * e, 1) for e in xs]  # noqa: E731
    print(
        f"HIL {met['wind']}: convergence {[round(c, 2) for c in met['convergence_s']]} s, max error after "
        f"2 s {pct(met['max_error'])} %, mean {pct(met['mean_error'])} %"
    )
    assert all(c < WITHIN_S for c in met["convergence_s"]), met["convergence_s"]
    assert all(e < TOL for e in met["max_error"]), met["max_error"]


@pytest.mark.slow  # a real-time HIL delivery flight: ~35 s
@pytest.mark.timeout(420)
def test_seed004_calm_mass_within_5_percent_in_2_s_and_adaptive_beats_fixed(
    tmp_path, free_tcp_ports, free_udp_ports, mcast_bus
):
    tcp, udp = free_tcp_ports(2), free_udp_ports(2)
    adaptive = _fly(tmp_path / "adaptive", "none", {"STS_DIST": 1.0}, (tcp[0], udp[0]), mcast_bus)
    _assert_delivery_flown(tmp_path / "adaptive", adaptive)
    _assert_mass_within_5_percent_within_2_s(adaptive)
    # the same flight without adaptation (m_hat held at the take-off mass; the paper's red curve). It may
    # not finish the mission (it cannot hold the 0.3 m acceptance radius in z after a release): RMSE over
    # the same recorded time
    fixed = _fly(
        tmp_path / "fixed",
        "none",
        {"STS_ADAPT": 0.0, "STS_M0": 9.46, "STS_DIST": 0.0},
        (tcp[1], udp[1]),
        mcast_bus,
    )
    a, f = adaptive["rmse"], fixed["rmse"]
    print(f"HIL calm altitude RMSE: adaptive {a['z']:.3f} m, adaptation off {f['z']:.3f} m")
    assert a["z"] < 0.5 * f["z"], (a, f)
    assert a["xy_path"] < 0.1, a  # and the horizontal path is held while adapting


@pytest.mark.slow  # a real-time HIL delivery flight: ~20 s
@pytest.mark.timeout(240)
def test_seed004_paper_wind_mass_within_5_percent_in_2_s(tmp_path, free_tcp_port, free_udp_port, mcast_bus):
    met = _fly(tmp_path, "paper", {"STS_DIST": 1.0}, (free_tcp_port, free_udp_port), mcast_bus)
    _assert_delivery_flown(tmp_path, met)
    _assert_mass_within_5_percent_within_2_s(met)


def test_mass_metrics_on_a_known_record():
    """Convergence and error windows of hil.papers.seed004_hil.mass_metrics on a hand-made record: truth
    steps at
    1 s and 3 s; the estimate reaches 5 % of the first step 0.5 s late and never reaches the second."""
    from hil.papers.seed004_hil import mass_metrics, release_times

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
    from hil.papers.seed004_hil import MAV_CMD_DO_GRIPPER, MAV_CMD_NAV_WAYPOINT, delivery_mission
    from vehicle_sim.physics.wind import PaperWind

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
