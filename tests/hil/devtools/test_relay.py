"""hil.devtools.relay: the pure impairment model (seeded statistics and ordering) and the UDP/TCP relays over
loopback with ephemeral ports."""

from __future__ import annotations

import socket
import time

import pytest

from hil.devtools.relay import (
    Impairment,
    ImpairmentConfig,
    TcpRelay,
    UdpRelay,
    main,
    parse_hostport,
)


def run(cfg: ImpairmentConfig, n: int = 5000, seed: int = 1, dt: float = 0.001):
    imp = Impairment(cfg, seed)
    out = []
    for i in range(n):
        for t, d in imp.process(i * dt, i.to_bytes(4, "little")):
            out.append((t, int.from_bytes(d, "little"), i * dt))
    return imp, out


# --- pure model --------------------------------------------------------------------------------------
def test_loss_rate_and_seed():
    imp, out = run(ImpairmentConfig(loss=0.1), n=10000)
    assert 800 < imp.stats.dropped < 1200  # binomial(10000, 0.1): sd 30
    assert imp.stats.delivered == 0 and len(out) == 10000 - imp.stats.dropped
    _, again = run(ImpairmentConfig(loss=0.1), n=10000)
    _, other = run(ImpairmentConfig(loss=0.1), n=10000, seed=2)
    assert again == out and other != out


def test_delay_and_jitter_bounds_keep_order_without_reorder():
    _, out = run(ImpairmentConfig(delay=0.02, jitter=0.01))
    delays = [t - t_in for t, _, t_in in out]
    assert min(delays) >= 0.01 - 1e-9 and max(delays) <= 0.03 + 0.01  # in-order hold may add up to jitter
    assert max(delays) - min(delays) > 0.01  # the jitter is really there
    assert [s for _, s, _ in sorted(out)] == list(range(len(out)))  # jitter alone never reorders


def test_reorder_lets_later_packets_overtake():
    imp, out = run(ImpairmentConfig(delay=0.005, reorder=0.05))
    order = [s for _, s, _ in sorted(out)]
    assert order != sorted(order)
    assert 150 < imp.stats.reordered < 350
    assert sorted(order) == list(range(5000))  # nothing lost or invented


def test_duplicates():
    imp, out = run(ImpairmentConfig(duplicate=0.2))
    assert 800 < imp.stats.duplicated < 1200
    assert len(out) == 5000 + imp.stats.duplicated


def test_one_knob_does_not_shift_the_others():
    _, a = run(ImpairmentConfig(loss=0.1))
    _, b = run(ImpairmentConfig(loss=0.1, duplicate=0.1))
    assert {s for _, s, _ in a} == {s for _, s, _ in b}  # the same packets are lost


@pytest.mark.parametrize(
    "kw", [{"loss": 1.5}, {"reorder": -0.1}, {"delay": -1.0}, {"jitter": float("nan")}, {"reorder_hold": -1}]
)
def test_bad_config_is_a_clear_error(kw):
    with pytest.raises(ValueError):
        ImpairmentConfig(**kw)


def test_parse_hostport():
    assert parse_hostport("127.0.0.1:14550") == ("127.0.0.1", 14550)
    assert parse_hostport("14550") == ("127.0.0.1", 14550)
    for bad in ("x:y", "127.0.0.1:0", "127.0.0.1:70000"):
        with pytest.raises(ValueError):
            parse_hostport(bad)


def test_remote_targets_are_refused():
    with pytest.raises(ValueError, match="loopback"):
        UdpRelay(0, ("192.0.2.1", 9))
    with pytest.raises(ValueError, match="loopback"):
        TcpRelay(0, ("192.0.2.1", 9))
    assert main(["--listen", "0", "--to", "192.0.2.1:9"]) == 2


# --- UDP relay ---------------------------------------------------------------------------------------
def udp_sock(timeout: float = 0.5) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(timeout)
    return s


def collect(sock: socket.socket, quiet: float = 0.3) -> list[bytes]:
    out = []
    sock.settimeout(quiet)
    while True:
        try:
            out.append(sock.recvfrom(65535)[0])
        except TimeoutError:
            return out


def test_udp_relay_both_ways():
    far, client = udp_sock(), udp_sock()
    with UdpRelay(0, far.getsockname(), ImpairmentConfig(delay=0.005), seed=3) as relay:
        for i in range(20):
            client.sendto(b"up%d" % i, ("127.0.0.1", relay.port))
        got = []
        for _ in range(20):
            data, back = far.recvfrom(100)
            got.append(data)
        assert got == [b"up%d" % i for i in range(20)]
        far.sendto(b"down", back)  # the reply goes to the client that caused it
        assert client.recvfrom(100)[0] == b"down"
        assert relay.up.stats.delivered == 20 and relay.down.stats.received == 1
    far.close()
    client.close()


def test_udp_relay_loss_and_duplicates():
    far, client = udp_sock(), udp_sock()
    with UdpRelay(0, far.getsockname(), ImpairmentConfig(duplicate=1.0), seed=3) as relay:
        for i in range(10):
            client.sendto(b"%d" % i, ("127.0.0.1", relay.port))
        assert sorted(collect(far)) == sorted([b"%d" % i for i in range(10)] * 2)
    with UdpRelay(0, far.getsockname(), ImpairmentConfig(loss=1.0)) as relay:
        for i in range(10):
            client.sendto(b"%d" % i, ("127.0.0.1", relay.port))
        assert collect(far, 0.2) == [] and relay.up.stats.dropped == 10
    far.close()
    client.close()


def test_udp_relay_two_clients_get_their_own_replies():
    far, a, b = udp_sock(), udp_sock(), udp_sock()
    with UdpRelay(0, far.getsockname()) as relay:
        a.sendto(b"a", ("127.0.0.1", relay.port))
        _, via_a = far.recvfrom(10)
        b.sendto(b"b", ("127.0.0.1", relay.port))
        _, via_b = far.recvfrom(10)
        assert via_a != via_b
        far.sendto(b"to-b", via_b)
        far.sendto(b"to-a", via_a)
        assert b.recvfrom(10)[0] == b"to-b" and a.recvfrom(10)[0] == b"to-a"
    for s in (far, a, b):
        s.close()


# --- TCP relay ---------------------------------------------------------------------------------------
def test_tcp_relay_keeps_bytes_through_stalls():
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    with TcpRelay(0, srv.getsockname(), delay=0.002, stall_every=0.2, stall=0.08) as relay:
        c = socket.create_connection(("127.0.0.1", relay.port), timeout=5)
        s, _ = srv.accept()
        s.settimeout(5)
        payload = bytes(range(256)) * 400  # 100 kB
        t_end = time.monotonic() + 0.6
        sent = 0
        while time.monotonic() < t_end or sent < len(payload):
            chunk = payload[sent : sent + 4096]
            if chunk:
                c.sendall(chunk)
                sent += len(chunk)
            time.sleep(0.01)
        got = b""
        while len(got) < len(payload):
            got += s.recv(65536)
        assert got == payload
        s.sendall(b"back")
        c.settimeout(5)
        assert c.recv(10) == b"back"
        assert relay.stats["stalls"] >= 2 and relay.stats["bytes_up"] == len(payload)
        c.close()
        s.close()
    srv.close()
