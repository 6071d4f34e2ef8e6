"""Issue 4: a scenario through the HIL path (hil.run.scenario_sim + the autopilot process, lockstep, MAVLink
HIL
link + mcast: CAN, the runner as the GCS over MAVLink) gives the same metrics as the in-process path, and
its run folder holds a real GCS-side telemetry log."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from pymavlink import mavutil

from hil.analysis.metrics import compute_metrics
from hil.run.hil_path import run_hil
from hil.run.inprocess import run_inprocess
from hil.scenarios.model import parse_scenario

pytestmark = [pytest.mark.integration, pytest.mark.can]

SHORT = """
name = "short-leg"
vehicle = "bluerov2-heavy"
duration_s = 14.0
warmup_s = 1.0
seed = 3
[initial]
eta = [0.0, 0.0, 0.5, 0.0, 0.0, 0.0]
[mission]
speed_m_s = 0.3
waypoints = [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]]
[[events]]
type = "kick"
name = "push"
wrench_body = [0.0, 30.0, 0.0, 0.0, 0.0, 0.0]
duration_s = 0.5
trigger = { at_time_s = 8.0 }
"""


def test_hil_path_matches_inprocess(tmp_path, mcast_bus, free_tcp_port, free_udp_ports):
    sc = parse_scenario(tomllib.loads(SHORT), "short-leg.toml")
    sc.text = SHORT  # the HIL path hands this text to the simulator process
    inproc = run_inprocess(sc, progress=False)
    hil = run_hil(sc, tmp_path / "hil", bus=mcast_bus, progress=False, hil_port=free_tcp_port,
                  gcs_port=free_udp_ports(1)[0])  # fmt: skip
    assert [n for _, n in hil.events] == ["push"] == [n for _, n in inproc.events]
    assert hil.events[0][0] == pytest.approx(inproc.events[0][0], abs=1e-9)
    assert len(hil.arrays["t"]) == len(inproc.arrays["t"])
    # the same physics happened: the in-process loop mirrors the wire (float32 values, int14 commands)
    assert np.max(np.abs(hil.arrays["eta"][:, :3] - inproc.arrays["eta"][:, :3])) < 1e-3
    mi = compute_metrics(inproc.arrays, inproc.events, sc.metrics.settle_band)
    mh = compute_metrics(hil.arrays, hil.events, sc.metrics.settle_band)
    for dof in ("x", "y", "z"):
        assert mh["dof"][dof]["rmse"] == pytest.approx(mi["dof"][dof]["rmse"], rel=0.01), dof
    assert mh["position_rmse_m"] == pytest.approx(mi["position_rmse_m"], rel=0.01)
    assert mh["thrust"]["total_impulse_n_s"] == pytest.approx(mi["thrust"]["total_impulse_n_s"], rel=0.01)
    print(
        f"\nposition RMSE in-process {mi['position_rmse_m']:.5f} m, HIL {mh['position_rmse_m']:.5f} m; "
        f"speed in-process {inproc.speed:.0f}x, HIL {hil.speed:.1f}x real time"
    )
    log = mavutil.mavlink_connection(str(tmp_path / "hil" / "telemetry.tlog"))
    kinds = set()
    while (m := log.recv_match()) is not None:
        kinds.add(m.get_type())
    assert {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "MISSION_ACK", "COMMAND_ACK"} <= kinds
