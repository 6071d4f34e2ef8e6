"""Any python-can interface as a bus: `pythoncan:INTERFACE:CHANNEL[@BITRATE][,KEY=VALUE...]`.

INTERFACE is a python-can interface name (slcan for CANable-type USB adapters, gs_usb, pcan, kvaser,
socketcand, virtual, socketcan, ...), CHANNEL its channel (a tty for slcan, `PCAN_USBBUS1` for pcan, `0` for
kvaser, a name for virtual), BITRATE the CAN bit rate in bit/s (`1000000`, `1M`, `500k`; the adapter is set
to it where the interface sets bit rates: slcan, pcan, kvaser, gs_usb; SocketCAN's comes from
`ip link`, see docs/can.md). Keyword options go to `can.Bus` as python-can documents them for the
interface (`pythoncan:socketcand:can0,host=10.0.0.5,port=29536`, `...,sleep_after_open=0` for slcan);
values read as int, float, true/false, else text.

Why a thread for sends: python-can backends differ in whether `send` can block (slcan writes the tty and
drains it, socketcand writes a TCP socket, gs_usb waits for a USB transfer), and the control loop must never
wait for an adapter. Sends go into a bounded queue (TX_QUEUE_LEN) that one sender thread empties with
`send(msg, timeout=SEND_TIMEOUT_S)`; a full queue or a failed send is counted like a refused frame
(bridge.can.driver: enobufs / down / other) and the frame is dropped. Receives stay on the caller's thread,
never blocking (`recv(timeout=0)`): on the interface's descriptor where it has one (select), polled where
it has none (virtual, pcan, kvaser on most systems) or once a receive failed (an unplugged adapter's tty
stays readable): `fileno()` is then -1 and readers poll.

An adapter that goes away (unplugged: a receive fails, or a send fails with ENODEV / EIO / ENETDOWN...) is
reopened by the sender thread: the old python-can bus is shut down, then `can.Bus` with the same arguments
is tried after REOPEN_FIRST_S, the wait doubling up to REOPEN_MAX_S while it fails (a USB adapter takes
~1-2 s to enumerate again; a tty path under /dev/serial/by-id/ comes back under the same name, /dev/ttyACMn
may not). Meanwhile every send is refused at once as `down` (counted in tx_down: the CAN failsafe sees the
bus down and surfaces the vehicle) and nothing is received. Counted: `reopen_attempts`, `reopens`. The
state goes back to ok with the first frame that goes out or comes in after the reopen; the back-off restarts
from REOPEN_FIRST_S only then (an interface that opens but stays down, a SocketCAN link set down, is retried
at REOPEN_MAX_S, not every 0.5 s).

Not done: slcan adapters report no transmit failures over python-can (its slcan interface ignores the
adapter's BEL replies), so on slcan only tty failures (unplug, stall) count as refused frames.
"""

from __future__ import annotations

import errno
import io
import threading
from collections import deque

from dronecan.driver.common import CANFrame

from .driver import CanBus, CanBusError, send_error_kind

#: frames waiting for the sender thread: 64 is ~0.3 s of the autopilot's traffic at 50 Hz (a RawCommand of
#: 8 ESCs is 3 frames, plus 1 NodeStatus/s: docs/can.md), longer than any healthy adapter's hiccup; more
#: would only deliver stale commands late
TX_QUEUE_LEN = 64
#: the sender thread's bound on one send (s): a stalled adapter fails its frames at this pace instead of
#: holding the thread (and the queue behind it) forever
SEND_TIMEOUT_S = 0.05
#: frames read per pump at most, so a flooded adapter cannot hold the caller in one read (the rest waits in
#: the adapter's or python-can's buffer for the next pump)
RX_MAX_PER_PUMP = 4096
#: the first reopen of an adapter that went away waits this long (s), each failed one doubles the wait up to
#: REOPEN_MAX_S: a replugged USB adapter enumerates in ~1-2 s, and a missing one is then tried every 5 s at
#: the cost of one open() (a few ms; slcan's sleep_after_open is the caller's option)
REOPEN_FIRST_S = 0.5
REOPEN_MAX_S = 5.0

_SUFFIX = {"k": 1_000, "m": 1_000_000}


def parse_bitrate(text: str) -> int:
    """'1000000' | '1M' | '500k' -> bit/s (10 kbit/s .. 8 Mbit/s, the CAN / CAN FD range)."""
    t = text.strip().lower()
    mult = _SUFFIX.get(t[-1:], 1)
    if mult > 1:
        t = t[:-1]
    try:
        value = round(float(t) * mult)
    except ValueError:
        raise CanBusError(f"CAN bit rate {text!r} is not a number (e.g. 1000000, 1M, 500k)") from None
    if not 10_000 <= value <= 8_000_000:
        raise CanBusError(f"CAN bit rate {text!r} outside 10k..8M bit/s")
    return value


def _option_value(text: str) -> object:
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_spec(arg: str) -> tuple[str, str, int | None, dict[str, object]]:
    """'INTERFACE:CHANNEL[@BITRATE][,K=V...]' -> (interface, channel, bitrate or None, options)."""
    interface, sep, rest = arg.partition(":")
    interface = interface.strip().lower()
    if not interface or not sep:
        raise CanBusError(f"pythoncan spec {arg!r}: use pythoncan:INTERFACE:CHANNEL[@BITRATE][,KEY=VALUE...]")
    head, *opts = rest.split(",")
    channel, at, rate = head.rpartition("@")
    if not at:
        channel, rate = head, ""
    channel = channel.strip()
    if not channel:
        raise CanBusError(f"pythoncan spec {arg!r} names no channel (pythoncan:{interface}:CHANNEL)")
    options: dict[str, object] = {}
    for o in opts:
        key, eq, value = o.partition("=")
        if not eq or not key.strip():
            raise CanBusError(f"pythoncan option {o!r} is not KEY=VALUE")
        options[key.strip()] = _option_value(value.strip())
    return interface, channel, parse_bitrate(rate) if rate else None, options


class PythonCanBus(CanBus):
    """A bus on one python-can interface (see the module docstring)."""

    spec_syntax = "pythoncan:INTERFACE:CHANNEL[@BITRATE]"
    sends_are_final = False  # _wire_send queues for the sender thread, which reports the outcome

    @classmethod
    def from_spec(cls, arg: str) -> PythonCanBus:
        interface, channel, bitrate, options = parse_spec(arg)
        return cls(interface, channel, bitrate, **options)

    def __init__(self, interface: str, channel: str, bitrate: int | None = None, **options: object) -> None:
        super().__init__(f"pythoncan:{interface}:{channel}" + (f"@{bitrate}" if bitrate else ""))
        import can  # python-can; imported here so mcast/virtual users do not pay for it

        self._can = can
        if interface not in can.VALID_INTERFACES:
            raise CanBusError(
                f"unknown python-can interface {interface!r}; python-can {can.__version__} has: "
                + ", ".join(sorted(can.VALID_INTERFACES))
            )
        kwargs = dict(options)
        if bitrate is not None:
            kwargs["bitrate"] = bitrate
        kwargs.setdefault("receive_own_messages", False)
        self.interface, self.channel, self.bitrate = interface, channel, bitrate
        self._kwargs = kwargs
        self._bus, self._fd = self._open()
        self.counters.update(reopen_attempts=0, reopens=0)
        self._lost = False  # the adapter went away: the sender thread reopens it
        self._reopen_wait = REOPEN_FIRST_S
        self._txq: deque = deque()
        self._tx_cv = threading.Condition()
        self._tx_stop = False
        self._sender = threading.Thread(target=self._send_loop, name=f"can-tx {self.spec}", daemon=True)
        self._sender.start()

    def _open(self):
        """(python-can bus, its descriptor or -1); CanBusError (one line) when it cannot be opened."""
        try:
            bus = self._can.Bus(interface=self.interface, channel=self.channel, **self._kwargs)
        except Exception as ex:  # python-can raises CanError, OSError, ValueError, ImportError... by backend
            text = str(ex).strip().splitlines()
            raise CanBusError(f"cannot open {self.spec}: {text[0] if text else type(ex).__name__}") from ex
        try:
            fd = int(bus.fileno())
        except (NotImplementedError, io.UnsupportedOperation, OSError, AttributeError, ValueError):
            fd = -1
        return bus, fd

    def fileno(self) -> int:
        return self._fd

    @property
    def reopening(self) -> bool:
        """True while the adapter is gone and being reopened (module docstring)."""
        return self._lost

    def _mark_lost(self) -> None:
        with self._tx_cv:
            self._lost = True
            self._tx_cv.notify()

    def _wire_send(self, frame: CANFrame) -> None:
        msg = self._can.Message(
            arbitration_id=int(frame.id),
            is_extended_id=bool(frame.extended),
            data=bytes(frame.data),
            is_fd=bool(frame.canfd),
        )
        if self._lost:
            raise OSError(errno.ENODEV, f"adapter gone, reopening ({self.counters['reopen_attempts']} tries)")
        with self._tx_cv:
            if len(self._txq) >= TX_QUEUE_LEN:
                raise OSError(errno.ENOBUFS, f"transmit queue full ({TX_QUEUE_LEN} frames): adapter stalled")
            self._txq.append(msg)
            self._tx_cv.notify()

    def _send_loop(self) -> None:
        """The sender thread: one frame at a time, in order; failures are counted, never raised; an adapter
        that went away is reopened here (module docstring)."""
        q, cv = self._txq, self._tx_cv
        while True:
            stale = 0
            with cv:
                while not q and not self._tx_stop and not self._lost:
                    cv.wait()
                if self._tx_stop:
                    return
                lost = self._lost
                if lost:  # what waits is for an adapter that is gone: refused, as the sends from now on
                    stale = len(q)
                    q.clear()
                else:
                    msg = q.popleft()
            if lost:
                for _ in range(stale):
                    self.note_send_failure(OSError(errno.ENODEV, "adapter gone: queued frame dropped"))
                self._reopen()
                continue
            bus = self._bus
            try:
                bus.send(msg, timeout=SEND_TIMEOUT_S)
            except Exception as ex:  # CanError (error_code = errno where known), SerialTimeoutException...
                self.note_send_failure(ex)
                if send_error_kind(ex) == "down":
                    self._mark_lost()
            else:
                self.note_send_ok()
                self._reopen_wait = REOPEN_FIRST_S

    def _reopen(self) -> None:
        """Shut the lost adapter down, then open it again with back-off until it opens or the bus closes."""
        with self._lock:  # no receive on the old bus from now on
            old, self._bus, self._fd = self._bus, None, -1
        try:
            if old is not None:
                old.shutdown()
        except Exception:  # an adapter already gone: nothing left to release
            pass
        while True:
            with self._tx_cv:
                self._tx_cv.wait_for(lambda: self._tx_stop, timeout=self._reopen_wait)
                if self._tx_stop:
                    return
            self._reopen_wait = min(2.0 * self._reopen_wait, REOPEN_MAX_S)
            self.counters["reopen_attempts"] += 1
            try:
                bus, fd = self._open()
            except CanBusError as ex:
                self.last_error = f"reopen: {ex}"
                continue
            with self._lock:
                self._bus, self._fd = bus, fd
                self.counters["reopens"] += 1
            with self._tx_cv:
                self._lost = False
            return

    def tx_pending(self) -> int:
        """Frames waiting for the sender thread."""
        return len(self._txq)

    def _wire_recv(self) -> list[CANFrame]:
        out: list[CANFrame] = []
        if self._bus is None or self._lost:  # gone, being reopened
            return out
        recv = self._bus.recv
        for _ in range(RX_MAX_PER_PUMP):
            try:
                msg = recv(timeout=0)
            except Exception as ex:  # CanError, SerialException (adapter unplugged)...
                self.note_rx_error(ex)
                # a hung-up tty stays readable for ever: waiting on it would spin the caller's loop, so
                # the bus is polled (fileno() -1) until the sender thread has reopened it
                self._fd = -1
                self.state = "down"
                self._mark_lost()
                break
            if msg is None:
                break
            self.take_message(msg, out)
        return out

    def _close_transport(self) -> None:
        with self._tx_cv:
            self._tx_stop = True
            self._tx_cv.notify()
        self._sender.join(timeout=1.0 + SEND_TIMEOUT_S)
        try:
            if self._bus is not None:
                self._bus.shutdown()
        except Exception:  # an adapter already gone: nothing left to release
            pass
