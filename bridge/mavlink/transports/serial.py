"""Serial transport: ``serial:DEVICE:BAUD`` (e.g. ``serial:/dev/ttyUSB0:921600``), a MAVLink port on a UART.

pyserial is an optional dependency (``pip install pyserial``): it is imported only when a serial endpoint
is opened, so the rest of the link works without it, and its absence is one clear line (``SerialMissing``).
The client side wraps the port in the socket-like stream the HIL client reads; serving the simulator's link
over a UART is not provided here (issue 17 builds the serial hardware path on this slot).
"""

from __future__ import annotations

import importlib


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


class SerialStream:
    """A pyserial port seen as the non-blocking byte stream of a socket (recv, send, sendall, fileno)."""

    def __init__(self, port) -> None:
        self._port = port

    def fileno(self) -> int:
        return self._port.fileno()

    def setblocking(self, flag: bool) -> None:
        self._port.timeout = None if flag else 0

    def recv(self, n: int) -> bytes:
        data = self._port.read(min(n, max(1, self._port.in_waiting)))
        if not data:  # a UART has no end of stream: no bytes now means "try later"
            raise BlockingIOError
        return bytes(data)

    def send(self, data: bytes) -> int:
        return self._port.write(data) or 0

    def sendall(self, data: bytes) -> None:
        self._port.write(data)
        self._port.flush()

    def close(self) -> None:
        self._port.close()


class SerialTransport:
    """``serial:DEVICE:BAUD``: ``endpoint.host`` the device (or pyserial URL), ``endpoint.port`` the baud."""

    address = "DEVICE:BAUD"
    datagram = False
    serves, connects = False, True

    def serve(self, endpoint):
        raise ValueError(f"{endpoint}: serving the HIL link over a UART is not provided yet (issue 17)")

    def connect(self, endpoint) -> SerialStream:
        serial = load_pyserial()
        return SerialStream(serial.serial_for_url(endpoint.host, baudrate=endpoint.port, timeout=0))


SERIAL = SerialTransport()
