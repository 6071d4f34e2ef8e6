"""Serial transport: ``serial:DEVICE:BAUD`` (e.g. ``serial:/dev/ttyACM0:921600``), a MAVLink port on a UART.

Both sides: the serving side (the simulator's HIL link to a flight controller in HITL, the autopilot's GCS
face on a telemetry radio) is a ``SerialServer`` over a ``SerialPort``; the client side (the autopilot's HIL
link) is a ``SerialStream``, the socket-like stream the HIL client reads.

A UART moves ``baud / 10`` bytes per second (8N1: a start bit, 8 data bits, a stop bit), and it has no
flow control here. ``SerialPort`` therefore paces its writes to that byte budget itself (a token bucket of
BURST_S of link time), so the kernel's buffer never hides a backlog: what the link cannot carry waits in a
queue bounded to QUEUE_S of link time, and a write that does not fit is dropped whole (never half a MAVLink
frame) and counted. ``SerialPort.stats()`` says the budget, the offered load and what was queued and
dropped, so a too-slow link is visible instead of silently late. (Over USB CDC-ACM, a PX4 board's USB port,
the baud rate is nominal and the real rate higher: pacing at the nominal rate is then merely conservative.)

Reconnect rules, as TCP's: a device that disappears (USB unplugged: a read returns end of file or EIO) is
closed and counted (``disconnects``); it is reopened every REOPEN_S while it is away, and its return is
counted (``connections``) and reported as a new client by ``SerialServer.poll``. A serial line has no
connection, so the server also reports a new client when bytes arrive after PEER_SILENCE_S of silence (a
board that was reset or a GCS that was restarted): the HIL server then resets its parser and, in lockstep,
re-sends the step it waits on.

pyserial is an optional dependency (``pip install pyserial``): it is imported only when a serial endpoint
is opened, so the rest of the link works without it, and its absence is one clear line (``SerialMissing``).
It opens and configures the port (baud, raw mode, an exclusive lock); the I/O is plain non-blocking
``os.read``/``os.write`` on its file descriptor (pyserial's non-blocking write spins on EAGAIN).
"""

from __future__ import annotations

import errno
import importlib
import os
import select
import time
from collections.abc import Callable
from dataclasses import dataclass

BITS_PER_BYTE = 10  # 8N1 framing: start bit + 8 data bits + stop bit per byte on the wire
# a write burst of at most 20 ms of link time: the loops that pump the port poll every 4 ms (the HIL period)
# and may be late by a few periods on a loaded machine; bursts bigger than that would only add latency
BURST_S = 0.02
MIN_BURST_BYTES = 64  # one USB full-speed bulk packet: the smallest useful write
# what waits beyond the budget is bounded to 100 ms of link time: a HIL_SENSOR older than that is stale for
# any estimator (25 IMU periods at 250 Hz), so it is better dropped and counted than delivered late
QUEUE_S = 0.1
MIN_QUEUE_BYTES = 512  # room for a few whole messages even on a 9600-baud link
REOPEN_S = 0.5  # while the device is away, try to reopen it this often
PEER_SILENCE_S = 2.0  # bytes after this long a silence are a new peer (PX4 sends HEARTBEAT at 1 Hz)
LOAD_WINDOW_S = 1.0  # the offered load is measured over windows of this length
READ_SIZE = 65536
_GONE = (errno.EIO, errno.ENXIO, errno.ENODEV, errno.EBADF, errno.EPIPE)


def read_tty(fd: int) -> bytes:
    """What waits on a tty (b"" when nothing); OSError when the device hung up or went away.

    A raw tty (VMIN = VTIME = 0, as pyserial sets it) reads b"" both when nothing waits and after a hang-up,
    so poll() tells them apart: POLLHUP/POLLERR/POLLNVAL is a hang-up, as is b"" after POLLIN."""
    p = select.poll()
    p.register(fd, select.POLLIN)
    events = p.poll(0)
    ev = events[0][1] if events else 0
    if ev & (select.POLLHUP | select.POLLERR | select.POLLNVAL) and not ev & select.POLLIN:
        raise OSError(errno.EIO, "hung up")
    if not ev & select.POLLIN:
        return b""
    chunks = []
    while True:
        try:
            data = os.read(fd, READ_SIZE)
        except (BlockingIOError, InterruptedError):
            break
        if not data:
            if not chunks:  # readable, yet nothing: the end of file of a hang-up
                raise OSError(errno.EIO, "hung up")
            break
        chunks.append(data)
        if len(data) < READ_SIZE:
            break
    return b"".join(chunks)


class SerialMissing(RuntimeError):
    """A serial endpoint was opened but pyserial is not installed."""


def load_pyserial():
    """The ``serial`` module of pyserial, imported here lazily because it is an optional dependency."""
    try:
        return importlib.import_module("serial")
    except ImportError:
        raise SerialMissing(
            "serial endpoints need pyserial, an optional dependency: pip install pyserial"
        ) from None


def byte_budget(baud: int) -> float:
    """Bytes per second a UART at ``baud`` carries each way (8N1)."""
    return float(baud) / BITS_PER_BYTE


def open_pyserial(device: str, baud: int, exclusive: bool = True):
    """Open ``device`` with pyserial at ``baud`` (raw, non-blocking). OSError (pyserial's SerialException
    is one) with the device named when it cannot be opened."""
    serial = load_pyserial()
    kw = {"exclusive": True} if exclusive and "://" not in device else {}
    return serial.serial_for_url(device, baudrate=int(baud), timeout=0, write_timeout=0, **kw)


@dataclass
class SerialStats:
    """What a serial port did: bytes each way, what the budget forced to wait or drop, opens and losses."""

    bytes_in: int = 0
    bytes_out: int = 0
    bytes_offered: int = 0  # handed to write(), sent or not
    bytes_dropped: int = 0  # whole writes refused because the queue was full (or the port away)
    writes_dropped: int = 0
    queued: int = 0  # bytes waiting for the budget now
    peak_queued: int = 0
    connections: int = 0  # opens (the first one and every return of the device)
    disconnects: int = 0  # the device went away (EOF, EIO)
    load: float = 0.0  # offered bytes / budget over the last full LOAD_WINDOW_S (1.0 = the link is full)

    @property
    def over_budget(self) -> bool:
        return self.load > 1.0

    def status_parts(self) -> list[str]:
        """The status-line fields of the link (vehicle_sim's status line, the GCS face's)."""
        parts = [
            f"link_load={self.load:.2f}",
            f"link_queued={self.queued}",
            f"link_dropped={self.bytes_dropped}",
        ]
        if self.over_budget:
            parts.append("link=OVER-BUDGET")
        return parts


class SerialPort:
    """A serial device paced to its baud rate's byte budget, reopened when it comes back.

    ``opener(device, baud)`` returns a pyserial-like port with ``fileno()`` and ``close()`` (open_pyserial by
    default); ``clock`` is the monotonic clock (tests pass their own). The first open raises (OSError or
    SerialMissing, one line naming the device); later losses are counted, never raised.
    """

    def __init__(
        self,
        device: str,
        baud: int,
        opener: Callable | None = None,
        clock: Callable[[], float] = time.monotonic,
        queue_s: float = QUEUE_S,
    ) -> None:
        self.device, self.baud = device, int(baud)
        self.budget = byte_budget(baud)  # bytes per second
        self.burst = max(MIN_BURST_BYTES, self.budget * BURST_S)
        self.queue_limit = max(MIN_QUEUE_BYTES, int(self.budget * queue_s))
        self._opener = opener or open_pyserial
        self._clock = clock
        self._port = None
        self._fd = -1
        self._pending = bytearray()
        self._tokens = self.burst
        self._last = clock()
        self._next_open = 0.0
        self._window0, self._window_bytes = self._last, 0
        self.stats = SerialStats()
        self.last_error = ""
        self._open(raise_errors=True)

    # -- the device
    @property
    def is_open(self) -> bool:
        return self._port is not None

    def fileno(self) -> int:
        return self._fd

    def _open(self, raise_errors: bool = False) -> bool:
        try:
            port = self._opener(self.device, self.baud)
            fd = port.fileno()
        except SerialMissing:
            raise
        except (OSError, ValueError) as exc:
            self.last_error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            if raise_errors:
                raise OSError(
                    getattr(exc, "errno", None) or errno.ENODEV,
                    f"cannot open serial device {self.device} at {self.baud} baud: {self.last_error}",
                ) from None
            self._next_open = self._clock() + REOPEN_S
            return False
        os.set_blocking(fd, False)
        self._port, self._fd = port, fd
        self._pending.clear()
        self._tokens, self._last = self.burst, self._clock()
        self.stats.connections += 1
        return True

    def _lost(self, why: str) -> None:
        self.last_error = why
        port, self._port, self._fd = self._port, None, -1
        self.stats.disconnects += 1
        self.stats.queued = 0
        self._pending.clear()
        self._next_open = self._clock() + REOPEN_S
        try:
            port.close()
        except (OSError, ValueError):
            pass

    def reopen_due(self) -> bool:
        """While the device is away: try to reopen it (every REOPEN_S). True when it just came back."""
        if self._port is not None or self._clock() < self._next_open:
            return False
        return self._open()

    def close(self) -> None:
        if self._port is not None:
            port, self._port, self._fd = self._port, None, -1
            try:
                port.close()
            except (OSError, ValueError):
                pass

    # -- bytes
    def read(self) -> bytes:
        """What arrived (non-blocking; b"" when nothing). A vanished device is closed and counted."""
        if self._port is None:
            return b""
        try:
            out = read_tty(self._fd)
        except OSError as exc:
            self._lost(f"{self.device}: {exc.strerror or exc}")
            return b""
        self.stats.bytes_in += len(out)
        return out

    def write(self, data: bytes) -> bool:
        """Queue ``data`` whole and send what the budget allows now. False (counted as dropped) when the
        device is away or the queue would exceed its bound."""
        n = len(data)
        st = self.stats
        st.bytes_offered += n
        self._window_bytes += n
        if self._port is None:
            st.bytes_dropped += n
            st.writes_dropped += 1
            return False
        self.pump()
        if self._pending and len(self._pending) + n > self.queue_limit:
            st.bytes_dropped += n
            st.writes_dropped += 1
            return False
        self._pending += data
        self.pump()
        return True

    def pump(self) -> int:
        """Write what the byte budget allows of the queue now; returns the bytes written."""
        now = self._clock()
        self._roll_window(now)
        self._tokens = min(self.burst, self._tokens + (now - self._last) * self.budget)
        self._last = now
        written = 0
        if self._port is not None and self._pending and self._tokens >= 1.0:
            k = min(len(self._pending), int(self._tokens))
            try:
                written = os.write(self._fd, self._pending[:k])
            except (BlockingIOError, InterruptedError):
                written = 0
            except OSError as exc:
                if exc.errno in _GONE:
                    self._lost(f"{self.device}: {exc.strerror}")
                return 0
            del self._pending[:written]
            self._tokens -= written
            self.stats.bytes_out += written
        st = self.stats
        st.queued = len(self._pending)
        st.peak_queued = max(st.peak_queued, st.queued)
        return written

    def _roll_window(self, now: float) -> None:
        span = now - self._window0
        if span >= LOAD_WINDOW_S:
            self.stats.load = self._window_bytes / (self.budget * span)
            self._window0, self._window_bytes = now, 0


class SerialServer:
    """The serving side of a serial link (``poll(timeout) -> (bytes, new)``, ``send``, ``close``), as
    TcpServer's: one peer, the device; see the module doc for what "new" means on a line with no connection.
    """

    def __init__(self, endpoint, opener: Callable | None = None, clock: Callable[[], float] = time.monotonic):
        self.endpoint = endpoint
        self.port = SerialPort(endpoint.host, endpoint.port, opener=opener, clock=clock)
        self._clock = clock
        self._heard = -1e18  # when bytes last arrived
        self._reopened = True  # the first poll reports the open port as a new client
        self.peer: str | None = None  # the device while bytes come from it
        self._over = False  # the last load window was over the budget (a notice on each change)
        self._was_open = True
        self._notices: list[str] = []

    @property
    def address(self) -> tuple[str, int]:
        return (self.endpoint.host, self.endpoint.port)

    @property
    def connected(self) -> bool:
        return self.port.is_open

    @property
    def connections(self) -> int:
        return self.port.stats.connections

    @property
    def disconnects(self) -> int:
        return self.port.stats.disconnects

    def fds(self) -> list[int]:
        fd = self.port.fileno()
        return [fd] if fd >= 0 else []

    def stats(self) -> SerialStats:
        return self.port.stats

    def notices(self) -> list[str]:
        """One-line notices since the last call: the link went over its byte budget or back under it, the
        device went away or came back."""
        st, out = self.port.stats, self._notices
        self._notices = []
        if st.over_budget != self._over:
            self._over = st.over_budget
            b = self.port.budget
            if self._over:
                out.append(
                    f"{self.endpoint}: over its byte budget: offered {st.load * b / 1000:.1f} kB/s, the line "
                    f"carries {b / 1000:.1f} kB/s (baud/10); whole writes are dropped (link_dropped); use a "
                    "faster baud rate or a leaner message set"
                )
            else:
                out.append(f"{self.endpoint}: within its byte budget again (load {st.load:.2f})")
        return out

    def _track_open(self) -> None:
        is_open = self.port.is_open
        if is_open != self._was_open:
            self._was_open = is_open
            n = self.port.stats.connections
            self._notices.append(
                f"{self.endpoint}: device back (open #{n})"
                if is_open
                else f"{self.endpoint}: device lost ({self.port.last_error}); reopening it every {REOPEN_S} s"
            )

    def poll(self, timeout_s: float = 0.0) -> tuple[bytes, bool]:
        """Wait up to ``timeout_s`` for bytes, send what the budget allows. Returns (bytes, new peer?)."""
        port = self.port
        self._track_open()
        if not port.is_open:
            if port.reopen_due():
                self._reopened = True
            elif timeout_s > 0:
                time.sleep(min(timeout_s, REOPEN_S))
                self._reopened = port.reopen_due()
            if not port.is_open:
                return b"", False
        if timeout_s > 0:
            try:
                select.select([port.fileno()], [], [], timeout_s)
            except (OSError, ValueError, InterruptedError):
                pass
        port.pump()
        data = port.read()
        now = self._clock()
        self._track_open()
        new, self._reopened = self._reopened and port.is_open, False
        if data:
            new = new or now - self._heard >= PEER_SILENCE_S
            self._heard = now
            self.peer = port.device
        elif not port.is_open:
            self.peer = None
        return data, new

    def send(self, data: bytes) -> bool:
        """Queue ``data`` for the device (whole); False when the device is away or the link is full."""
        return self.port.write(data)

    def close(self) -> None:
        self.port.close()


class SerialStream:
    """A serial port seen as the non-blocking byte stream of a socket (recv, send, sendall, fileno).

    Writes are not paced here (the HIL client's answers are a few kB/s); ``sendall`` waits at most
    SENDALL_TIMEOUT_S for room, then raises TimeoutError (an OSError: the client closes and reconnects).
    """

    SENDALL_TIMEOUT_S = 0.5

    def __init__(self, port) -> None:
        self._port = port
        self._fd = port.fileno()
        os.set_blocking(self._fd, False)
        self._blocking = False

    def fileno(self) -> int:
        return self._fd

    def setblocking(self, flag: bool) -> None:
        self._blocking = bool(flag)

    def recv(self, n: int) -> bytes:
        """Bytes waiting (BlockingIOError when none, as a socket's); b"" when the device went away."""
        try:
            data = read_tty(self._fd)
        except OSError:
            return b""  # a socket's closed peer, for the caller: it closes and reconnects
        if not data:
            raise BlockingIOError
        return data

    def send(self, data: bytes) -> int:
        if self._blocking:
            self.sendall(data)
            return len(data)
        return os.write(self._fd, data)

    def sendall(self, data: bytes) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + self.SENDALL_TIMEOUT_S
        while view:
            try:
                view = view[os.write(self._fd, view) :]
            except (BlockingIOError, InterruptedError):
                left = deadline - time.monotonic()
                if left <= 0 or not select.select([], [self._fd], [], left)[1]:
                    raise TimeoutError(f"serial write stalled for {self.SENDALL_TIMEOUT_S} s") from None

    def close(self) -> None:
        self._port.close()


class SerialTransport:
    """``serial:DEVICE:BAUD``: ``endpoint.host`` the device (or pyserial URL), ``endpoint.port`` the baud."""

    address = "DEVICE:BAUD"
    datagram = False
    serves = connects = True

    def serve(self, endpoint) -> SerialServer:
        return SerialServer(endpoint)

    def connect(self, endpoint) -> SerialStream:
        try:
            port = open_pyserial(endpoint.host, endpoint.port)
            return SerialStream(port)
        except (ValueError, AttributeError, NotImplementedError) as exc:
            raise OSError(errno.ENODEV, f"{endpoint}: {exc}") from None


SERIAL = SerialTransport()
