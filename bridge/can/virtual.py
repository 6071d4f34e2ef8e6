"""In-process CAN bus for unit tests: every VirtualBus of the same name in this process hears the others.

Each VirtualBus has its own inbox and a socketpair whose read end is its fileno(), so select/poll works
as with a real socket. Thread-safe (a bus may be written from one thread and read from another).
"""

from __future__ import annotations

import socket
import threading
from collections import deque

from dronecan.driver.common import CANFrame

from .driver import DRIVER_QUEUE_LEN, CanBus, CanBusError

_registry: dict[str, list[VirtualBus]] = {}
_registry_lock = threading.Lock()


class VirtualBus(CanBus):
    """One attachment to the in-process bus `name`."""

    spec_syntax = "virtual:NAME"

    def __init__(self, name: str) -> None:
        if not name:
            raise CanBusError("virtual bus needs a name: virtual:NAME")
        super().__init__(f"virtual:{name}")
        self.name = name
        self._inbox: deque[CANFrame] = deque(maxlen=DRIVER_QUEUE_LEN)
        self._inbox_lock = threading.Lock()
        self._r, self._w = socket.socketpair()
        self._r.setblocking(False)
        self._w.setblocking(False)
        with _registry_lock:
            _registry.setdefault(name, []).append(self)

    def fileno(self) -> int:
        return self._r.fileno()

    def _deliver(self, frame: CANFrame) -> None:
        with self._inbox_lock:
            self._inbox.append(frame)
        try:
            self._w.send(b"\0")
        except (BlockingIOError, OSError):
            pass  # wake-up pipe full or closed: the inbox still holds the frame

    def _wire_send(self, frame: CANFrame) -> None:
        with _registry_lock:
            peers = [b for b in _registry.get(self.name, ()) if b is not self]
        copy = CANFrame(frame.id, bytearray(frame.data), frame.extended, canfd=frame.canfd)
        for peer in peers:
            peer._deliver(copy)

    def _wire_recv(self) -> list[CANFrame]:
        try:
            while self._r.recv(4096):
                pass
        except (BlockingIOError, OSError):
            pass
        with self._inbox_lock:
            frames = list(self._inbox)
            self._inbox.clear()
        return frames

    def _close_transport(self) -> None:
        with _registry_lock:
            peers = _registry.get(self.name, [])
            if self in peers:
                peers.remove(self)
            if not peers:
                _registry.pop(self.name, None)
        self._r.close()
        self._w.close()
