"""ESC nodes over a real CAN bus between two processes: the ESC bank runs in a child process
(`python -m vehicle_sim.faces.esc_nodes run`), this test process is the autopilot side (bridge.dronecan.port).

Parametrized over mcast (here) and socketcan:vcan0 (skipped with the reason when the kernel has no vcan0;
runs in the vcan VM of CI).
"""

from __future__ import annotations

import os
import sys
import time

import pytest

from bridge.can import socketcan_available
from bridge.can.mcast import claim_bus
from bridge.dronecan.port import DroneCanPort, EscStatusListener, NodeMonitor, RawCommandPublisher
from hil.run.process import ManagedProcess

pytestmark = [pytest.mark.integration, pytest.mark.can]

RPM_PER_CMD = 3000.0
# Start-up of a child process (python + dronecan imports): a second here, up to a minute or more in the TCG
# vcan VM on a loaded machine (HIL_VCAN_VM=1 there), where the deadline only catches a hung child.
# Child lifetimes (s after ready) are upper bounds (teardown stops the children): longer in the VM too.
IN_VM = bool(os.environ.get("HIL_VCAN_VM"))
STARTUP_S = 180.0 if IN_VM else 60.0
BANK_LIFETIME_S = 360.0 if IN_VM else 180.0  # the bank serves three tests
CLIENT_LIFETIME_S = 40.0 if IN_VM else 20.0


@pytest.fixture(scope="module", params=["mcast", pytest.param("socketcan:vcan0", marks=pytest.mark.vcan)])
def bank_bus(request):
    """The bus of the module's ESC bank process: a claimed mcast bus, or socketcan:vcan0 (skipped with the
    reason where the kernel has no vcan0)."""
    if request.param == "mcast":
        with claim_bus() as claim:
            yield claim.spec
        return
    ok, reason = socketcan_available(request.param.partition(":")[2])
    if not ok:
        pytest.skip(reason)
    yield request.param


@pytest.fixture(scope="module")
def esc_bank_process(bank_bus):
    """One ESC bank child per bus for the three tests that talk to it: each drives it from its own state (no
    test relies on what an earlier one left), and a start costs a second here but ~50 s in the vcan VM."""
    p = ManagedProcess(
        [
            sys.executable,
            "-m",
            "vehicle_sim.faces.esc_nodes",
            "run",
            "--bus",
            bank_bus,
            "--escs",
            "0:10,1:11",
            "--rpm-per-cmd",
            str(RPM_PER_CMD),
            "--timeout",
            "0.5",
            "--duration",
            str(BANK_LIFETIME_S),
        ],
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        name="esc-bank",
    )
    try:
        p.wait_for("ESC bank ready", timeout=STARTUP_S)
        yield p
    finally:
        p.stop()


@pytest.fixture
def autopilot(bank_bus):
    port = DroneCanPort(bank_bus, node_id=100, name="org.hilstack.test-autopilot")
    pub, status, mon = RawCommandPublisher(port), EscStatusListener(port), NodeMonitor(port)
    yield port, pub, status, mon
    port.close()


def _drive(port, pub, cmds, until, timeout_s=15.0, rate_hz=50.0):
    """Publish `cmds` (None: stay silent) at rate_hz while polling, until until() is true; returns it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cmds is not None:
            pub.publish(cmds)
        port.poll(time.monotonic())
        if until():
            return True
        port.bus.wait(1.0 / rate_hz)
    return False


def _rpm(status, i):
    s = status.get(i)
    return None if s is None else s.rpm


def test_rpm_follows_raw_command_from_other_process(esc_bank_process, autopilot):
    port, pub, status, _ = autopilot
    for cmds in ([0.5, -0.25], [0.8, 0.1], [-1.0, 1.0]):
        want = [round(RPM_PER_CMD * round(c * 8191) / 8191) for c in cmds]
        ok = _drive(
            port,
            pub,
            cmds,
            lambda w=want: all(
                r is not None and abs(r - x) <= 1 for r, x in zip((_rpm(status, 0), _rpm(status, 1)), w)
            ),
        )
        assert ok, (
            f"rpm {(_rpm(status, 0), _rpm(status, 1))} never followed {cmds} -> {want}\n"
            f"{esc_bank_process.output()[-2000:]}"
        )
    assert status.get(0).node_id == 10 and status.get(1).node_id == 11
    assert status.get(0).voltage == pytest.approx(16.0, abs=0.05)


def test_silence_zeroes_thrust_after_timeout(esc_bank_process, autopilot):
    port, pub, status, _ = autopilot
    assert _drive(
        port, pub, [0.6, 0.6], lambda: (_rpm(status, 0) or 0) > 1000 and (_rpm(status, 1) or 0) > 1000
    )
    assert _drive(port, pub, None, lambda: _rpm(status, 0) == 0 and _rpm(status, 1) == 0, timeout_s=5.0), (
        f"rpm stayed {(_rpm(status, 0), _rpm(status, 1))} after commands stopped"
    )
    # commands resume after the timeout
    assert _drive(
        port, pub, [0.3, -0.3], lambda: (_rpm(status, 0) or 0) > 500 and (_rpm(status, 1) or 0) < -500
    )


def test_esc_nodes_show_in_monitor_with_node_info(esc_bank_process, autopilot):
    port, pub, _status, mon = autopilot
    ok = _drive(
        port, pub, None, lambda: all(mon.nodes.get(n) is not None and mon.nodes[n].name for n in (10, 11))
    )
    assert ok, f"monitor saw {mon.names()}"
    e = mon.nodes[10]
    assert e.name == "org.hilstack.esc0" and mon.nodes[11].name == "org.hilstack.esc1"
    assert e.mode == 0 and e.health == 0  # OPERATIONAL, OK
    assert e.sw_version is not None


def test_client_process_drives_in_process_bank(spawn, can_spec):
    """The other way round: the bank lives here (lockstep style, wait_raw_commands), the client is a child."""
    from vehicle_sim.faces.esc_nodes import EscBank

    bank = EscBank(can_spec, [(0, 20, "org.hilstack.esc0"), (1, 21, "org.hilstack.esc1")])
    try:
        client = spawn(
            "-m",
            "bridge.can.tools",
            "esc",
            "--bus",
            can_spec,
            "--cmd",
            "0.5,-0.5",
            "--duration",
            str(CLIENT_LIFETIME_S),
            name="esc-client",
        )
        client.wait_for("esc client on", timeout=STARTUP_S)
        assert bank.wait_raw_commands(1, timeout_s=10.0), "no RawCommand arrived from the client process"
        deadline = time.monotonic() + 10.0
        # poll until the client saw both ESCs' new rpm (the bank staggers the ESCs' Status over the period)
        while time.monotonic() < deadline and not (
            "esc=1 node=21 rpm=-1500" in (out := client.output()) and "esc=0 node=20 rpm=1500" in out
        ):
            now = time.monotonic()
            bank.poll(now)
            for k, c in enumerate(bank.commands()):
                bank.set_telemetry(k, RPM_PER_CMD * c, 16.0, 1.0, 300.0, 50.0 * abs(c))
            bank.wait_raw_commands(bank.raw_command_count + 1, timeout_s=0.05)
        client.wait_for("status esc=1 node=21 rpm=-1500", timeout=1)
        client.wait_for("status esc=0 node=20 rpm=1500", timeout=1)
        assert bank.counters["bad_frames"] == 0 and bank.counters["raw_commands"] >= 1
    finally:
        bank.close()
