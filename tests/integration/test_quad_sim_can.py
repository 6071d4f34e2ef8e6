"""The quadrotor in the real simulator process (`python -m vehicle_sim --vehicle quad-x`): this test is a
DroneCAN node on the mcast bus that drives the four ESCs with esc.RawCommand and the gripper with
actuator.ArrayCommand, and checks the rpm in esc.Status, the release count in actuator.Status, the refusal
of a fourth release and the mass in the simulator's truth log. HIL link open but unused (--actuators can).
"""

from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest

from bridge.dronecan.port import DroneCanPort, EscStatusListener, RawCommandPublisher
from vehicle_sim.faces.gripper_node import ACTUATOR_STATUS, ARRAY_COMMAND, COMMAND_TYPE_UNITLESS
from vehicle_sim.records.truth_log import load_truth_log

pytestmark = [pytest.mark.integration, pytest.mark.can]

OMEGA_MAX = 1000.0  # rad/s, quad-x.toml
CMD = 0.3  # 18 N total: below even the bare 24 N weight (2.45 kg), the quad stays on the ground


def _array_command(value: float):
    import dronecan

    c = dronecan.uavcan.equipment.actuator.Command(
        actuator_id=0, command_type=COMMAND_TYPE_UNITLESS, command_value=value
    )
    return ARRAY_COMMAND(commands=[c])


def test_quad_sim_rpm_release_and_truth_log(spawn, mcast_bus, free_tcp_port, tmp_path):
    log = tmp_path / "truth.npz"
    sim = spawn(
        "-m", "vehicle_sim", "--vehicle", "quad-x", "--bus", mcast_bus, "--hil", f"tcp:{free_tcp_port}",
        "--actuators", "can", "--duration", "120", "--truth-log", str(log), name="quad-sim",
    )  # fmt: skip
    sim.wait_for("READY", timeout=90)
    assert "gripper node30" in sim.output() and "node20" in sim.output() and "node23" in sim.output()

    port = DroneCanPort(mcast_bus, node_id=100, name="org.hilstack.test-quad")
    pub, esc = RawCommandPublisher(port), EscStatusListener(port)
    grip: dict[str, float] = {}
    port.subscribe(
        ACTUATOR_STATUS, lambda tr, now: grip.update(pos=float(tr.payload.position), n=grip.get("n", 0) + 1)
    )

    def drive(until, timeout_s=30.0, grip_value: float | None = None) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            pub.publish([CMD] * 4)
            if grip_value is not None:
                port.broadcast(_array_command(grip_value))
            port.poll(time.monotonic())
            if until():
                return True
            port.bus.wait(0.02)
        return False

    try:
        rpm_want = CMD * OMEGA_MAX * 60.0 / (2.0 * math.pi)  # 2865 rpm after the 0.02 s motor lag
        ok = drive(
            lambda: all(
                (s := esc.get(i)) is not None and abs(s.rpm - rpm_want) < 0.02 * rpm_want for i in range(4)
            )
        )
        assert ok, f"rpm never reached {rpm_want:.0f}: {[esc.get(i) for i in range(4)]}"
        assert {esc.get(i).node_id for i in range(4)} == {20, 21, 22, 23}
        assert drive(lambda: grip.get("n", 0) > 0, grip_value=0.0) and grip["pos"] == 0.0
        for k in (1, 2, 3):  # three edges, each 0 -> 1 -> 0
            assert drive(lambda k=k: grip.get("pos") == float(k), grip_value=1.0), f"release {k}: {grip}"
            t_hold = time.monotonic() + 0.3  # holding 1.0 releases nothing more
            drive(lambda t_hold=t_hold: time.monotonic() > t_hold, grip_value=1.0)
            assert grip["pos"] == float(k)
            drive(lambda: False, timeout_s=0.2, grip_value=0.0)
        drive(lambda: False, timeout_s=0.3, grip_value=1.0)  # a fourth: nothing left
        sim.wait_for("release refused", timeout=30)
        assert grip["pos"] == 3.0
        time.sleep(0.3)
    finally:
        port.close()
    sim.signal(signal.SIGTERM)
    sim.wait_for("stopped", timeout=30)
    assert sim.proc.wait(10) == 0
    tl = load_truth_log(log)
    masses = [float(m) for m in np.unique(np.round(tl["mass_kg"], 3))]
    assert sorted(masses, reverse=True) == [9.46, 7.96, 4.5, 2.45]
    assert np.all(np.diff(tl["mass_kg"]) <= 1e-12), "mass only ever drops"
    # on the ground all along (thrust < weight): no sinking through, no lift-off
    z = tl["eta"][:, 2]
    assert np.all(z > 0.0) and np.all(z < 0.01), (z.min(), z.max())
    # the rotor thrust of the truth log follows the rpm: kT (c w_max)^2 = 4.5 N per rotor
    assert np.allclose(tl["thruster_forces"][-1], 5e-5 * (CMD * OMEGA_MAX) ** 2, rtol=0.02)
