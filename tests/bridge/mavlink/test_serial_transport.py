"""bridge.mavlink.transports.serial over real ptys (tests/serial_link.py): the byte budget, the bounded queue,
unplug and replug, the HIL exchange with byte loss; and the pty cable's own budget and loss."""

from __future__ import annotations

import time

import pytest

from autopilot.io.hil_client import HilClient
from bridge.mavlink.codec import MavCodec, mavlink2
from bridge.mavlink.endpoint import open_server, parse_endpoint, parse_server_endpoint
from bridge.mavlink.transports import serial as st
from tests.serial_link import PtySerialLink

pytest.importorskip("serial")


class FakeClock:
    def __init__(self) -> None:
        self.t = 64.0  # binary fractions of a second below: exact token counts

    def __call__(self) -> float:
        return self.t


def _drain(fd_stream, wait_s: float = 0.0) -> bytes:
    """Everything a SerialStream has within wait_s."""
    out = b""
    end = time.monotonic() + wait_s
    while True:
        try:
            out += fd_stream.recv(65536)
        except BlockingIOError:
            if time.monotonic() >= end:
                return out
            time.sleep(0.005)


def test_budget_is_baud_over_ten():
    assert st.byte_budget(921600) == 92160.0 and st.byte_budget(57600) == 5760.0


def test_port_writes_no_faster_than_its_budget_and_drops_whole_writes_beyond_its_queue(tmp_path):
    clock = FakeClock()
    with PtySerialLink(tmp_path, 921600):  # the cable is fast: the port's own pacing is what is tested
        port = st.SerialPort(str(tmp_path / "ttyA"), 9600, clock=clock)  # 960 B/s, burst 64, queue 512
        assert port.write(b"x" * 400)
        assert port.stats.bytes_out == 64 and port.stats.queued == 336  # one burst, the rest waits
        assert port.write(b"y" * 100)  # 436 queued: fits the 512 bound
        assert not port.write(b"z" * 100)  # 536 would not: refused whole
        assert port.stats.writes_dropped == 1 and port.stats.bytes_dropped == 100
        for _ in range(5):  # 5/16 s of link time in 1/16 s steps: 60 bytes each
            clock.t += 0.0625
            port.pump()
        assert port.stats.bytes_out == 64 + 300 and port.stats.queued == 500 - 364
        clock.t += 2.0  # a long pause gives one burst only, not 2 s worth at once
        port.pump()
        assert port.stats.bytes_out == 64 + 300 + 64
        port.close()


def test_offered_load_is_measured_against_the_budget(tmp_path):
    clock = FakeClock()
    with PtySerialLink(tmp_path, 921600):
        port = st.SerialPort(str(tmp_path / "ttyA"), 9600, clock=clock)
        for _ in range(16):  # 1600 B in 1 s on a 960 B/s line
            port.write(b"m" * 100)
            clock.t += 0.0625
        port.write(b"m")
        assert port.stats.load == pytest.approx(1601 / 960)
        assert port.stats.writes_dropped > 0
        port.close()


def test_server_over_a_cable_delivers_at_most_the_budget_and_sees_unplug_and_replug(tmp_path):
    with PtySerialLink(tmp_path, 921600) as link:
        server = open_server(parse_server_endpoint(f"serial:{link.path('a')}:57600"))  # 5760 B/s
        client = st.SERIAL.connect(parse_endpoint(link.endpoint("b")))
        data, new = server.poll(0.0)
        assert new and server.connected and server.connections == 1
        t0 = time.monotonic()
        got = b""
        while time.monotonic() - t0 < 0.5:
            server.send(b"k" * 60)  # 120 kB/s offered
            server.poll(0.002)
            got += _drain(client)
        elapsed = time.monotonic() - t0
        got += _drain(client, 0.05)
        # never faster than the budget plus one burst (the cable itself is 16x faster)
        assert len(got) <= 5760 * (elapsed + 0.05) + server.port.burst
        assert len(got) >= 5760 * 0.5 * 0.3  # and not stalled (a loaded machine slows the pump)
        assert server.stats().writes_dropped > 0 and server.stats().peak_queued <= server.port.queue_limit

        client.sendall(b"hello")
        data = b""
        for _ in range(50):
            d, _ = server.poll(0.01)
            data += d
            if data:
                break
        assert data == b"hello"

        link.unplug("a")
        for _ in range(50):
            server.poll(0.01)
            if not server.connected:
                break
        assert not server.connected and server.disconnects == 1
        assert not server.send(b"lost")  # nobody to send to: refused, counted
        link.replug("a")
        new = False
        for _ in range(100):
            _, new = server.poll(0.02)
            if new:
                break
        assert new and server.connected and server.connections == 2
        client.close()
        server.close()


def test_the_first_open_of_a_missing_device_is_one_line_naming_it(tmp_path):
    with pytest.raises(OSError, match=r"cannot open serial device .*ttyACM9 at 921600 baud") as info:
        open_server(parse_server_endpoint(f"serial:{tmp_path / 'ttyACM9'}:921600"))
    assert "\n" not in str(info.value)


def test_hil_exchange_over_a_lossy_serial_cable_counts_the_damage_and_goes_on(tmp_path):
    """HIL_SENSOR one way, HIL_ACTUATOR_CONTROLS the other, over a 921600 cable dropping 0.1 % of bytes and
    corrupting 0.1 %: most messages arrive, the broken ones are counted as bad bytes, none raises."""
    with PtySerialLink(tmp_path, 921600, drop=0.001, corrupt=0.001, seed=3) as link:
        server = open_server(parse_server_endpoint(link.endpoint("a")))
        client = HilClient(link.endpoint("b"))
        client.connect(timeout_s=2.0)
        sim = MavCodec(1, 51)
        got, back = [], b""
        n = 1000
        for k in range(n):
            msg = mavlink2.MAVLink_hil_sensor_message(
                4000 * (k + 1), 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 1013.0, 0.0, 0.0, 15.0, 7, 0
            )
            server.send(sim.encode(msg))
            back += server.poll(0.0)[0]
            if k % 10 == 0:
                client.send_actuators(4000 * (k + 1), [0.5, -0.25], flags=0)
            got += client.poll()
            time.sleep(0.001)
        end = time.monotonic() + 2.0
        while time.monotonic() < end and server.port.stats.queued:
            back += server.poll(0.01)[0]
            got += client.poll()
        time.sleep(0.1)
        got += client.poll()
        answers = sim.decode(back + server.poll(0.05)[0])
        times = [t for f in got for k, t in zip(f.kinds(), f.time_usec) if k == "HIL_SENSOR"]
        # 76-byte frames with p(damage) ~ 2e-3 per byte: ~14 % lost; far fewer would mean no damage
        assert 0.6 * n < len(times) < n
        assert times == sorted(times)  # in order, none duplicated
        assert client.counters.bad_bytes > 0
        assert link.stats["ab"].dropped > 0 and link.stats["ab"].corrupted > 0
        assert sum(m.get_type() == "HIL_ACTUATOR_CONTROLS" for m in answers) > 0.6 * n / 10
        client.close()
        server.close()


def test_the_cable_enforces_its_byte_budget_and_loss_rate(tmp_path):
    with PtySerialLink(tmp_path, 57600, drop=0.1, seed=1) as link:  # 5760 B/s
        a = st.SERIAL.connect(parse_endpoint(link.endpoint("a")))
        b = st.SERIAL.connect(parse_endpoint(link.endpoint("b")))
        payload = bytes(range(256)) * 16  # 4096 B: 0.71 s of line time
        t0 = time.monotonic()
        a.sendall(payload)
        got = b""
        while len(got) < 0.85 * len(payload) and time.monotonic() - t0 < 5.0:
            got += _drain(b, 0.01)
        elapsed = time.monotonic() - t0
        assert elapsed >= 0.85 * len(payload) / 5760 - 0.01  # no faster than the line
        got += _drain(b, 0.3)
        s = link.stats["ab"]
        assert s.read == len(payload) and s.delivered == len(got) and s.overrun == 0
        assert 0.07 < s.dropped / s.read < 0.13  # 10 % +- ~7 sigma of 4096 Bernoulli trials
        a.close()
        b.close()
