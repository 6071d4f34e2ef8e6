"""Link faults with the real processes: a pymavlink GCS talks to the real autopilot (vehicle-sim behind it)
through hil.devtools.relay.UdpRelay with 20 % loss, delay, jitter and 20 % reordering each way, and still
arms and
disarms (commands acked after retries); then the simulator is killed (SIGKILL) and restarted on the same HIL
port, and the autopilot reconnects on its own: the new simulator counts its HIL_ACTUATOR_CONTROLS and the
GCS keeps getting telemetry through the lossy link. And the HIL link itself on UDP through a lossy,
reordering relay (real time)."""

from __future__ import annotations

import os
import re
import signal
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as M

from hil.devtools.relay import ImpairmentConfig, UdpRelay
from hil.run.stack import Stack, StackConfig
from tests.integration.test_sim_faults import recorder

pytestmark = [pytest.mark.integration, pytest.mark.can, pytest.mark.reliability]

LOSSY = ImpairmentConfig(loss=0.2, delay=0.02, jitter=0.01, reorder=0.2)


def retry(conn, send, mtype: str, cond, tries: int = 30, wait: float = 0.3):
    """Send, wait up to `wait` s for a matching answer, repeat (as every GCS does); the answer and the number
    of sends, or (None, tries)."""
    for k in range(tries):
        send()
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline:
            m = conn.recv_match(type=mtype, blocking=True, timeout=0.05)
            if m is not None and cond(m):
                return m, k + 1
    return None, tries


def arm(conn, value: int):
    return retry(
        conn,
        lambda: conn.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, value, 0, 0, 0, 0, 0, 0),
        "COMMAND_ACK",
        lambda m: m.command == M.MAV_CMD_COMPONENT_ARM_DISARM,
    )


def sim_counter(text: str, name: str) -> list[int]:
    return [int(x) for x in re.findall(rf"\b{name}=(\d+)", text)]


def test_gcs_through_lossy_reordering_relay_and_simulator_restart(
    tmp_path, free_tcp_port, free_udp_ports, mcast_bus, request
):
    record = recorder(request)
    gcs_port = free_udp_ports(1)[0]
    relay = UdpRelay(0, ("127.0.0.1", gcs_port), up=LOSSY, down=LOSSY, seed=11).start()
    cfg = StackConfig(
        hil_port=free_tcp_port,
        gcs_ports=[],
        bus=mcast_bus,
        lockstep=False,
        param_file=str(tmp_path / "params.json"),
        status_every=0.5,
        autopilot_args=["--gcs", f"udpin:127.0.0.1:{gcs_port}"],
    )
    os.environ["MAVLINK20"] = "1"
    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{relay.port}", source_system=255, source_component=190, dialect="ardupilotmega"
    )
    hb = lambda: conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # noqa: E731
    bit = M.MAV_SYS_STATUS_PREARM_CHECK
    try:
        with Stack(cfg) as stack:
            prearm = lambda m: m.onboard_control_sensors_health & bit  # noqa: E731
            ready, _ = retry(conn, hb, "SYS_STATUS", prearm, 60, 0.5)
            assert ready is not None, stack.autopilot.output()[-2000:]
            sends = []
            for _ in range(10):  # 20 commands: with 20 % loss each way about a third need a resend
                for value in (1, 0):
                    ack, n = arm(conn, value)
                    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, (value, sends)
                    sends.append(n)
            flag = M.MAV_MODE_FLAG_SAFETY_ARMED
            ack, _ = arm(conn, 1)
            assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
            armed, _ = retry(conn, hb, "HEARTBEAT", lambda m: m.get_srcSystem() == 1 and m.base_mode & flag)
            assert armed is not None
            ack, _ = arm(conn, 0)
            assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
            up, down = relay.up.stats, relay.down.stats
            print(f"lossy GCS link: up {up}, down {down}; 20 arm/disarm commands took {sum(sends)} sends")
            assert up.dropped > 0 and down.dropped > 0 and up.reordered > 0 and down.reordered > 0
            assert sum(sends) > len(sends)  # some commands (or their acks) were lost and resent
            record(
                "link",
                "GCS link 20 % loss + 20 % reorder + 20+-10 ms delay, each way",
                "commands acked after retries",
                f"20 arm/disarm all ACCEPTED in {sum(sends)} sends; {down.dropped}/{down.received} "
                f"down and {up.dropped}/{up.received} up dropped",
            )

            # kill -9 the simulator, start a new one on the same port: the autopilot reconnects by itself
            old = stack.sim
            old.signal(signal.SIGKILL)
            old.stop()
            assert not old.alive()
            stack.start_sim(timeout=60)
            line = stack.sim.wait_for("connected=yes", timeout=30)
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                ok = sim_counter(stack.sim.output(), "controls_ok")
                if len(ok) >= 2 and ok[-1] > ok[-2] > 0:
                    break
                time.sleep(0.2)
            else:
                raise AssertionError(f"the autopilot never answered the new simulator:\n{stack.sim.output()}")
            assert stack.autopilot.alive() and "connected=yes" in line
            later, _ = retry(conn, hb, "ATTITUDE", lambda m: True)
            assert later is not None  # telemetry still flows to the GCS through the lossy link
            record(
                "link",
                "simulator killed (SIGKILL) and restarted",
                "autopilot reconnects to the HIL link",
                f"new simulator counts controls_ok {ok[-2]} -> {ok[-1]}; GCS telemetry continues",
            )
    finally:
        conn.close()
        relay.stop()


def test_hil_link_over_lossy_reordering_udp(tmp_path, free_udp_ports, mcast_bus, request):
    """The HIL link on UDP (vehicle-sim --hil udp:) through the relay with 10 % loss, 5+-2 ms delay and 10 %
    reordering each way, real time: both processes keep running, the autopilot keeps answering (the sim counts
    its HIL_ACTUATOR_CONTROLS and its RawCommands on CAN) and nothing is rejected as malformed."""
    from hil.run.process import ManagedProcess

    record = recorder(request)
    hil_port, gcs_port = free_udp_ports(2)
    lossy = ImpairmentConfig(loss=0.1, delay=0.005, jitter=0.002, reorder=0.1)
    relay = UdpRelay(0, ("127.0.0.1", hil_port), up=lossy, down=lossy, seed=3).start()
    cfg = StackConfig(bus=mcast_bus, gcs_ports=[], param_file=str(tmp_path / "params.json"), status_every=0.5)
    sim_argv = [*cfg.sim_argv(), "--hil", f"udp:{hil_port}", "--status-every", "0.5"]
    ap_argv = [
        *cfg.autopilot_argv(),
        "--hil",
        f"udp:127.0.0.1:{relay.port}",
        "--gcs",
        f"udpin:127.0.0.1:{gcs_port}",
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    sim = ManagedProcess(sim_argv, env=env, name="vehicle-sim")
    ap = None
    try:
        sim.wait_for("READY", timeout=60)
        ap = ManagedProcess(ap_argv, env=env, name="autopilot")
        ap.wait_for("READY", timeout=60)
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline:
            ok = sim_counter(sim.output(), "controls_ok")
            raw = sim_counter(sim.output(), "can_raw_commands")
            if len(ok) >= 6 and ok[-1] > ok[-2] > ok[-6] > 0 and raw and raw[-1] > 100:
                break
            time.sleep(0.25)
        else:
            raise AssertionError(f"the autopilot stopped answering over lossy UDP:\n{sim.output()[-3000:]}")
        assert sim.alive() and ap.alive()
        line = [ln for ln in sim.output().splitlines() if ln.startswith("status")][-1]
        assert sim_counter(line, "rejected_controls") == [0]
        up, down = relay.up.stats, relay.down.stats
        assert up.dropped > 0 and down.dropped > 0 and up.reordered > 0 and down.reordered > 0
        print(f"HIL over lossy UDP: up {up}, down {down}; sim: {line}")
        record("link", "HIL link on UDP, 10 % loss + 10 % reorder + 5+-2 ms, each way (real time)",
               "both keep running; controls and CAN commands keep coming",
               f"controls_ok {ok[-6]} -> {ok[-1]}, {raw[-1]} RawCommands; {down.dropped}/{down.received} "
               f"sensor datagrams dropped, {down.reordered} reordered")  # fmt: skip
    finally:
        if ap is not None:
            ap.stop()
        sim.stop()
        relay.stop()
