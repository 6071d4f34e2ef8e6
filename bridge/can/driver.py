"""The CanBus base class and the dronecan-compatible driver it hands out.

A `CanBus` owns one transport (a multicast socket pair, a SocketCAN socket, or an in-process channel). It
hands out any number of `BusDriver`s: subclasses of `dronecan.driver.common.AbstractDriver`, so a
`dronecan.node.Node(driver, node_id=..)` can sit on each. A frame sent through one driver goes to the wire
and to every *other* driver of the same bus, as on a real bus where every node hears every frame but its
own. Frames read from the wire are queued on every driver.

Reading is pull-based and single-threaded: `pump()` drains the transport without blocking; a driver's
`receive(timeout)` pumps, then waits on `fileno()` with select. No background thread or subprocess.
"""

from __future__ import annotations

import select
import threading
import time
from abc import ABC, abstractmethod
from collections import deque

from dronecan.driver.common import AbstractDriver, CANFrame, DriverError

#: Largest payload of a classic CAN frame and of a CAN FD frame (bytes).
CAN_MAX_DATA = 8
CANFD_MAX_DATA = 64
#: Valid CAN FD payload lengths above 8 bytes (DLC 9..15).
CANFD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
#: Per-driver receive queue bound: a driver nobody reads drops its oldest frames instead of growing.
DRIVER_QUEUE_LEN = 20000


class CanBusError(DriverError):
    """A bus could not be opened or used (the message says why, in one line)."""


def check_frame(frame: CANFrame) -> None:
    """Raise CanBusError unless `frame` is sendable: id fits its format, payload length valid."""
    limit = 0x1FFFFFFF if frame.extended else 0x7FF
    if not 0 <= int(frame.id) <= limit:
        raise CanBusError(
            f"CAN id {frame.id:#x} out of range for {'extended' if frame.extended else 'base'} id"
        )
    n = len(frame.data)
    if frame.canfd:
        if n not in CANFD_LENGTHS:
            raise CanBusError(f"CAN FD payload of {n} bytes is not a valid FD length")
    elif n > CAN_MAX_DATA:
        raise CanBusError(f"classic CAN payload of {n} bytes exceeds 8")


class BusDriver(AbstractDriver):
    """A dronecan driver on a shared CanBus: one per dronecan Node (or per reader)."""

    def __init__(self, bus: CanBus) -> None:
        super().__init__()
        self.bus = bus
        self.queue: deque[CANFrame] = deque(maxlen=DRIVER_QUEUE_LEN)
        self.dropped = 0
        self.closed = False

    def _enqueue(self, frame: CANFrame) -> None:
        if len(self.queue) == self.queue.maxlen:
            self.dropped += 1
        self.queue.append(frame)

    def fileno(self) -> int:
        """Descriptor that becomes readable when the bus has wire traffic (select/poll)."""
        return self.bus.fileno()

    def pending(self) -> int:
        """Frames queued for this driver (after the last pump)."""
        return len(self.queue)

    def send_frame(self, frame: CANFrame) -> None:
        if self.closed:
            raise CanBusError(f"driver on {self.bus.spec} is closed")
        check_frame(frame)
        self._tx_hook(frame)
        self.bus.transmit(frame, origin=self)

    def send_transfer(self, can_id: int, datas, extended: bool = True) -> None:
        """The frames of one transfer in order, as ``send(can_id, data, extended)`` of each would send them,
        stamped with one clock reading (datas: the frames' payload bytes)."""
        if self.closed:
            raise CanBusError(f"driver on {self.bus.spec} is closed")
        mono, real = time.monotonic(), time.time()
        transmit = self.bus.transmit
        for data in datas:
            frame = CANFrame(can_id, bytearray(data), extended, mono, real)
            check_frame(frame)
            self._tx_hook(frame)
            transmit(frame, origin=self)

    def receive(self, timeout: float | None = None) -> CANFrame | None:
        """Next frame or None. timeout 0: never blocks; None: blocks until a frame arrives (seconds)."""
        if not self.queue:
            self.bus.pump()
        if not self.queue and timeout != 0:
            deadline = None if timeout is None else time.monotonic() + timeout
            while not self.queue and not self.closed:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    break
                self.bus.wait(left if left is not None else 1.0)
                self.bus.pump()
        if not self.queue:
            return None
        frame = self.queue.popleft()
        self._rx_hook(frame)
        return frame

    def queued(self) -> CANFrame | None:
        """The next frame already queued for this driver (no transport read), or None."""
        if not self.queue:
            return None
        frame = self.queue.popleft()
        self._rx_hook(frame)  # dronecan's AbstractDriver hook of this driver: its IO hooks see the frame
        return frame

    def receive_all(self) -> list[CANFrame]:
        """Every frame available now, never blocking: the queue, then one pump of the transport (what a
        loop of ``receive(0)`` until None returns, with one empty read of the transport instead of two)."""
        q = self.queue
        self.bus.pump()
        if not q:
            return []
        out = list(q)
        q.clear()
        for frame in out:
            self._rx_hook(frame)
        return out

    def close(self) -> None:
        """Detach from the bus (the bus itself stays open; close it with CanBus.close)."""
        if not self.closed:
            self.closed = True
            self.bus.detach(self)


class CanBus(ABC):
    """A CAN bus of one transport shared by local drivers.

    counters: rx_frames (from the wire), tx_frames (to the wire), malformed (bad packets from the wire,
    e.g. bad magic/CRC/length on mcast), tx_errors, dropped (driver queue overflow).
    """

    spec: str
    #: how a spec of this backend reads (for errors and help), e.g. "virtual:NAME"
    spec_syntax: str = "NAME:ARG"

    def __init__(self, spec: str) -> None:
        self.spec = spec
        self.counters: dict[str, int] = {"rx_frames": 0, "tx_frames": 0, "malformed": 0, "tx_errors": 0}
        self._drivers: list[BusDriver] = []
        self._lock = threading.RLock()
        self.closed = False

    @classmethod
    def from_spec(cls, arg: str) -> CanBus:
        """Open the bus named by the text after ``NAME:`` in a spec (a backend with a structured argument
        overrides this to parse it)."""
        return cls(arg.strip())

    # --- transport (subclasses) ---
    @abstractmethod
    def _wire_send(self, frame: CANFrame) -> None:
        """Put one frame on the transport."""

    @abstractmethod
    def _wire_recv(self) -> list[CANFrame]:
        """All frames available now from the transport (never blocks); counts malformed packets."""

    @abstractmethod
    def fileno(self) -> int:
        """Descriptor readable when `_wire_recv` has something (for select/poll)."""

    def _close_transport(self) -> None:  # noqa: B027 - optional hook
        """Release the transport."""

    # --- public ---
    def driver(self) -> BusDriver:
        """A new dronecan-compatible driver on this bus."""
        if self.closed:
            raise CanBusError(f"bus {self.spec} is closed")
        d = BusDriver(self)
        with self._lock:
            self._drivers.append(d)
        return d

    def detach(self, driver: BusDriver) -> None:
        with self._lock:
            if driver in self._drivers:
                self._drivers.remove(driver)

    def transmit(self, frame: CANFrame, origin: BusDriver | None = None) -> None:
        """Send `frame` to the wire and to every local driver except `origin`."""
        if self.closed:
            raise CanBusError(f"bus {self.spec} is closed")
        with self._lock:
            try:
                self._wire_send(frame)
            except OSError as ex:
                self.counters["tx_errors"] += 1
                raise CanBusError(f"send on {self.spec} failed: {ex}") from ex
            self.counters["tx_frames"] += 1
            for d in self._drivers:
                if d is not origin:
                    d._enqueue(frame)

    def pump(self) -> int:
        """Move every frame available on the transport to all local drivers; returns the count."""
        if self.closed:
            return 0
        with self._lock:
            frames = self._wire_recv()
            if frames:
                self.counters["rx_frames"] += len(frames)
                for d in self._drivers:
                    for f in frames:
                        d._enqueue(f)
            return len(frames)

    def wait(self, timeout: float | None) -> bool:
        """Block until the transport is readable or `timeout` s pass; True if readable."""
        if self.closed:
            return False
        try:
            r, _, _ = select.select([self.fileno()], [], [], timeout)
        except (OSError, ValueError):
            return False
        return bool(r)

    @property
    def dropped(self) -> int:
        return sum(d.dropped for d in self._drivers)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        with self._lock:
            for d in self._drivers:
                d.closed = True
            self._drivers.clear()
            self._close_transport()

    def __enter__(self) -> CanBus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.spec}>"
