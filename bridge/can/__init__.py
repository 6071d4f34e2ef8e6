"""CAN buses for hil-stack: `open_bus("mcast:N" | "socketcan:IFACE" | "pythoncan:INTERFACE:CHANNEL[@BITRATE]"
| "virtual:NAME") -> CanBus`, by BACKENDS.

A CanBus hands out dronecan-compatible drivers (`bus.driver()`) so several dronecan Nodes in one process
share one bus and hear each other's frames. See bridge/can/driver.py for the model and the fault counters,
mcast.py for the CAN-over-UDP-multicast wire format (loopback only), socketcan.py for real SocketCAN (the
Linux default), pythoncan.py for any python-can interface (USB adapters: slcan, gs_usb, pcan, kvaser...),
virtual.py for the in-process bus of unit tests. docs/can.md: set-up, adapters, bus load.
"""

from __future__ import annotations

from .driver import BusDriver, BusHealth, CanBus, CanBusError, check_frame
from .mcast import McastBus, decode_packet, encode_packet
from .pythoncan import PythonCanBus
from .socketcan import SocketCanBus, socketcan_available
from .virtual import VirtualBus

__all__ = [
    "BACKENDS",
    "BusDriver",
    "BusHealth",
    "CanBus",
    "CanBusError",
    "McastBus",
    "PythonCanBus",
    "SocketCanBus",
    "VirtualBus",
    "check_frame",
    "decode_packet",
    "encode_packet",
    "open_bus",
    "socketcan_available",
]


#: CAN backends by the NAME of a 'NAME:ARG' spec; a new backend is one module with a CanBus subclass and one
#: entry here (see tests/bridge/can/test_can_bus.py for a toy one)
BACKENDS: dict[str, type[CanBus]] = {
    "mcast": McastBus,
    "socketcan": SocketCanBus,
    "pythoncan": PythonCanBus,
    "virtual": VirtualBus,
}


def open_bus(spec: str) -> CanBus:
    """Open a bus from its spec 'NAME:ARG', NAME a key of BACKENDS: 'mcast:N' (N 0..255, 'mcast:' = 0),
    'socketcan:IFACE', 'pythoncan:INTERFACE:CHANNEL[@BITRATE][,KEY=VALUE...]', 'virtual:NAME'.

    Raises CanBusError with a one-line reason when the spec is bad or the bus cannot be opened.
    """
    name, sep, arg = spec.partition(":") if isinstance(spec, str) else ("", "", "")
    backend = BACKENDS.get(name.strip().lower()) if sep else None
    if backend is None:
        known = ", ".join(b.spec_syntax for b in BACKENDS.values())
        raise CanBusError(f"unknown CAN bus spec {spec!r}: use one of {known}")
    return backend.from_spec(arg)


def as_bus(bus: str | CanBus) -> tuple[CanBus, bool]:
    """(bus, owned): open `bus` if it is a spec string (then the caller owns and closes it)."""
    if isinstance(bus, CanBus):
        return bus, False
    return open_bus(bus), True
