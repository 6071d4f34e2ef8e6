"""hil.hardware.can_nodes: DroneCAN nodes heard on a bus against the vehicle's ESCs.

The judging is checked on NodeStatus entries built here; the listening on an mcast bus with our ESC nodes
in a child process (`python -m vehicle_sim.faces.esc_nodes run`, as tests/integration/test_esc_can.py
starts them), one of the vehicle's eight left out.
"""

from __future__ import annotations

from collections import Counter

import pytest

from bridge.dronecan.port import NodeEntry
from hil.hardware.can_nodes import check_can_nodes, expected_escs, judge
from hil.hardware.check import FAIL, OK, WARN

STARTUP_S = 60.0  # a child's python + dronecan imports: ~1 s here; the bound only catches a hung child


def _entry(nid, health=0):
    return NodeEntry(nid, health, 0, 12, 0, 0.0)


def test_judging_nodes():
    expected = {20: 0, 21: 1, 22: 2}
    nodes = {20: _entry(20), 21: _entry(21, health=1), 22: _entry(22, health=2), 10: _entry(10)}
    esc = Counter({(20, 0): 60, (21, 1): 60, (22, 2): 6})
    got = {c.name: c for c in judge(nodes, esc, 3.0, expected, "toy")}
    assert (
        got["CAN node 20 (ESC 0)"].level == OK and "esc.Status[0] 20.0 Hz" in got["CAN node 20 (ESC 0)"].text
    )
    assert got["CAN node 21 (ESC 1)"].level == WARN  # health WARNING
    assert got["CAN node 22 (ESC 2)"].level == FAIL  # health ERROR (and 2 Hz)
    assert got["CAN node 10 (node)"].level == OK  # the autopilot, say: no esc.Status, not expected
    assert got["CAN ESC nodes"].level == OK and got["CAN ESC nodes"].text.startswith("3/3 of toy")
    slow = {c.name: c for c in judge({20: _entry(20)}, Counter({(20, 0): 6}), 3.0, {20: 0}, "toy")}
    assert slow["CAN node 20 (ESC 0)"].level == WARN  # 2 Hz < 5 Hz
    mute = {c.name: c for c in judge({20: _entry(20)}, Counter(), 3.0, {20: 0}, "toy")}
    assert mute["CAN node 20 (ESC 0)"].level == FAIL and "no esc.Status" in mute["CAN node 20 (ESC 0)"].text


def test_expected_escs_come_from_the_vehicle_file():
    assert expected_escs("bluerov2-heavy") == {20 + i: i for i in range(8)}
    assert expected_escs(None) == {}


def test_bad_input_is_one_line():
    (c,) = check_can_nodes("nosuch:0", 0.1, "bluerov2-heavy")
    assert c.level == FAIL and c.name == "CAN bus nosuch:0" and c.text.startswith("cannot open")
    (c,) = check_can_nodes("mcast:1", 0.1, "no-such-vehicle")
    assert c.level == FAIL and c.name == "vehicle no-such-vehicle"


@pytest.mark.integration
@pytest.mark.can
def test_esc_nodes_on_mcast_one_missing(spawn, mcast_bus):
    escs = ",".join(f"{i}:{20 + i}" for i in range(8) if i != 5)
    bank = spawn("-m", "vehicle_sim.faces.esc_nodes", "run", "--bus", mcast_bus, "--escs", escs,
                 "--duration", "60", name="esc-bank")  # fmt: skip
    bank.wait_for("ESC bank ready", timeout=STARTUP_S)
    got = {c.name: c for c in check_can_nodes(mcast_bus, 2.5, "bluerov2-heavy")}
    assert got[f"CAN bus {mcast_bus}"].level == OK
    for i in (0, 1, 2, 3, 4, 6, 7):
        c = got[f"CAN node {20 + i} (ESC {i})"]
        assert c.level == OK and "health OK, mode OPERATIONAL" in c.text and f"esc.Status[{i}]" in c.text, c
    summary = got["CAN ESC nodes"]
    assert (
        summary.level == FAIL
        and "7/8 of bluerov2-heavy" in summary.text
        and "node 25 (ESC 5)" in summary.text
    )
    assert "CAN node 25 (ESC 5)" not in got
