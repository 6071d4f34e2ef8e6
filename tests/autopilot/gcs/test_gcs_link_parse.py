"""The GCS link's parse (bridge.mavlink.codec.robust_parse) over real UDP: what it counts per datagram."""

from __future__ import annotations

import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from autopilot.gcs.link import UdpLink
from bridge.mavlink.transports.udp import RCVBUF_BYTES


def _heartbeat() -> bytes:
    tx = mavlink.MAVLink(None, 255, 190)
    return bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(tx))


def _recv_all(link: UdpLink, n: int) -> list:
    out, end = [], time.monotonic() + 5.0
    while link.stats.rx_packets < n and time.monotonic() < end:
        out += link.recv()
        time.sleep(0.005)
    return out


def test_good_junk_and_a_cut_frame_are_counted_per_datagram() -> None:
    link = UdpLink(["udpin:127.0.0.1:0"])
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        dest = ("127.0.0.1", link.local_ports()[0])
        hb = _heartbeat()
        gcs.sendto(hb, dest)  # good
        gcs.sendto(b"\x00garbage\x01", dest)  # junk: a bad frame
        gcs.sendto(hb[:-4], dest)  # cut at the datagram's end: bad, and must not eat the next datagram
        gcs.sendto(hb, dest)
        msgs = _recv_all(link, 4)
        assert [m.get_type() for m, _e, _a in msgs] == ["HEARTBEAT", "HEARTBEAT"]
        s = link.stats
        assert (s.rx_packets, s.rx_messages, s.rx_unknown) == (4, 2, 0)
        assert s.rx_bad == 2
    finally:
        gcs.close()
        link.close()


def _rmem_max() -> int:
    try:
        with open("/proc/sys/net/core/rmem_max") as f:
            return int(f.read())
    except (OSError, ValueError):
        return 0


@pytest.mark.skipif(_rmem_max() < RCVBUF_BYTES, reason="net.core.rmem_max caps SO_RCVBUF below RCVBUF_BYTES")
def test_a_burst_sent_while_the_link_does_not_read_is_all_kept() -> None:
    """A GCS streams 600 set-points (SET_POSITION_TARGET_LOCAL_NED, 51-byte payload) while the autopilot is
    descheduled: the kernel's default receive buffer (~208 kB) keeps ~160 such datagrams; the link's, all."""
    link = UdpLink(["udpin:127.0.0.1:0"])
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        dest = ("127.0.0.1", link.local_ports()[0])
        tx = mavlink.MAVLink(None, 255, 190)
        n = 600
        for i in range(n):
            m = mavlink.MAVLink_set_position_target_local_ned_message(
                i, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x0DF8, 0.0, 0.0, float(i), 0, 0, 0, 0, 0, 0, 0, 0
            )
            gcs.sendto(bytes(m.pack(tx)), dest)
        msgs = _recv_all(link, n)
        assert len(msgs) == n and [m.time_boot_ms for m, _e, _a in msgs] == list(range(n))
    finally:
        gcs.close()
        link.close()
