"""The autopilot on a USB-CAN adapter that fails mid-run: it stays up, the CAN failsafe acts, counters show.

vehicle_sim runs its ESC nodes on a private mcast bus; the autopilot reaches that bus through python-can's
slcan interface on a pty, where the test plays a CANable-type adapter (tests/bridge/can/_slcan_adapter.py)
bridging the pty to the mcast bus, as a real adapter bridges USB to the wire. Real processes, real pty,
python-can's own slcan driver, real time. The vehicle is armed in DEPTH_HOLD with its thrust from CAN only
(--actuators can); then the adapter is unplugged (the pty's master closed: the autopilot's writes fail with
EIO, its reads with an error). Judged from outside: the autopilot process lives on and keeps its HEARTBEAT;
STATUSTEXT "Failsafe: CAN bus down ..."; HEARTBEAT mode SURFACE; NAMED_VALUE_INT CAN_TXERR > 0 and
SYS_STATUS errors_comm > 0; its status line says can=down with refused frames counted. Then the adapter is
plugged back (a new pty behind the same /dev/serial/by-id-style link): the autopilot reopens it by itself,
"Failsafe cleared: CAN bus back", the status line says can=ok with the reopen counted, and its RawCommands
reach the bus again.
"""

from __future__ import annotations

import re
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.gcs.personality import get_personality
from autopilot.types import Mode
from bridge.can import open_bus
from hil.run.stack import Stack, StackConfig
from tests.bridge.can._slcan_adapter import SlcanAdapter
from tests.integration.clients import RecordingGcs

pytestmark = [pytest.mark.integration, pytest.mark.can, pytest.mark.reliability]

PX4 = get_personality("px4")


class Gcs(RecordingGcs):
    """Keeps the STATUSTEXTs, the newest HEARTBEAT, the NAMED_VALUE_INTs and SYS_STATUS it heard."""

    def __init__(self, port: int) -> None:
        super().__init__(port)
        self.hb_count = 0
        self.named: dict[str, int] = {}
        self.errors_comm = 0
        self._beat = 0.0

    def pump(self, timeout: float = 0.1):
        if time.monotonic() - self._beat > 0.5:
            self.send_heartbeat()
            self._beat = time.monotonic()
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is None or m.get_srcSystem() != 1:
            return m
        t = m.get_type()
        if t == "STATUSTEXT":
            self.texts.add(m)
        elif t == "HEARTBEAT" and m.type == M.MAV_TYPE_SUBMARINE:
            self.hb, self.hb_count = m, self.hb_count + 1
        elif t == "NAMED_VALUE_INT":
            self.named[m.name] = m.value
        elif t == "SYS_STATUS":
            self.errors_comm = max(self.errors_comm, m.errors_comm)
        return m


def _status(out: str, key: str) -> list[str]:
    return re.findall(rf"^autopilot: t=.*\b{key}=(\S+)", out, flags=re.M)


def test_unplugged_adapter_surfaces_and_the_autopilot_stays_up(
    tmp_path, free_tcp_port, free_udp_ports, mcast_bus, reliability
):
    wire = open_bus(mcast_bus)
    adapter = SlcanAdapter(wire, link=str(tmp_path / "usb-CANable_if00"))
    spec = f"pythoncan:slcan:{adapter.path}@1M,sleep_after_open=0"
    out_port, gcs_port = free_udp_ports(2)
    cfg = StackConfig(
        hil_port=free_tcp_port,
        gcs_ports=[out_port],
        bus=mcast_bus,
        param_file=str(tmp_path / "params.json"),
        status_every=0.5,
        sim_args=["--actuators", "can"],  # thrust from RawCommands only: the adapter is the only path
        # the last --bus wins: the autopilot is on the adapter; our GCS sends to its udpin port
        autopilot_args=["--bus", spec, "--gcs", f"udpin:127.0.0.1:{gcs_port}"],
    )
    stack = Stack(cfg)
    gcs = Gcs(gcs_port)
    try:
        stack.start()
        gcs.send_heartbeat()
        gcs.wait("HEARTBEAT", 30)
        assert adapter.bitrate == 1_000_000 and adapter.is_open, adapter.commands[:5]
        deadline = time.monotonic() + 30
        while gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) != M.MAV_RESULT_ACCEPTED:
            assert time.monotonic() < deadline, f"arming refused: {gcs.texts[-3:]}"
            gcs.pump(0.5)
        cm = PX4.encode(Mode.DEPTH_HOLD)
        res = gcs.command(
            M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, (cm >> 16) & 0xFF, cm >> 24
        )
        assert res == M.MAV_RESULT_ACCEPTED
        gcs.until(lambda: gcs.mode() is Mode.DEPTH_HOLD, 10, "DEPTH_HOLD")
        # the CAN path works before the fault: the simulator takes its thrust from the adapter's RawCommands
        gcs.until(lambda: "src=can" in stack.sim.output() and adapter.to_bus > 100, 10, "RawCommands")
        assert not gcs.text("CAN bus")
        adapter.unplug()
        t_fault = time.monotonic()
        gcs.until(lambda: gcs.text("Failsafe: CAN bus down") is not None, 10, "CAN failsafe text")
        gcs.until(lambda: gcs.mode() is Mode.SURFACE, 10, "SURFACE")
        gcs.until(lambda: gcs.named.get("CAN_TXERR", 0) > 0 and gcs.errors_comm > 0, 10, "CAN counters")
        gcs.until(lambda: gcs.named.get("CAN_STATE") == 4, 5, "CAN_STATE 4 (down)")
        beats = gcs.hb_count
        gcs.until(lambda: time.monotonic() > t_fault + 4.0, 10, "4 s after the fault")
        assert stack.autopilot.alive(), stack.autopilot.output()[-2000:]
        assert gcs.hb_count >= beats + 2, "HEARTBEAT stopped after the fault"
        out = stack.autopilot.output()
        assert set(_status(out, "can")[-4:]) == {"down"}, out[
            -1500:
        ]  # and stays down (nothing to take frames)
        refused = int(_status(out, "can_txerr")[-1])
        assert refused > 0
        adapter.replug()
        sent = adapter.to_bus
        gcs.until(lambda: gcs.text("Failsafe cleared: CAN bus back") is not None, 15, "CAN failsafe cleared")
        gcs.until(lambda: adapter.to_bus > sent + 50, 5, "RawCommands through the replugged adapter")
        gcs.until(lambda: _status(stack.autopilot.output(), "can")[-1:] == ["ok"], 5, "status can=ok")
        out = stack.autopilot.output()
        assert int(_status(out, "can_reopens")[-1]) == 1, out[-800:]
        assert stack.autopilot.alive() and "Traceback" not in out
    except BaseException:
        print("--- autopilot\n" + (stack.autopilot.output()[-3000:] if stack.autopilot else ""))
        print("--- vehicle-sim\n" + (stack.sim.output()[-1500:] if stack.sim else ""))
        raise
    finally:
        gcs.close()
        stack.stop()
        adapter.close()
        wire.close()
    reliability.record(
        "CAN adapter",
        "slcan USB-CAN adapter unplugged mid-run (armed, DEPTH_HOLD)",
        "autopilot stays up; CAN failsafe: ESCs unreachable -> SURFACE; counters in telemetry and status",
        f"alive, 'Failsafe: CAN bus down', SURFACE, CAN_TXERR {gcs.named.get('CAN_TXERR')}, "
        f"errors_comm {gcs.errors_comm}, status can=down can_txerr={refused}; replugged: reopened, "
        "'Failsafe cleared: CAN bus back', can=ok",
    )
