"""Lockstep over a serial HIL link: a serial line has no connection, so the autopilot's HIL client announces
itself with a HEARTBEAT (HIL mode flag set) when it opens the port; the simulator, waiting on its first step
since before the autopilot was there, takes those bytes as a new client and re-sends that step, so the
exchange starts instead of both sides waiting. vehicle-sim and the autopilot on a 921600 pty cable,
4 sim s."""

from __future__ import annotations

import re

import pytest

from tests.serial_link import PtySerialLink

pytest.importorskip("serial")
pytestmark = [pytest.mark.integration]


def test_lockstep_starts_over_serial_and_holds_without_misses(spawn, free_udp_ports, tmp_path):
    (gcs,) = free_udp_ports(1)
    with PtySerialLink(tmp_path, 921600, names=("ttySIM", "ttyFC")) as link:
        sim = spawn(
            "-m", "vehicle_sim", "--hil", link.endpoint("a"), "--bus", "none", "--actuators", "mavlink",
            "--lockstep", "--duration", "4", name="vehicle-sim",
        )  # fmt: skip
        sim.wait_for("READY", timeout=30)
        spawn(
            "-m", "autopilot", "--hil", link.endpoint("b"), "--bus", "none", "--output", "mavlink",
            "--lockstep", "--gcs", f"udpout:127.0.0.1:{gcs}", "--params", str(tmp_path / "p.json"),
            name="autopilot",
        )  # fmt: skip
        assert sim.proc.wait(60) == 0
    out = sim.output()
    assert "board on serial:" in out
    assert "autopilot MAV_AUTOPILOT_PX4 type MAV_TYPE_SUBMARINE HIL mode on" in out
    last = [ln for ln in out.splitlines() if ln.startswith("status")][-1]
    assert re.search(r"\bt=4\.000s", last), last
    assert int(re.search(r"lockstep_answers=(\d+)", last).group(1)) >= 999  # every step of 4 s at 250 Hz
    assert "lockstep_misses=0" in last and "link=OVER-BUDGET" not in last
