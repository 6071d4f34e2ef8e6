"""Lossy relays to put between two processes in tests: UDP (loss, delay, jitter, reordering, duplicates)
and TCP (delay and stalls), seedable so a failing run can be replayed.

    python -m hil.devtools.relay --listen 14600 --to 127.0.0.1:14550 --loss 0.1 --delay-ms 20 --jitter-ms 10
    \\
        --reorder 0.05 --duplicate 0.01 --seed 1
    python -m hil.devtools.relay --tcp --listen 4600 --to 127.0.0.1:4560 --delay-ms 5 \
        --stall-every-s 2 --stall-ms 300

UDP: whoever sends to the listen port is a *client*; each client gets its own upstream socket (like a NAT),
so the far side's replies go back to the client that caused them. `Impairment` is the pure core: it turns
(arrival time, datagram) into zero or more (delivery time, datagram). Each direction has its own one and its
own random stream, so `seed` fixes the whole pattern for a given packet sequence.

Model (per direction, times in s): drop with probability `loss`; otherwise delay = delay + U(-jitter, +jitter)
(at least 0) and deliveries keep arrival order (jitter alone never reorders); with probability `reorder` a
packet is held back an extra `reorder_hold` s (default 2 x (delay + jitter) + 5 ms), so later packets
overtake it; with probability `duplicate` a second copy follows after its own delay. Loopback only unless
`allow_remote` (CLI --allow-remote).
"""

from __future__ import annotations

import argparse
import heapq
import ipaddress
import random
import select
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field

MAX_DATAGRAM = 65535
MAX_QUEUE = 10_000  # datagrams waiting per relay; beyond that new ones are dropped (counted as overflow)
CLIENT_TIMEOUT_S = 60.0  # a UDP client silent for this long loses its upstream socket


@dataclass(frozen=True)
class ImpairmentConfig:
    """Link impairments of one direction. Probabilities in [0, 1]; times in s."""

    loss: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    reorder: float = 0.0
    duplicate: float = 0.0
    reorder_hold: float | None = None  # None: 2 * (delay + jitter) + 0.005

    def __post_init__(self) -> None:
        for name in ("loss", "reorder", "duplicate"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {v!r}")
        for name in ("delay", "jitter"):
            v = getattr(self, name)
            if not (v >= 0.0 and v < 3600.0):
                raise ValueError(f"{name} must be >= 0 s (and sane), got {v!r}")
        if self.reorder_hold is not None and not self.reorder_hold >= 0.0:
            raise ValueError(f"reorder_hold must be >= 0 s, got {self.reorder_hold!r}")

    @property
    def hold(self) -> float:
        return 2.0 * (self.delay + self.jitter) + 0.005 if self.reorder_hold is None else self.reorder_hold


@dataclass
class ImpairmentStats:
    received: int = 0
    dropped: int = 0
    reordered: int = 0
    duplicated: int = 0
    delivered: int = 0
    overflow: int = 0
    send_errors: int = 0


class Impairment:
    """Pure core of one direction: `process(t, data)` -> [(delivery time s, data)], deterministic per seed."""

    def __init__(self, config: ImpairmentConfig, seed: int | None = None) -> None:
        self.config = config
        self.rng = random.Random(seed)
        self.stats = ImpairmentStats()
        self._last_in_order = -float("inf")  # latest delivery time of an in-order packet

    def _delay(self) -> float:
        c = self.config
        d = c.delay + (self.rng.uniform(-c.jitter, c.jitter) if c.jitter > 0 else 0.0)
        return max(0.0, d)

    def process(self, t: float, data: bytes) -> list[tuple[float, bytes]]:
        c = self.config
        self.stats.received += 1
        # draw every random number for every packet, so one knob does not shift the others' pattern
        u_loss, u_reorder, u_dup = self.rng.random(), self.rng.random(), self.rng.random()
        d1, d2 = self._delay(), self._delay()
        if u_loss < c.loss:
            self.stats.dropped += 1
            return []
        if u_reorder < c.reorder:
            self.stats.reordered += 1
            first = t + d1 + c.hold
        else:
            first = max(t + d1, self._last_in_order)
            self._last_in_order = first
        out = [(first, data)]
        if u_dup < c.duplicate:
            self.stats.duplicated += 1
            out.append((max(first, t + d2), data))
        return out


def parse_hostport(text: str) -> tuple[str, int]:
    """'127.0.0.1:14550' or '14550' (loopback) -> (host, port); ValueError with the reason otherwise."""
    host, _, port = text.rpartition(":")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{text!r}: expected HOST:PORT") from None
    if not 0 < p < 65536:
        raise ValueError(f"{text!r}: port out of range")
    return host or "127.0.0.1", p


def _check_loopback(host: str, allow_remote: bool) -> str:
    addr = socket.gethostbyname(host)
    if not allow_remote and not ipaddress.ip_address(addr).is_loopback:
        raise ValueError(f"{host} is not a loopback address (pass allow_remote / --allow-remote)")
    return addr


class _Runner:
    """Background-thread plumbing shared by the relays (start / stop / context manager)."""

    _thread: threading.Thread | None = None
    _stop: threading.Event

    def start(self):
        self._thread = threading.Thread(target=self.run, name=type(self).__name__, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def run(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError


@dataclass
class _Client:
    addr: tuple[str, int]
    sock: socket.socket
    seen: float


@dataclass(order=True)
class _Due:
    t: float
    n: int
    data: bytes = field(compare=False)
    sock: socket.socket = field(compare=False)
    dest: tuple[str, int] = field(compare=False)
    imp: Impairment = field(compare=False)


class UdpRelay(_Runner):
    """UDP relay listen_port <-> `to` with impairments `up` (client -> to) and `down` (to -> client).

    `port` is the bound listen port (pass listen_port=0 for an ephemeral one). Run with `start()` (thread)
    or `run()` (blocking until `stop()`)."""

    def __init__(
        self,
        listen_port: int,
        to: tuple[str, int],
        up: ImpairmentConfig | None = None,
        down: ImpairmentConfig | None = None,
        seed: int | None = None,
        listen_host: str = "127.0.0.1",
        allow_remote: bool = False,
    ) -> None:
        self.to = (_check_loopback(to[0], allow_remote), int(to[1]))
        _check_loopback(listen_host, allow_remote)
        base = random.Random(seed)
        s_up, s_down = (base.getrandbits(64), base.getrandbits(64)) if seed is not None else (None, None)
        self.up = Impairment(up or ImpairmentConfig(), s_up)
        self.down = Impairment(down or up or ImpairmentConfig(), s_down)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((listen_host, int(listen_port)))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.clients: dict[tuple[str, int], _Client] = {}
        self._by_sock: dict[socket.socket, _Client] = {}
        self._queue: list[_Due] = []
        self._n = 0
        self._stop = threading.Event()
        self._closed = False

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.sock.close()
        for c in self.clients.values():
            c.sock.close()
        self.clients.clear()
        self._by_sock.clear()

    def _client(self, addr: tuple[str, int], now: float) -> _Client:
        c = self.clients.get(addr)
        if c is None:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1" if ipaddress.ip_address(self.to[0]).is_loopback else "0.0.0.0", 0))
            s.setblocking(False)
            c = self.clients[addr] = _Client(addr, s, now)
            self._by_sock[s] = c
        c.seen = now
        return c

    def _enqueue(self, imp: Impairment, now: float, data: bytes, sock, dest) -> None:
        for t, d in imp.process(now, data):
            if len(self._queue) >= MAX_QUEUE:
                imp.stats.overflow += 1
                continue
            self._n += 1
            heapq.heappush(self._queue, _Due(t, self._n, d, sock, dest, imp))

    def _flush(self, now: float) -> None:
        while self._queue and self._queue[0].t <= now:
            due = heapq.heappop(self._queue)
            try:
                due.sock.sendto(due.data, due.dest)
                due.imp.stats.delivered += 1
            except OSError:
                due.imp.stats.send_errors += 1

    def _read(self, sock: socket.socket, now: float) -> None:
        for _ in range(1000):
            try:
                data, addr = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable from a peer that went away
                return
            if sock is self.sock:
                c = self._client(addr, now)
                self._enqueue(self.up, now, data, c.sock, self.to)
            else:
                c = self._by_sock.get(sock)
                if c is not None:
                    self._enqueue(self.down, now, data, self.sock, c.addr)

    def _expire(self, now: float) -> None:
        for addr, c in list(self.clients.items()):
            if now - c.seen > CLIENT_TIMEOUT_S and not any(d.sock is c.sock for d in self._queue):
                del self.clients[addr]
                del self._by_sock[c.sock]
                c.sock.close()

    def step(self, max_wait: float = 0.05) -> None:
        """Wait for input or the next delivery (at most `max_wait` s), then relay what is due."""
        now = time.monotonic()
        wait = max_wait if not self._queue else min(max_wait, max(0.0, self._queue[0].t - now))
        socks = [self.sock, *self._by_sock]
        ready, _, _ = select.select(socks, [], [], wait)
        now = time.monotonic()
        for s in ready:
            self._read(s, now)
        self._flush(now)
        self._expire(now)

    def run(self) -> None:
        try:
            while not self._stop.is_set():
                self.step()
        finally:
            self.close()


class TcpRelay(_Runner):
    """TCP relay listen_port -> `to`: each accepted connection gets its own upstream connection; bytes are
    held `delay` s and the whole relay stalls (nothing forwarded either way) for `stall` s every
    `stall_every` s (0 = never). Byte order is kept (TCP); no loss."""

    def __init__(
        self,
        listen_port: int,
        to: tuple[str, int],
        delay: float = 0.0,
        stall_every: float = 0.0,
        stall: float = 0.0,
        listen_host: str = "127.0.0.1",
        allow_remote: bool = False,
    ) -> None:
        if not (delay >= 0 and stall_every >= 0 and stall >= 0):
            raise ValueError("delay, stall_every and stall must be >= 0 s")
        self.to = (_check_loopback(to[0], allow_remote), int(to[1]))
        _check_loopback(listen_host, allow_remote)
        self.delay, self.stall_every, self.stall = float(delay), float(stall_every), float(stall)
        self.lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.lsock.bind((listen_host, int(listen_port)))
        self.lsock.listen(8)
        self.lsock.setblocking(False)
        self.port = self.lsock.getsockname()[1]
        self._peer: dict[socket.socket, socket.socket] = {}
        self._pending: dict[socket.socket, list[tuple[float, bytes]]] = {}  # keyed by destination socket
        self._t0 = time.monotonic()
        self.stats = {"connections": 0, "bytes_up": 0, "bytes_down": 0, "stalls": 0}
        self._stalled = False
        self._up_socks: set[socket.socket] = set()
        self._stop = threading.Event()
        self._closed = False

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.lsock.close()
        for s in list(self._peer):
            s.close()
        self._peer.clear()

    def stalled(self, now: float) -> bool:
        if self.stall_every <= 0 or self.stall <= 0:
            return False
        return (now - self._t0) % self.stall_every >= self.stall_every - self.stall

    def _drop(self, s: socket.socket) -> None:
        other = self._peer.pop(s, None)
        self._pending.pop(s, None)
        self._up_socks.discard(s)
        s.close()
        if other is not None:
            self._peer.pop(other, None)
            self._pending.pop(other, None)
            self._up_socks.discard(other)
            other.close()

    def _accept(self) -> None:
        try:
            c, _ = self.lsock.accept()
        except OSError:
            return
        try:
            u = socket.create_connection(self.to, timeout=2.0)
        except OSError:
            c.close()
            return
        for s in (c, u):
            s.setblocking(False)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._peer[c], self._peer[u] = u, c
        self._pending[c], self._pending[u] = [], []
        self.stats["connections"] += 1
        self._up_socks.add(u)

    def step(self, max_wait: float = 0.01) -> None:
        now = time.monotonic()
        stalled = self.stalled(now)
        if stalled and not self._stalled:
            self.stats["stalls"] += 1
        self._stalled = stalled
        rs = [self.lsock] + ([] if stalled else list(self._peer))
        wait = max_wait
        if not stalled:
            due = [q[0][0] for q in self._pending.values() if q]
            if due:
                wait = min(max_wait, max(0.0, min(due) - now))
        ready, _, _ = select.select(rs, [], [], wait)
        now = time.monotonic()
        for s in ready:
            if s is self.lsock:
                self._accept()
                continue
            if s not in self._peer:
                continue
            try:
                data = s.recv(65536)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                data = b""
            if not data:
                self._drop(s)
                continue
            dest = self._peer[s]
            self._pending[dest].append((now + self.delay, data))
            key = "bytes_up" if dest in self._up_socks else "bytes_down"
            self.stats[key] += len(data)
        if stalled:
            return
        for dest, q in list(self._pending.items()):
            while q and q[0][0] <= now:
                t, data = q[0]
                try:
                    n = dest.send(data)
                except (BlockingIOError, InterruptedError):
                    break  # the receiver is slow: keep the rest for the next step
                except OSError:
                    self._drop(dest)
                    break
                if n < len(data):
                    q[0] = (t, data[n:])
                    break
                q.pop(0)

    def run(self) -> None:
        try:
            while not self._stop.is_set():
                self.step()
        finally:
            self.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m hil.devtools.relay", description=__doc__.split("\n\n")[0])
    p.add_argument("--listen", required=True, type=int, help="local port to listen on (127.0.0.1)")
    p.add_argument("--to", required=True, help="HOST:PORT to relay to")
    p.add_argument("--tcp", action="store_true", help="TCP relay (delay and stalls) instead of UDP")
    p.add_argument("--loss", type=float, default=0.0, help="UDP: drop probability per datagram")
    p.add_argument("--delay-ms", type=float, default=0.0, help="one-way delay, ms")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="UDP: delay varies uniformly by +-this, ms")
    p.add_argument("--reorder", type=float, default=0.0, help="UDP: probability a datagram is held back")
    p.add_argument("--duplicate", type=float, default=0.0, help="UDP: probability a datagram is sent twice")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: fresh each run)")
    p.add_argument("--stall-every-s", type=float, default=0.0, help="TCP: stall every S seconds")
    p.add_argument("--stall-ms", type=float, default=0.0, help="TCP: length of each stall, ms")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds")
    p.add_argument("--allow-remote", action="store_true", help="allow non-loopback addresses")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        to = parse_hostport(args.to)
        if args.tcp:
            relay: UdpRelay | TcpRelay = TcpRelay(
                args.listen,
                to,
                args.delay_ms / 1000.0,
                args.stall_every_s,
                args.stall_ms / 1000.0,
                allow_remote=args.allow_remote,
            )
        else:
            cfg = ImpairmentConfig(
                args.loss, args.delay_ms / 1000.0, args.jitter_ms / 1000.0, args.reorder, args.duplicate
            )
            relay = UdpRelay(args.listen, to, cfg, seed=args.seed, allow_remote=args.allow_remote)
    except (ValueError, OSError) as exc:
        print(f"hil.devtools.relay: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, lambda *_: relay._stop.set())
    kind = "tcp" if args.tcp else "udp"
    print(f"relay {kind} 127.0.0.1:{relay.port} -> {to[0]}:{to[1]} ready", flush=True)
    end = time.monotonic() + args.duration if args.duration else None
    try:
        while not relay._stop.is_set() and (end is None or time.monotonic() < end):
            relay.step()
    except KeyboardInterrupt:
        pass
    finally:
        if isinstance(relay, UdpRelay):
            print(f"relay up {relay.up.stats} down {relay.down.stats}", flush=True)
        else:
            print(f"relay {relay.stats}", flush=True)
        relay.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
