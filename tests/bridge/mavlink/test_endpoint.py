"""bridge.mavlink.endpoint: the one endpoint syntax, its errors, a toy transport run through the registry."""

from __future__ import annotations

import select
import socket

import pytest

from autopilot.gcs.link import gcs_endpoint
from autopilot.io.hil_client import HilClient, HilLinkError
from bridge.mavlink import endpoint as ep
from bridge.mavlink.codec import MavCodec, mavlink2
from bridge.mavlink.endpoint import TRANSPORTS, Endpoint, open_client, open_server, parse_endpoint
from bridge.mavlink.transports import serial as serial_transport


@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("tcp:4560", ("tcp", "127.0.0.1", 4560)),  # vehicle-sim --hil
        ("tcp:127.0.0.1:4560", ("tcp", "127.0.0.1", 4560)),  # hil-autopilot --hil
        ("TCP:10.0.0.2:4560", ("tcp", "10.0.0.2", 4560)),
        ("tcpin:0.0.0.0:4560", ("tcpin", "0.0.0.0", 4560)),
        ("udp:14560", ("udp", "127.0.0.1", 14560)),
        ("udpin:14550", ("udpin", "127.0.0.1", 14550)),  # the GCS face
        ("udpout:127.0.0.1:14550", ("udpout", "127.0.0.1", 14550)),
        ("udpout::14550", ("udpout", "127.0.0.1", 14550)),
        ("tcp:127.0.0.1:0", ("tcp", "127.0.0.1", 0)),
        ("serial:/dev/ttyUSB0:921600", ("serial", "/dev/ttyUSB0", 921600)),
    ],
)
def test_parse(text, want):
    e = parse_endpoint(text)
    assert (e.kind, e.host, e.port) == want
    assert parse_endpoint(str(e)) == e


def test_default_host():
    assert parse_endpoint("tcp:4560", host="0.0.0.0").host == "0.0.0.0"


@pytest.mark.parametrize(
    "bad",
    ["tcp", "4560", "ftp:1", "tcp:x", "tcp:70000", "tcp:-1", "tcp:a:b:c", "serial:1", "serial:/dev/x:fast"],
)
def test_bad_text_is_one_line_naming_it_and_the_schemes(bad):
    with pytest.raises(ValueError) as info:
        parse_endpoint(bad)
    msg = str(info.value)
    assert "\n" not in msg and repr(bad) in msg and "known schemes: " in msg
    for scheme in TRANSPORTS:
        assert scheme in msg


def test_gcs_endpoints_are_udp_in_or_out_or_serial():
    assert gcs_endpoint("udpin:14550") == Endpoint("udpin", "127.0.0.1", 14550)
    assert gcs_endpoint("serial:/dev/ttyUSB0:57600") == Endpoint("serial", "/dev/ttyUSB0", 57600)
    with pytest.raises(ValueError, match="udpin:HOST:PORT, udpout:HOST:PORT or serial:DEVICE:BAUD"):
        gcs_endpoint("tcp:14550")


def test_roles_a_scheme_cannot_take():
    with pytest.raises(ValueError, match=r"tcp:127\.0\.0\.1:5"):
        open_client(parse_endpoint("tcpin:5"))
    with pytest.raises(ValueError, match=r"udpin:127\.0\.0\.1:5"):
        open_server(parse_endpoint("udpout:5"))
    with pytest.raises(HilLinkError, match="listens"):
        HilClient("tcpin:5").connect(timeout_s=0.1)


def test_serial_without_pyserial_is_one_clear_line(monkeypatch):
    def missing(name):
        raise ImportError(name)

    monkeypatch.setattr(serial_transport.importlib, "import_module", missing)
    with pytest.raises(serial_transport.SerialMissing, match="optional dependency: pip install pyserial"):
        open_client(parse_endpoint("serial:/dev/ttyUSB0:921600"))
    with pytest.raises(HilLinkError, match="pyserial"):
        HilClient("serial:/dev/ttyUSB0:921600").connect(timeout_s=0.1)


def test_serial_client_of_a_device_that_is_not_there_retries_then_says_so(tmp_path):
    pytest.importorskip("serial")
    with pytest.raises(HilLinkError, match="cannot reach the simulator at serial:"):
        HilClient(f"serial:{tmp_path / 'ttyNONE'}:921600").connect(timeout_s=0.2)


class _PairServer:
    """The serving side of the toy transport: one end of a socketpair."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.sock.setblocking(False)

    def poll(self, timeout_s: float = 0.0) -> tuple[bytes, bool]:
        try:
            return self.sock.recv(65536), False
        except BlockingIOError:
            return b"", False

    def send(self, data: bytes) -> bool:
        self.sock.sendall(data)
        return True

    def fds(self) -> list[socket.socket]:
        return [self.sock]

    def close(self) -> None:
        self.sock.close()


class _PairTransport:
    """A toy transport: ``pair:NAME:0`` is a socketpair, the server one end and the client the other."""

    address = "HOST:PORT"
    datagram = False
    serves = connects = True

    def __init__(self) -> None:
        self.ends: dict[str, tuple[socket.socket, socket.socket]] = {}

    def _pair(self, endpoint: Endpoint) -> tuple[socket.socket, socket.socket]:
        return self.ends.setdefault(endpoint.host, socket.socketpair())

    def serve(self, endpoint: Endpoint) -> _PairServer:
        return _PairServer(self._pair(endpoint)[0])

    def connect(self, endpoint: Endpoint) -> socket.socket:
        return self._pair(endpoint)[1]


def test_a_toy_transport_registered_carries_the_hil_exchange(monkeypatch):
    monkeypatch.setitem(ep.TRANSPORTS, "pair", _PairTransport())
    e = parse_endpoint("pair:link0:0")
    server = open_server(e)
    client = HilClient("pair:link0:0")
    client.connect(timeout_s=1.0)
    try:
        sim = MavCodec(1, 200)
        imu = mavlink2.MAVLink_hil_sensor_message(
            4000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 1013.0, 0.0, 0.0, 15.0, 0b111111, 0
        )
        assert server.send(sim.encode(imu))
        frames = client.poll()
        assert [(k, t) for f in frames for k, t in zip(f.kinds(), f.time_usec)] == [("HIL_SENSOR", 4000)]
        client.send_actuators(4000, [0.5, -0.25], flags=1)
        data, _ = server.poll()
        (answer,) = sim.decode(data)
        assert answer.get_type() == "HIL_ACTUATOR_CONTROLS" and answer.time_usec == 4000
        assert list(answer.controls[:3]) == [0.5, -0.25, 0.0] and answer.flags == 1
    finally:
        client.close()
        server.close()


def test_the_serving_side_refuses_a_scheme_that_cannot_serve():
    assert ep.parse_server_endpoint("tcp:4560") == Endpoint("tcp", "127.0.0.1", 4560)
    hitl = Endpoint("serial", "/dev/ttyACM0", 921600)
    assert ep.parse_server_endpoint("serial:/dev/ttyACM0:921600") == hitl
    with pytest.raises(ValueError, match="cannot serve the link; serve it over"):
        ep.parse_server_endpoint("udpout:5")
    with pytest.raises(ValueError, match="serial:DEVICE:BAUD"):
        ep.parse_server_endpoint("serial:/dev/ttyS0")
    with pytest.raises(ValueError, match="known schemes"):
        ep.parse_server_endpoint("ftp:1")


def test_every_transport_says_which_sides_it_can_be():
    for t in TRANSPORTS.values():
        assert isinstance(t.datagram, bool) and isinstance(t.serves, bool) and isinstance(t.connects, bool)
        assert isinstance(t.connection, bool)
        assert t.serves or t.connects
        assert t.address in ("HOST:PORT", "DEVICE:BAUD")


# -- connect_client: the one connect loop (the HIL client and the board link dial through it) -------------
class _FakeTime:
    """A monotonic clock that only sleeps move (the retry schedule without wall-clock bounds)."""

    def __init__(self) -> None:
        self.now = 100.0
        self.waits: list[float] = []

    def clock(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.waits.append(s)
        self.now += s


class _FlakyStream:
    """A client stream whose first `fail` sends raise (a peer not there yet); records what it got."""

    def __init__(self, transport) -> None:
        self.t, self.sent, self.closed, self.blocking = transport, [], False, True

    def send(self, data: bytes) -> int:
        if self.t.fail > 0:
            self.t.fail -= 1
            raise ConnectionRefusedError(111, "Connection refused")
        self.sent.append(bytes(data))
        return len(data)

    def setblocking(self, flag: bool) -> None:
        self.blocking = flag

    def close(self) -> None:
        self.closed = True


class _FlakyTransport:
    address, datagram, connection, serves, connects = "HOST:PORT", True, False, False, True

    def __init__(self, fail: int) -> None:
        self.fail, self.streams = fail, []

    def connect(self, endpoint: Endpoint) -> _FlakyStream:
        self.streams.append(_FlakyStream(self))
        return self.streams[-1]


def test_connect_client_retries_every_interval_up_to_the_deadline_then_says_why(free_tcp_port):
    ft = _FakeTime()
    e = parse_endpoint(f"tcp:127.0.0.1:{free_tcp_port}")  # nobody listens: refused at once, every time
    with pytest.raises(ep.ConnectError) as info:
        ep.connect_client(e, 0.35, "the simulator", "start it", clock=ft.clock, sleep=ft.sleep)
    # tried at once, then every RETRY_S; the last wait is cut to the deadline, never beyond it
    assert ft.waits == pytest.approx([0.1, 0.1, 0.1, 0.05])
    assert ft.now == pytest.approx(100.35)
    msg = str(info.value)
    assert msg == f"cannot reach the simulator at {e} (Connection refused): start it"
    assert info.value.reason == "Connection refused"
    ft = _FakeTime()
    with pytest.raises(ep.ConnectError):
        ep.connect_client(e, 0.0, clock=ft.clock, sleep=ft.sleep)  # no time: one attempt, no wait
    assert ft.waits == []


def test_connect_client_refuses_what_no_retry_mends_at_once(monkeypatch):
    ft = _FakeTime()
    with pytest.raises(ep.ConnectError, match="listens"):
        ep.connect_client(parse_endpoint("tcpin:5"), 5.0, clock=ft.clock, sleep=ft.sleep)

    def missing(name):
        raise ImportError(name)

    monkeypatch.setattr(serial_transport.importlib, "import_module", missing)
    with pytest.raises(ep.ConnectError, match="pip install pyserial"):
        ep.connect_client(parse_endpoint("serial:/dev/ttyUSB0:921600"), 5.0, clock=ft.clock, sleep=ft.sleep)
    assert ft.waits == []


def test_connect_client_sends_the_hello_and_closes_a_stream_whose_hello_failed(monkeypatch):
    flaky = _FlakyTransport(fail=2)
    monkeypatch.setitem(ep.TRANSPORTS, "flaky", flaky)
    ft = _FakeTime()
    s = ep.connect_client(parse_endpoint("flaky:7"), 1.0, hello=b"HB", clock=ft.clock, sleep=ft.sleep)
    assert [x.closed for x in flaky.streams] == [True, True, False] and s is flaky.streams[-1]
    assert s.sent == [b"HB"] and s.blocking is False and ft.waits == [0.1, 0.1]


def test_connect_client_connects_once_the_server_listens(free_tcp_port):
    """Real sockets: the client dials before the listener exists and gets through when it appears."""
    e = parse_endpoint(f"tcp:127.0.0.1:{free_tcp_port}")
    tries = []

    def sleep(s: float) -> None:
        tries.append(s)
        if len(tries) == 3:  # the server starts while the client waits
            listener.bind(("127.0.0.1", free_tcp_port))
            listener.listen(1)

    listener = socket.socket()
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        s = ep.connect_client(e, 30.0, sleep=sleep)
        conn, _ = listener.accept()
        s.send(b"x")
        assert conn.recv(1) == b"x" and s.getblocking() is False and len(tries) == 3
        s.close()
        conn.close()
    finally:
        listener.close()


def test_the_tcp_and_udp_servers_say_what_to_select_on():
    """fds(): what a face's loop waits on (the listener, then the client too; UDP's one socket): a client's
    bytes wake a select on it."""
    tcp = open_server(parse_endpoint("tcp:127.0.0.1:0"))
    udp = open_server(parse_endpoint("udp:127.0.0.1:0"))
    client = socket.create_connection(tcp.address)
    dgram = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert len(tcp.fds()) == 1 and len(udp.fds()) == 1
        assert select.select(tcp.fds(), [], [], 5.0)[0]  # the pending connection wakes the listener
        tcp.poll(0.0)  # accepted
        assert len(tcp.fds()) == 2
        client.sendall(b"hi")
        dgram.sendto(b"hi", udp.address)
        assert select.select(tcp.fds(), [], [], 5.0)[0] and select.select(udp.fds(), [], [], 5.0)[0]
        assert tcp.poll(0.0)[0] == b"hi" and udp.poll(0.0)[0] == b"hi"
    finally:
        for x in (client, dgram, tcp, udp):
            x.close()
