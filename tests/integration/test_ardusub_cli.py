"""CI-always parts of the ArduSub wiring: clear error without a binary; json_physics's CAN bus runs no
helper process (we use our in-process mcast bus, not the dronecan package's mcast driver, whose I/O
runs in a separate process), so stopping json_physics leaves nothing behind."""

from __future__ import annotations

import os
import signal
import subprocess

import pytest

from tests.integration._hil_procs import HIL, children_of

pytestmark = pytest.mark.integration


def test_hil_up_ardusub_without_binary_is_one_clear_line(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "ARDUSUB_BIN"}
    r = subprocess.run([HIL, "up", "--autopilot", "ardusub-sitl"], capture_output=True, text=True, env=env,
                       timeout=60)  # fmt: skip
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "ARDUSUB_BIN" in err[0] and "--ardusub" in err[0], r.stderr
    bad = tmp_path / "ardusub"
    bad.write_text("")
    r = subprocess.run([HIL, "up", "--autopilot", "ardusub-sitl", "--ardusub", str(bad)], capture_output=True,
                       text=True, env=env, timeout=60)  # fmt: skip
    assert r.returncode == 2 and "not an executable" in r.stderr


@pytest.mark.can
def test_json_sim_on_a_can_bus_has_no_io_subprocess_and_stops_clean(spawn, free_udp_port, mcast_bus):
    p = spawn("-m", "vehicle_sim.json_physics", "--port", str(free_udp_port), "--bus", mcast_bus,
              "--status-every", "0", name="json-sim")  # fmt: skip
    p.wait_for("json-sim: READY", timeout=90)
    assert "ESC nodes for t1" in p.output()
    assert children_of(p.pid) == [], "json_physics started a helper process (dronecan mcast I/O?)"
    p.signal(signal.SIGTERM)
    p.wait_for("json-sim: stopped", timeout=20)
    assert p.proc.wait(20) == 0
