"""`hil doctor --hardware` as a process: a board stream on a pty (tests/hil/hardware/fake_board.py) and our
ESC nodes on an mcast bus (a child process) give all-ok lines and exit 0; missing devices give fail lines,
exit 1 and no traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.hil.hardware.fake_board import FakeBoard

pytestmark = [pytest.mark.integration, pytest.mark.can]
ROOT = Path(__file__).resolve().parents[3]
STARTUP_S = 60.0  # a child's python + dronecan imports: ~1 s here; the bound only catches a hung child


def _doctor(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    return subprocess.run(
        [sys.executable, "-m", "hil", "doctor", *args], env=env, capture_output=True, text=True, timeout=120
    )


def test_board_and_esc_nodes_all_ok(spawn, mcast_bus):
    escs = ",".join(f"{i}:{20 + i}" for i in range(8))
    bank = spawn("-m", "vehicle_sim.faces.esc_nodes", "run", "--bus", mcast_bus, "--escs", escs,
                 "--duration", "60", name="esc-bank")  # fmt: skip
    board = FakeBoard({"SCALED_IMU2": 4.0})
    board.start()
    try:
        bank.wait_for("ESC bank ready", timeout=STARTUP_S)
        r = _doctor("--board", board.link(), "--rate-window", "2", "--can", mcast_bus, "--can-listen", "2.5")
    finally:
        board.stop()
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout
    assert (
        f"ok    board                      {board.link()}: HEARTBEAT" in out
        and "HEARTBEAT from ArduPilot SUBMARINE" in out
    )
    for stream in ("SCALED_IMU2", "SCALED_PRESSURE2", "ATTITUDE", "SYSTEM_TIME"):
        assert f"ok    stream {stream}" in out, out
    assert f"ok    serial {board.path}" in out and "free, read/write ok" in out
    assert "ok    CAN ESC nodes              8/8 of bluerov2-heavy heard" in out, out
    assert out.rstrip().endswith("hil doctor: no check failed")


def test_missing_devices_fail_without_a_traceback():
    r = _doctor("--board", "serial:/dev/ttyACM99:115200", "--board-timeout", "1", "--can", "socketcan:can9",
                "--can-listen", "0.5")  # fmt: skip
    assert r.returncode == 1, r.stdout + r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    out = r.stdout
    assert "fail  serial /dev/ttyACM99" in out and "no such device" in out
    assert "fail  board                      serial:/dev/ttyACM99:115200: cannot open" in out
    assert "fail  CAN can9" in out and "no such interface" in out
    assert "fail  CAN bus socketcan:can9" in out
    assert "check(s) failed" in out.splitlines()[-1]


def test_bad_arguments_are_one_line():
    r = _doctor("--board", "ttyACM0")
    assert r.returncode == 1 and "bad endpoint 'ttyACM0'" in r.stdout and "Traceback" not in r.stderr
    r = _doctor("--hardware", "--can-listen", "-1")
    assert r.returncode == 2 and "Traceback" not in r.stderr
