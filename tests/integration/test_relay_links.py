"""hil.devtools.relay between real processes: a pymavlink GCS talks to the GCS stand-in
(autopilot.gcs.standin)
through `python -m hil.devtools.relay` with loss, delay, jitter, reordering and duplicates, unsigned and
signed.
A GCS that retries (as every real one does) still reads every parameter and gets its command through."""

from __future__ import annotations

import os
import re
import signal
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as M

pytestmark = pytest.mark.integration

KEY = bytes(range(40, 72))
LOSSY = ["--loss", "0.2", "--delay-ms", "20", "--jitter-ms", "10", "--reorder", "0.05", "--duplicate", "0.05"]


def start(spawn, free_udp_ports, tmp_path, key: bool):
    vport, rport = free_udp_ports(2)
    args = ["-m", "autopilot.gcs.standin", "--endpoint", f"udpin:127.0.0.1:{vport}", "--duration", "60"]
    if key:
        (tmp_path / "key").write_text(KEY.hex())
        args += ["--signing-key-file", str(tmp_path / "key")]
    spawn(*args, name="standin").wait_for("GCS face ready", timeout=20)
    relay = spawn(
        "-m",
        "hil.devtools.relay",
        "--listen",
        str(rport),
        "--to",
        f"127.0.0.1:{vport}",
        *LOSSY,
        "--seed",
        "7",
        name="relay",
    )
    relay.wait_for("ready", timeout=20)
    os.environ["MAVLINK20"] = "1"  # signing needs MAVLink 2 from the first packet (mavutil auto-switch)
    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{rport}", source_system=255, source_component=190, dialect="ardupilotmega"
    )
    if key:
        conn.setup_signing(KEY, sign_outgoing=True, link_id=1)
    return conn, relay


def retry(conn, send, mtype: str, cond, tries: int = 20, wait: float = 0.3):
    """Send, wait up to `wait` s for a matching answer, repeat; the answer or None."""
    for _ in range(tries):
        send()
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline:
            m = conn.recv_match(type=mtype, blocking=True, timeout=0.05)
            if m is not None and cond(m):
                return m
    return None


@pytest.mark.parametrize("key", [False, True], ids=["unsigned", "signed"])
def test_gcs_through_lossy_relay(spawn, free_udp_ports, tmp_path, key):
    conn, relay = start(spawn, free_udp_ports, tmp_path, key)
    try:
        hb = retry(conn, lambda: conn.mav.heartbeat_send(6, 8, 0, 0, 0), "HEARTBEAT", lambda m: True)
        assert hb is not None
        first = retry(
            conn,
            lambda: conn.mav.param_request_read_send(1, 1, b"", 0),
            "PARAM_VALUE",
            lambda m: m.param_index == 0,
        )
        assert first is not None
        names = {}
        for i in range(first.param_count):
            m = retry(
                conn,
                lambda i=i: conn.mav.param_request_read_send(1, 1, b"", i),
                "PARAM_VALUE",
                lambda m, i=i: m.param_index == i,
            )
            assert m is not None, f"parameter {i} never came through"
            names[i] = m.param_id
        assert len(names) == first.param_count
        ack = retry(
            conn,
            lambda: conn.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0),
            "COMMAND_ACK",
            lambda m: m.command == M.MAV_CMD_REQUEST_MESSAGE,
        )
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    finally:
        conn.close()
    relay.signal(signal.SIGTERM)
    relay.stop()
    stats = relay.output()
    print(stats.strip().splitlines()[-1])
    up = re.search(r"relay up ImpairmentStats\(received=(\d+), dropped=(\d+)", stats)
    assert up is not None, stats
    assert int(up.group(2)) > 0  # the link really was lossy


@pytest.mark.can
def test_hil_link_through_stalling_tcp_relay(tmp_path, free_tcp_port, free_udp_ports, mcast_bus):
    """The lockstep HIL link through a TCP relay that delays every byte 2 ms and stalls 0.2 s every
    second: both processes ride the stalls out (no disconnect) and the vehicle keeps reporting."""
    from hil.devtools.relay import TcpRelay
    from hil.run.stack import Stack, StackConfig

    gcs_port = free_udp_ports(1)[0]
    relay = TcpRelay(0, ("127.0.0.1", free_tcp_port), delay=0.002, stall_every=1.0, stall=0.2).start()
    cfg = StackConfig(
        hil_port=free_tcp_port,
        gcs_ports=[],
        bus=mcast_bus,
        lockstep=True,
        param_file=str(tmp_path / "params.json"),
        autopilot_args=["--hil", f"tcp:127.0.0.1:{relay.port}", "--gcs", f"udpin:127.0.0.1:{gcs_port}"],
    )
    os.environ["MAVLINK20"] = "1"
    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{gcs_port}", source_system=255, source_component=190, dialect="ardupilotmega"
    )
    try:
        with Stack(cfg):
            first = retry(conn, lambda: conn.mav.heartbeat_send(6, 8, 0, 0, 0), "ATTITUDE", lambda m: True)
            assert first is not None
            time.sleep(3.0)
            while conn.recv_match(blocking=False) is not None:
                pass
            later = retry(conn, lambda: conn.mav.heartbeat_send(6, 8, 0, 0, 0), "ATTITUDE", lambda m: True)
            assert later is not None and later.time_boot_ms > first.time_boot_ms
            print(
                f"HIL through TCP relay: {relay.stats}; vehicle time advanced "
                f"{(later.time_boot_ms - first.time_boot_ms) / 1000:.1f} s in 3 s of wall time"
            )
            assert relay.stats["connections"] == 1 and relay.stats["stalls"] >= 2
            assert relay.stats["bytes_up"] > 0 and relay.stats["bytes_down"] > 0
    finally:
        conn.close()
        relay.stop()
