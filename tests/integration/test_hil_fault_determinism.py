"""HIL-path lockstep runs with thruster and ESC faults are deterministic: the same scenario twice through the
two-process stack (hil.run.scenario_sim + the autopilot process, MAVLink HIL link over TCP, thrusters on an
mcast: CAN bus) gives bit-identical arrays and the same failsafe announcements at the same sim times.

The autopilot judges dead/stuck thrusters from decoded esc.Status rpm samples and silent ESCs from Status
arrivals; in lockstep what it sees at step k must depend on sim time only (the CAN bus is read on each
HIL_SENSOR, on its sensor time; the simulator publishes a step's Status only after the autopilot answered)."""

from __future__ import annotations

import re
import tomllib

import numpy as np
import pytest

from hil.analysis.metrics import compute_metrics
from hil.run.hil_path import run_hil
from hil.scenarios.model import parse_scenario

pytestmark = [pytest.mark.integration, pytest.mark.can]

# a dead thruster, a stuck one and a silent ESC while the vehicle dives and cruises (times after the start)
FAULTS = """
name = "fault-determinism"
vehicle = "bluerov2-heavy"
duration_s = 24.0
warmup_s = 2.0
seed = 0
[controller]
name = "pid"
[autopilot]
loop_rate_hz = 50.0
[initial]
eta = [0.0, 0.0, 0.5, 0.0, 0.0, 0.0]
[mission]
speed_m_s = 0.3
acceptance_radius_m = 0.3
waypoints = [[0.0, 0.0, 2.0], [3.0, 0.0, 2.0], [3.0, 3.0, 2.0]]
[[events]]
type = "fault"
target = "thruster"
mode = "dead"
index = 0
at_s = 8.0
[[events]]
type = "fault"
target = "esc"
mode = "silent"
index = 4
at_s = 12.0
[[events]]
type = "fault"
target = "thruster"
mode = "stuck"
index = 2
at_s = 16.0
"""

FAILSAFE_LINE = re.compile(r"autopilot: t=([0-9.]+)s (Failsafe: .*)")


def _failsafe_lines(run_dir) -> list[tuple[float, str]]:
    text = (run_dir / "autopilot.log").read_text()
    return [(float(t), what) for t, what in FAILSAFE_LINE.findall(text)]


def test_fault_scenario_twice_through_hil_is_identical(tmp_path, free_tcp_ports, free_udp_ports):
    sc = parse_scenario(tomllib.loads(FAULTS), "fault-determinism.toml")
    sc.text = FAULTS  # the HIL path hands this text to the simulator process
    tcp, udp = free_tcp_ports(2), free_udp_ports(2)
    runs, logs = [], []
    for k in range(2):  # run_hil claims a bus of its own per run: nothing of the first can reach the second
        out = tmp_path / f"run{k}"
        runs.append(run_hil(sc, out, progress=False, hil_port=tcp[k], gcs_port=udp[k]))
        logs.append(_failsafe_lines(out))
    a, b = runs
    # the faults were seen and acted on (else the check below would be vacuous)
    texts = [what for _, what in logs[0]]
    assert any("thruster 0" in s for s in texts), logs[0]
    assert any("ESC 4 lost (silent)" in s for s in texts), logs[0]
    assert logs[0] == logs[1]  # the same announcements at the same sim times
    assert [e for e in a.events] == [e for e in b.events]
    for key in ("t", "eta", "nu", "commands", "forces"):
        assert np.array_equal(a.arrays[key], b.arrays[key]), f"{key} differs between the two runs"
    ma = compute_metrics(a.arrays, a.events, sc.metrics.settle_band)
    mb = compute_metrics(b.arrays, b.events, sc.metrics.settle_band)
    assert ma["position_rmse_m"] == mb["position_rmse_m"]
    assert ma["thrust"]["total_impulse_n_s"] == mb["thrust"]["total_impulse_n_s"]
    print(f"\nfailsafe lines {logs[0]}; lockstep run wall {a.wall_s:.1f} s and {b.wall_s:.1f} s")
