"""Reconnect rules of a serial HIL link (issues 16/17): a USB serial device that disappears and comes back is
reopened and counted on either side. vehicle-sim and the autopilot on a 921600 pty cable in real time; the
board's end is pulled for a second (the autopilot reads end of file, closes, retries until the device is
back, counts a reconnect), then the simulator's end (it says "device lost", reopens it, says "device back",
connects=2), and the controls flow again after each."""

from __future__ import annotations

import json
import re
import time

import pytest

from tests.serial_link import PtySerialLink

pytest.importorskip("serial")
pytestmark = [pytest.mark.integration]


def _controls_ok(sim) -> int:
    found = re.findall(r"controls_ok=(\d+)", sim.output())
    return int(found[-1]) if found else 0


def _wait_controls_grow(sim, timeout: float = 8.0) -> None:
    before = _controls_ok(sim)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        time.sleep(0.5)
        if _controls_ok(sim) > before + 20:  # 50 Hz answers: a second's worth after the next status line
            return
    raise AssertionError(f"controls stopped at {before}: {sim.output()[-1500:]}")


def test_either_end_unplugged_and_back_is_reopened_and_counted(spawn, free_udp_ports, tmp_path):
    (gcs,) = free_udp_ports(1)
    stats = tmp_path / "ap.json"
    with PtySerialLink(tmp_path, 921600, names=("ttySIM", "ttyFC")) as link:
        sim = spawn(
            "-m", "vehicle_sim", "--hil", link.endpoint("a"), "--bus", "none", "--actuators", "mavlink",
            "--status-every", "0.5", name="vehicle-sim",
        )  # fmt: skip
        sim.wait_for("READY", timeout=30)
        ap = spawn(
            "-m", "autopilot", "--hil", link.endpoint("b"), "--bus", "none", "--output", "mavlink",
            "--gcs", f"udpout:127.0.0.1:{gcs}", "--params", str(tmp_path / "p.json"),
            "--stats-file", str(stats), name="autopilot",
        )  # fmt: skip
        ap.wait_for("READY", timeout=30)
        _wait_controls_grow(sim)

        link.unplug("b")  # the flight controller's USB cable
        time.sleep(1.0)
        link.replug("b")
        _wait_controls_grow(sim)
        time.sleep(1.2)  # the stats file is rewritten every second
        assert json.loads(stats.read_text())["hil_reconnects"] >= 1

        link.unplug("a")  # the simulator's end
        sim.wait_for("device lost", timeout=5)
        time.sleep(0.5)
        link.replug("a")
        sim.wait_for("device back (open #2)", timeout=5)
        _wait_controls_grow(sim)
        ap.stop()
        assert sim.stop(timeout=10) == 0
    last = [ln for ln in sim.output().splitlines() if ln.startswith("status")][-1]
    assert "connects=2" in last
