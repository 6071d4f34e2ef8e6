"""The CanBus base class and the dronecan-compatible driver it hands out.

A `CanBus` owns one transport (a multicast socket pair, a SocketCAN socket, or an in-process channel). It
hands out any number of `BusDriver`s: subclasses of `dronecan.driver.common.AbstractDriver`, so a
`dronecan.node.Node(driver, node_id=..)` can sit on each. A frame sent through one driver goes to the wire
and to every *other* driver of the same bus, as on a real bus where every node hears every frame but its
own. Frames read from the wire are queued on every driver.

Reading is pull-based and single-threaded: `pump()` drains the transport without blocking; a driver's
`receive(timeout)` pumps, then waits on `fileno()` with select (a backend without a descriptor, fileno()
-1, is polled: `wait` sleeps POLL_PERIOD_S slices).

`receive_packed` reads the same frames into arrays (`PackedFrames`); a transport that can fills them straight
from its read (mcast, when the driver is its bus's only one: no frame object per frame).

Faults never raise out of `transmit`: a frame the transport refuses (ENOBUFS: the interface's queue or the
adapter is full; ENETDOWN/ENODEV/EIO: the interface is down or the adapter gone; anything else) is counted
by kind, remembered in `last_error` and dropped, as a real controller drops what it cannot send, and
`transmit` returns False. Error frames (SocketCAN's CAN_ERR_*) and receive errors are counted the same way
and move `state` (ok, error-warning, error-passive, bus-off, down). `health()` is the snapshot the
autopilot's CAN failsafe and its status line read (autopilot.io.esc_feedback).
"""

from __future__ import annotations

import errno
import select
import threading
import time
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass

import numpy as np
from dronecan.driver.common import AbstractDriver, CANFrame, DriverError

#: Largest payload of a classic CAN frame and of a CAN FD frame (bytes).
CAN_MAX_DATA = 8
CANFD_MAX_DATA = 64
#: Valid CAN FD payload lengths above 8 bytes (DLC 9..15).
CANFD_LENGTHS = frozenset((*range(9), 12, 16, 20, 24, 32, 48, 64))
#: Per-driver receive queue bound: a driver nobody reads drops its oldest frames instead of growing.
DRIVER_QUEUE_LEN = 20000
#: A backend without a descriptor is polled this often while a reader waits (s): 1 ms, a quarter of the
#: autopilot's 4 ms CAN poll period (autopilot.app.CAN_POLL_PERIOD_S), so waiting adds <= 1 ms of latency.
POLL_PERIOD_S = 0.001

#: errno values of a send that mean "the interface is down or gone" (ip link set down, adapter unplugged)
DOWN_ERRNOS = frozenset({errno.ENETDOWN, errno.ENODEV, errno.ENXIO, errno.EIO, errno.ENETUNREACH})

# SocketCAN error frame classes (linux/can/error.h: the CAN id bits of a frame with CAN_ERR_FLAG)
CAN_ERR_CRTL = 0x004  # controller problems, detail in data[1]
CAN_ERR_BUSOFF = 0x040
CAN_ERR_RESTARTED = 0x100
# data[1] of a CAN_ERR_CRTL frame
CAN_ERR_CRTL_WARNING = 0x04 | 0x08  # RX or TX error counter reached the warning level (96)
CAN_ERR_CRTL_PASSIVE = 0x10 | 0x20  # RX or TX error counter reached the error-passive level (128)
CAN_ERR_CRTL_ACTIVE = 0x40  # back to error-active

#: PackedFrames.flags bits (the same as bridge.can.mcast's decode_batch flags)
PACKED_EXTENDED, PACKED_CANFD = 1, 2

#: Bus states, worst last (`CanBus.state`)
STATES = ("ok", "error-warning", "error-passive", "bus-off", "down")


def send_error_kind(ex: BaseException) -> str:
    """'enobufs' (no buffer space: queue or adapter full), 'down' (interface down or gone) or 'other', from
    an OSError's errno or python-can's CanError.error_code, of `ex` or of the exception it wraps (python-can
    and pyserial re-raise an OSError as their own error without its errno)."""
    code, seen = None, 0
    e: BaseException | None = ex
    while e is not None and code is None and seen < 8:
        code = getattr(e, "errno", None) or getattr(e, "error_code", None)
        e, seen = e.__cause__ or e.__context__, seen + 1
    if code == errno.ENOBUFS or code == errno.EAGAIN:
        return "enobufs"
    if code in DOWN_ERRNOS:
        return "down"
    return "other"


@dataclass(frozen=True, slots=True)
class BusHealth:
    """One reading of a bus's fault counters (monotonic counts since it opened) and its state."""

    tx_frames: int  # frames handed to the transport
    tx_errors: int  # frames the transport refused (every kind)
    tx_enobufs: int
    tx_down: int
    error_frames: int  # SocketCAN error frames received
    bus_off: int  # bus-off events (error frames with CAN_ERR_BUSOFF)
    rx_errors: int  # receive calls that failed
    state: str  # one of STATES
    last_error: str  # one line: the newest fault, '' before any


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


class WireFrame(CANFrame):
    """A CANFrame built by a transport or a batch send: the same attributes, without CANFrame.__init__'s two
    clock reads and list check per frame (the caller stamps a whole read or transfer with one reading)."""

    MAX_DATA_LENGTH = CAN_MAX_DATA

    def __init__(self, can_id, data, extended, ts_monotonic, ts_real, canfd=False) -> None:
        self.id, self.data, self.extended = can_id, data, extended
        self.ts_monotonic, self.ts_real, self.canfd = ts_monotonic, ts_real, canfd
        if canfd:
            self.MAX_DATA_LENGTH = CANFD_MAX_DATA


def check_data(can_id: int, n: int, extended: bool) -> None:
    """Raise CanBusError unless a classic frame of id ``can_id`` and ``n`` payload bytes is sendable."""
    if not 0 <= can_id <= (0x1FFFFFFF if extended else 0x7FF):
        raise CanBusError(f"CAN id {can_id:#x} out of range for {'extended' if extended else 'base'} id")
    if n > CAN_MAX_DATA:
        raise CanBusError(f"classic CAN payload of {n} bytes exceeds 8")


class PackedFrames:
    """Received CAN frames held in arrays (BusDriver.receive_packed): frame i < n has CAN id ``ids[i]``,
    flags ``flags[i]`` (PACKED_EXTENDED | PACKED_CANFD) and payload ``data[i, :lens[i]]`` (rows of
    CANFD_MAX_DATA bytes). The arrays grow (``reserve``) and are reused from read to read."""

    def __init__(self, capacity: int = 64) -> None:
        self.n = 0
        self._alloc(max(1, int(capacity)))

    def _alloc(self, cap: int) -> None:
        self.ids = np.zeros(cap, dtype=np.int64)
        self.flags = np.zeros(cap, dtype=np.int64)
        self.lens = np.zeros(cap, dtype=np.int64)
        self.data = np.zeros((cap, CANFD_MAX_DATA), dtype=np.uint8)

    @property
    def capacity(self) -> int:
        return self.ids.shape[0]

    def reserve(self, n: int) -> None:
        """Room for ``n`` frames, the first ``self.n`` kept."""
        if n > self.capacity:
            old = (self.ids, self.flags, self.lens, self.data)
            self._alloc(max(n, 2 * self.capacity))
            k = self.n
            for new, o in zip((self.ids, self.flags, self.lens, self.data), old, strict=True):
                new[:k] = o[:k]

    def fill(self, frames) -> int:
        """Hold ``frames`` (CANFrames) instead of what was held; returns their count."""
        self.n = 0
        self.reserve(len(frames))
        ids, flags, lens, data = self.ids, self.flags, self.lens, self.data
        for i, f in enumerate(frames):
            d = bytes(f.data)
            ids[i] = f.id
            flags[i] = (PACKED_EXTENDED if f.extended else 0) | (PACKED_CANFD if f.canfd else 0)
            lens[i] = len(d)
            data[i, : len(d)] = np.frombuffer(d, dtype=np.uint8)
        self.n = len(frames)
        return self.n

    def frame(self, i: int, ts_monotonic: float = 0.0, ts_real: float = 0.0) -> CANFrame:
        """Frame i as a CANFrame (for code that reads frame objects)."""
        fl = int(self.flags[i])
        data = bytearray(self.data[i, : int(self.lens[i])].tobytes())
        return WireFrame(
            int(self.ids[i]), data, bool(fl & PACKED_EXTENDED), ts_monotonic, ts_real, bool(fl & PACKED_CANFD)
        )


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

    def _enqueue_all(self, frames: list) -> None:
        """``_enqueue`` of each of ``frames`` in one call (the oldest beyond the bound dropped, counted)."""
        q = self.queue
        over = len(q) + len(frames) - DRIVER_QUEUE_LEN
        if over > 0:
            self.dropped += over
        q.extend(frames)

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

    def send_transfer(self, can_id: int, datas, extended: bool = True) -> int:
        """The classic frames of one transfer in order, as ``send(can_id, data, extended)`` of each would send
        them, in one bus call (CanBus.transmit_frames; datas: the frames' payload bytes). Returns how many
        the wire refused (counted by the bus, never raised); CanBusError for a frame that cannot be sent."""
        return self.send_frames([(can_id, d) for d in datas], extended)

    def send_frames(self, frames, extended: bool = True) -> int:
        """Classic frames ``[(can_id, data), ...]`` in order, in one bus call (CanBus.transmit_frames): what
        ``send`` of each sends. Returns how many the wire refused; CanBusError (nothing sent) for a frame
        that cannot be sent or a closed driver."""
        if self.closed:
            raise CanBusError(f"driver on {self.bus.spec} is closed")
        return self.bus.transmit_frames(frames, extended, self)

    def send_packed(self, ids, data, lens, n: int) -> int:
        """The first ``n`` classic extended frames of the arrays ``ids`` (int64 CAN ids), ``data`` (n x 8
        uint8) and ``lens`` (int64 byte counts) in order, in one bus call (CanBus.transmit_packed): what
        ``send_frames`` of them sends, built from the arrays (a compiled sender builds them there). Returns
        how many the wire refused; CanBusError (nothing sent) as send_frames."""
        if self.closed:
            raise CanBusError(f"driver on {self.bus.spec} is closed")
        return self.bus.transmit_packed(ids, data, lens, n, self)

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

    def receive_packed(self, out: PackedFrames) -> int:
        """``receive_all`` into ``out``'s arrays (what was held there replaced); returns the count. A
        transport that can read straight into the arrays does (bridge.can.mcast, when this driver is its
        bus's only one, with nothing queued and no IO hooks: no frame object at all); otherwise the frames
        of receive_all are copied in."""
        if not self.queue and not self._io_hooks:
            n = self.bus.pump_packed(self, out)
            if n is not None:
                return n
        return out.fill(self.receive_all())

    def close(self) -> None:
        """Detach from the bus (the bus itself stays open; close it with CanBus.close)."""
        if not self.closed:
            self.closed = True
            self.bus.detach(self)


class CanBus(ABC):
    """A CAN bus of one transport shared by local drivers.

    counters: rx_frames (from the wire), tx_frames (to the wire), malformed (bad packets from the wire,
    e.g. bad magic/CRC/length on mcast), tx_errors (frames the wire refused, all kinds) with its kinds
    tx_enobufs / tx_down / tx_other, error_frames, bus_off, rx_errors; dropped (driver queue overflow).
    """

    spec: str
    #: how a spec of this backend reads (for errors and help), e.g. "virtual:NAME"
    spec_syntax: str = "NAME:ARG"
    #: `_wire_send` returning means the frame is on the wire (False: it was only queued, see note_send_ok)
    sends_are_final: bool = True
    #: the backend sends a frame from its fields (`_wire_send_data`), so a batch builds no frame object for
    #: the wire (mcast: the packet is made of the id and the bytes)
    wire_takes_fields: bool = False

    def __init__(self, spec: str) -> None:
        self.spec = spec
        self.counters: dict[str, int] = {
            "rx_frames": 0,
            "tx_frames": 0,
            "malformed": 0,
            "tx_errors": 0,
            "tx_enobufs": 0,
            "tx_down": 0,
            "tx_other": 0,
            "error_frames": 0,
            "bus_off": 0,
            "rx_errors": 0,
        }
        self.state = "ok"
        self.last_error = ""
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
        """Descriptor readable when `_wire_recv` has something (for select/poll); -1 when the transport has
        none (then it is polled)."""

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

    def transmit(self, frame: CANFrame, origin: BusDriver | None = None) -> bool:
        """Send `frame` to the wire and to every local driver except `origin`; False (counted, see the
        module docstring) when the wire refused it: then no local driver hears it either."""
        if self.closed:
            raise CanBusError(f"bus {self.spec} is closed")
        with self._lock:
            try:
                self._wire_send(frame)
            except OSError as ex:
                self.note_send_failure(ex)
                return False
            self.counters["tx_frames"] += 1
            if self.sends_are_final and self.state == "down":  # the interface takes frames again
                self.state = "ok"
            for d in self._drivers:
                if d is not origin:
                    d._enqueue(frame)
        return True

    def transmit_frames(self, frames, extended: bool, origin: BusDriver | None = None) -> int:
        """``transmit`` of each classic frame ``(can_id, data)`` of ``frames`` in order, in one call: one
        lock, one clock reading, the wire sent the bytes (``_wire_send_data`` where the backend takes fields,
        no frame object then), a frame object only for the other local drivers, the origin's IO hooks and
        a backend that sends frames.
        Checked first (CanBusError, nothing sent, for a frame that cannot be sent); returns how many the wire
        refused (each counted, see the module docstring; a refused frame reaches no local driver)."""
        if self.closed:
            raise CanBusError(f"bus {self.spec} is closed")
        for can_id, data in frames:
            if not 0 <= can_id <= 0x1FFFFFFF or len(data) > CAN_MAX_DATA or not (extended or can_id <= 0x7FF):
                check_data(can_id, len(data), extended)
        hooks = origin is not None and origin._io_hooks
        fields = self.wire_takes_fields
        refused = 0
        with self._lock:
            others = [d for d in self._drivers if d is not origin]
            need_frame = bool(others or hooks or not fields)
            mono = real = 0.0
            if need_frame:
                mono, real = time.monotonic(), time.time()
            final = self.sends_are_final
            sent = 0
            for can_id, data in frames:
                frame = WireFrame(can_id, bytearray(data), extended, mono, real) if need_frame else None
                if hooks:
                    origin._tx_hook(frame)
                try:
                    if fields:
                        self._wire_send_data(can_id, extended, data)
                    else:
                        self._wire_send(frame)
                except OSError as ex:
                    self.note_send_failure(ex)
                    refused += 1
                    continue
                sent += 1
                if final and self.state == "down":  # the interface takes frames again
                    self.state = "ok"
                for d in others:
                    d._enqueue(frame)
            self.counters["tx_frames"] += sent
        return refused

    def transmit_packed(self, ids, data, lens, n: int, origin: BusDriver | None = None) -> int:
        """``transmit_frames`` of the first ``n`` classic extended frames held in arrays
        (BusDriver.send_packed). Here through transmit_frames; a transport may put them on its wire straight
        from the arrays (bridge.can.mcast) when no other local driver or IO hook needs frame objects."""
        ids_l, lens_l, raw = ids[:n].tolist(), lens[:n].tolist(), data[:n].tobytes()
        w = data.shape[1] if n else 8
        frames = [(ids_l[j], raw[w * j : w * j + lens_l[j]]) for j in range(n)]
        return self.transmit_frames(frames, True, origin)

    def _wire_send_data(self, can_id: int, extended: bool, data) -> None:
        """Put one classic frame on the transport from its fields (backends with ``wire_takes_fields``)."""
        raise NotImplementedError

    # --- faults (the transports report them here; any thread) ---
    def note_send_ok(self) -> None:
        """A frame reached the wire: an interface that was down takes frames again (for a backend whose
        `_wire_send` only queues, `sends_are_final` False, its sender calls this)."""
        if self.state == "down":
            with self._lock:
                if self.state == "down":
                    self.state = "ok"

    def note_send_failure(self, ex: BaseException) -> None:
        """Count one frame the transport refused, by kind (send_error_kind)."""
        kind = send_error_kind(ex)
        with self._lock:
            c = self.counters
            c["tx_errors"] += 1
            c["tx_" + kind] += 1
            self.last_error = f"send: {_one_line(ex)}"
            if kind == "down":
                self.state = "down"

    def note_rx_error(self, ex: BaseException) -> None:
        """Count one failed receive (an interface going down reports ENETDOWN once on its sockets)."""
        with self._lock:
            self.counters["rx_errors"] += 1
            self.last_error = f"receive: {_one_line(ex)}"
            if send_error_kind(ex) == "down":
                self.state = "down"

    def take_message(self, msg, out: list[CANFrame]) -> None:
        """One python-can Message received (socketcan, pythoncan): an error frame is counted and moves the
        state, a remote frame is counted as malformed (DroneCAN sends none), a data frame goes to `out`."""
        if msg.is_error_frame:
            self.note_error_frame(msg.arbitration_id, bytes(msg.data))
        elif msg.is_remote_frame:
            self.counters["malformed"] += 1
        else:
            out.append(CANFrame(msg.arbitration_id, bytearray(msg.data), msg.is_extended_id, canfd=msg.is_fd))

    def note_error_frame(self, can_id: int, data: bytes) -> None:
        """Count one SocketCAN error frame (can_id: its error class bits) and move the state."""
        cls = can_id & 0x1FFFFFFF
        with self._lock:
            self.counters["error_frames"] += 1
            self.last_error = f"error frame class {cls:#05x}"
            if cls & CAN_ERR_BUSOFF:
                self.counters["bus_off"] += 1
                self.state = "bus-off"
                self.last_error = f"bus-off (error frame class {cls:#05x})"
            elif cls & CAN_ERR_RESTARTED:
                self.state = "ok"
            elif cls & CAN_ERR_CRTL and len(data) > 1 and self.state != "bus-off":
                if data[1] & CAN_ERR_CRTL_PASSIVE:
                    self.state = "error-passive"
                elif data[1] & CAN_ERR_CRTL_WARNING:
                    self.state = max(self.state, "error-warning", key=STATES.index)
                elif data[1] & CAN_ERR_CRTL_ACTIVE:
                    self.state = "ok"

    def health(self) -> BusHealth:
        """The fault counters and state now."""
        c = self.counters
        return BusHealth(
            c["tx_frames"],
            c["tx_errors"],
            c["tx_enobufs"],
            c["tx_down"],
            c["error_frames"],
            c["bus_off"],
            c["rx_errors"],
            self.state,
            self.last_error,
        )

    def tx_health(self) -> tuple[int, int, int, str, str]:
        """(tx_frames, tx_errors, error_frames, state, last_error) now: the fields of ``health()`` the CAN
        failsafe reads each control step, without building the whole BusHealth."""
        c = self.counters
        return c["tx_frames"], c["tx_errors"], c["error_frames"], self.state, self.last_error

    def pump(self) -> int:
        """Move every frame available on the transport to all local drivers; returns the count."""
        if self.closed:
            return 0
        with self._lock:
            frames = self._wire_recv()
            if frames:
                self.counters["rx_frames"] += len(frames)
                if self.state in ("bus-off", "down"):  # frames from the bus: the controller is back on it
                    self.state = "ok"
                for d in self._drivers:
                    d._enqueue_all(frames)
            return len(frames)

    def pump_packed(self, driver: BusDriver, out: PackedFrames) -> int | None:
        """``pump`` of a bus whose only driver is ``driver``, the frames put straight into ``out`` (not on
        the driver's queue); returns the count, or None where the transport cannot (this base: always; the
        caller then pumps and copies)."""
        return None

    def _note_rx_frames(self, n: int) -> None:
        """``pump``'s bookkeeping of ``n`` frames read from the wire (n > 0)."""
        self.counters["rx_frames"] += n
        if self.state in ("bus-off", "down"):  # frames from the bus: the controller is back on it
            self.state = "ok"

    def wait(self, timeout: float | None) -> bool:
        """Block until the transport is readable or `timeout` s pass; True if readable (a backend without a
        descriptor: after one POLL_PERIOD_S slice, True: maybe readable, pump to see)."""
        if self.closed:
            return False
        fd = self.fileno()
        if fd < 0:
            time.sleep(POLL_PERIOD_S if timeout is None else max(0.0, min(timeout, POLL_PERIOD_S)))
            return True
        try:
            r, _, _ = select.select([fd], [], [], timeout)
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


def _one_line(ex: BaseException) -> str:
    text = str(ex).strip().splitlines()
    return (text[0] if text else type(ex).__name__)[:120]
