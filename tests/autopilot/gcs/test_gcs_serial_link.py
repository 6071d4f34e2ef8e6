"""autopilot.gcs.link on a serial port: the stream thinning that fits a telemetry radio's baud rate, its
notices, and the GCS face's endpoint syntax. A real pty (tests/serial_link.py) and a test clock."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from autopilot.gcs import link as gl
from autopilot.gcs.link import SerialChannel, UdpLink, gcs_endpoint
from bridge.mavlink.transports.serial import SerialPort
from tests.serial_link import PtySerialLink

pytest.importorskip("serial")

ATT = M.MAVLINK_MSG_ID_ATTITUDE
HB = M.MAVLINK_MSG_ID_HEARTBEAT


class Clock:
    def __init__(self) -> None:
        self.t = 64.0

    def __call__(self) -> float:
        return self.t


def _channel(tmp_path, baud: int, clock: Clock) -> SerialChannel:
    e = gcs_endpoint(f"serial:{tmp_path / 'ttyA'}:{baud}")
    return SerialChannel(e, SerialPort(e.host, e.port, clock=clock, queue_s=gl.GCS_QUEUE_S), clock=clock)


def test_streams_are_thinned_to_their_share_of_the_line_and_heartbeat_never(tmp_path):
    clock = Clock()
    with PtySerialLink(tmp_path, 921600):  # the cable is fast: the channel's own rules are tested
        ch = _channel(tmp_path, 9600, clock)  # 960 B/s: streams may use 480
        frame = b"a" * 40
        for _ in range(48):  # 1920 B of ATTITUDE in 2 s (960 B/s): twice the share
            ch.write(frame, ATT)
            clock.t += 2.0 / 48
            ch.port.pump()
        note = ch.rescale()
        assert ch.scale == pytest.approx(0.5)
        assert note == "Telemetry at 50% rate: 9600 baud (1.0/0.5 kB/s)"
        sent0 = ch.port.stats.bytes_offered
        for k in range(48):  # the same offer again, and two HEARTBEATs
            ch.write(frame, ATT)
            if k % 24 == 0:
                ch.write(frame, HB)
            clock.t += 2.0 / 48
            ch.port.pump()
        offered = ch.port.stats.bytes_offered - sent0
        assert offered == 40 * (24 + 1 + 2)  # half the ATTITUDE frames (+1: the credit left), every HEARTBEAT
        assert ch.rescale() is None and ch.scale == pytest.approx(0.5)  # kept: no second notice
        clock.t += 2.0
        assert ch.rescale() == "Telemetry at full rate: 9600 baud"  # nothing offered: full again
        ch.port.close()


def test_streams_leave_half_the_queue_to_what_must_not_wait(tmp_path):
    clock = Clock()
    with PtySerialLink(tmp_path, 921600):
        ch = _channel(tmp_path, 9600, clock)  # queue 0.5 s = 512 B (MIN_QUEUE_BYTES)
        limit = ch.port.queue_limit
        while ch.write(b"s" * 40, ATT):  # no time passes: the queue fills
            pass
        assert ch.streams_dropped == 1 and ch.port.stats.queued <= gl.STREAM_QUEUE_SHARE * limit + 64
        assert ch.write(b"t" * 40, None)  # a command ack, a STATUSTEXT: still room
        ch.port.close()


def test_a_ground_station_that_starts_talking_late_is_told_the_scale(tmp_path):
    clock = Clock()
    with PtySerialLink(tmp_path, 921600):
        ch = _channel(tmp_path, 9600, clock)
        assert ch.heard(clock.t) is None  # full rates: nothing to say
        ch.scale = 0.4
        clock.t += 0.5
        assert ch.heard(clock.t) is None  # the same ground station, talking on
        clock.t += 10.0
        assert ch.heard(clock.t) == "Telemetry at 40% rate: 9600 baud"
        ch.port.close()


def test_a_serial_gcs_endpoint_opens_and_a_missing_device_is_one_line(tmp_path):
    with PtySerialLink(tmp_path, 57600) as link:
        ul = UdpLink([link.endpoint("a"), "udpout:127.0.0.1:9"])
        assert isinstance(ul.endpoints[0], SerialChannel) and ul.room() == ul.endpoints[0].port.queue_limit
        ul.send(M.MAVLink_heartbeat_message(12, 12, 0, 0, 3, 3), stream=True)
        assert ul.stats.tx_packets == 2 and ul.stats.tx_errors == 0
        ul.close()
    with pytest.raises(OSError, match="cannot open serial device") as info:
        UdpLink([f"serial:{tmp_path / 'ttyUSB7'}:57600"])
    assert "\n" not in str(info.value)
