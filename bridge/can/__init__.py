"""CAN buses for hil-stack: `open_bus("mcast:N" | "socketcan:IFACE" | "virtual:NAME") -> CanBus`.

A CanBus hands out dronecan-compatible drivers (`bus.driver()`) so several dronecan Nodes in one process
share one bus and hear each other's frames. See bridge/can/driver.py for the model, mcast.py for the
CAN-over-UDP-multicast wire format (loopback only), socketcan.py for real SocketCAN, virtual.py for the
in-process bus of unit tests.
"""

from __future__ import annotations

from .driver import BusDriver, CanBus, CanBusError, check_frame
from .mcast import McastBus, decode_packet, encode_packet
from .socketcan import SocketCanBus, socketcan_available
from .virtual import VirtualBus

__all__ = [
    "BusDriver",
    "CanBus",
    "CanBusError",
    "McastBus",
    "SocketCanBus",
    "VirtualBus",
    "check_frame",
    "decode_packet",
    "encode_packet",
    "open_bus",
    "socketcan_available",
]


def open_bus(spec: str) -> CanBus:
    """Open a bus from its spec: 'mcast:N' (N 0..255, 'mcast:' = 0), 'socketcan:IFACE', 'virtual:NAME'.

    Raises CanBusError with a one-line reason when the spec is bad or the bus cannot be opened.
    """
    from .mcast import parse_bus_number

    if not isinstance(spec, str) or ":" not in spec:
        raise CanBusError(f"bad CAN bus spec {spec!r}: use mcast:N, socketcan:IFACE or virtual:NAME")
    kind, _, arg = spec.partition(":")
    kind = kind.strip().lower()
    if kind == "mcast":
        return McastBus(parse_bus_number(arg.strip()))
    if kind == "socketcan":
        return SocketCanBus(arg.strip())
    if kind == "virtual":
        return VirtualBus(arg.strip())
    raise CanBusError(
        f"unknown CAN bus kind {kind!r} in {spec!r}: use mcast:N, socketcan:IFACE or virtual:NAME"
    )


def as_bus(bus: str | CanBus) -> tuple[CanBus, bool]:
    """(bus, owned): open `bus` if it is a spec string (then the caller owns and closes it)."""
    if isinstance(bus, CanBus):
        return bus, False
    return open_bus(bus), True
