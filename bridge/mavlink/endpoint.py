"""One endpoint type for every MAVLink link of the project, and the registry of its transports.

An endpoint is ``SCHEME:HOST:PORT`` (or ``SCHEME:PORT``, HOST then the caller's default, 127.0.0.1), or
``serial:DEVICE:BAUD``. ``TRANSPORTS`` maps each scheme to its transport (bridge/mavlink/transports/, one
module per family); ``open_server`` and ``open_client`` open an endpoint through it, so a new transport is one
module plus one registry entry; ``connect_client`` is the client side's connect loop (every link that dials
a peer, the autopilot's HIL client and its flight-controller link, retries through it). The schemes:

- ``tcp:HOST:PORT``: a TCP client of HOST:PORT (the autopilot); on the serving side, a listener there
  (the simulator's ``tcp:4560``).
- ``tcpin:HOST:PORT``: a TCP listener.
- ``udp:HOST:PORT``: a UDP client sending to HOST:PORT; on the serving side, bound there.
- ``udpin:HOST:PORT``: bound there, replying to whoever talks (the GCS face).
- ``udpout:HOST:PORT``: sending to HOST:PORT (the GCS face's QGC or MAVSDK peer).
- ``serial:DEVICE:BAUD``: a UART (pyserial, an optional dependency), either side: the simulator's HIL link to
  a flight controller in HITL (``serial:/dev/ttyACM0:921600``), the GCS face on a telemetry radio
  (``serial:/dev/ttyUSB0:57600``), the autopilot's HIL client. Writes are paced to ``BAUD / 10`` bytes per
  second (bridge/mavlink/transports/serial.py).

Loopback by default: nothing here sends traffic off the machine unless a caller names another host.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from bridge.mavlink.transports.serial import SERIAL, SerialMissing
from bridge.mavlink.transports.tcp import TCP, TCPIN
from bridge.mavlink.transports.udp import UDP, UDPIN, UDPOUT

DEFAULT_HOST = "127.0.0.1"
# a refused or absent peer is tried again this often: quick enough that a client started just before its
# server connects within a tenth of a second of it listening, slow enough to cost nothing while it waits
RETRY_S = 0.1


@dataclass(frozen=True)
class Endpoint:
    """A parsed endpoint: ``kind`` the scheme (a key of TRANSPORTS), ``host`` the address (for serial, the
    device), ``port`` the port (for serial, the baud rate)."""

    kind: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


class Transport(Protocol):
    """What a transport module registers (see bridge/mavlink/transports/__init__.py)."""

    address: str  # "HOST:PORT" ([HOST:]PORT, port 0..65535) or "DEVICE:BAUD": the text after the scheme
    datagram: bool  # True: one recv is one datagram (UDP); False: a byte stream (TCP, serial)
    connection: bool  # True: the server learns of a client by its connection (TCP); False: by its first bytes
    serves: bool  # it can be the serving side (the simulator's)
    connects: bool  # it can be the client side (the autopilot's)

    def serve(self, endpoint: Endpoint): ...  # the server: poll(timeout) -> (bytes, new), send, fds, close

    def connect(self, endpoint: Endpoint): ...  # the client side: a socket-like stream


TRANSPORTS: dict[str, Transport] = {
    "tcp": TCP,
    "tcpin": TCPIN,
    "udp": UDP,
    "udpin": UDPIN,
    "udpout": UDPOUT,
    "serial": SERIAL,
}


def _bad(text: str, why: str) -> ValueError:
    known = ", ".join(sorted(TRANSPORTS))
    return ValueError(f"bad endpoint {text!r}: {why} (known schemes: {known}; e.g. tcp:127.0.0.1:4560)")


def parse_endpoint(text: str, host: str = DEFAULT_HOST) -> Endpoint:
    """Parse ``SCHEME:[HOST:]PORT`` or ``serial:DEVICE:BAUD``; ``host`` is the default HOST.

    Raises a one-line ValueError naming the text and the known schemes.
    """
    scheme, sep, rest = str(text).strip().partition(":")
    scheme = scheme.lower()
    if not sep or scheme not in TRANSPORTS:
        raise _bad(text, f"unknown scheme {scheme!r}" if sep else "no SCHEME: prefix")
    if TRANSPORTS[scheme].address == "DEVICE:BAUD":
        device, sep, baud = rest.rpartition(":")
        if not sep or not device or not baud.isdigit() or int(baud) < 1:
            raise _bad(text, f"expected {scheme}:DEVICE:BAUD (e.g. {scheme}:/dev/ttyUSB0:921600)")
        return Endpoint(scheme, device, int(baud))
    parts = rest.split(":")
    if len(parts) == 1:
        addr, port_s = host, parts[0]
    elif len(parts) == 2:
        addr, port_s = parts[0] or host, parts[1]
    else:
        raise _bad(text, f"expected {scheme}:PORT or {scheme}:HOST:PORT")
    try:
        port = int(port_s)
    except ValueError:
        raise _bad(text, f"the port must be a number 0..65535, e.g. {scheme}:4560") from None
    if not 0 <= port <= 65535:
        raise _bad(text, f"the port must be 0..65535, e.g. {scheme}:4560")
    return Endpoint(scheme, addr, port)


def parse_server_endpoint(text: str, host: str = DEFAULT_HOST) -> Endpoint:
    """``parse_endpoint`` for the serving side: a scheme whose transport cannot serve is refused first."""
    scheme = str(text).strip().partition(":")[0].lower()
    t = TRANSPORTS.get(scheme)
    if t is not None and not t.serves:
        servers = ", ".join(sorted(k for k, v in TRANSPORTS.items() if v.serves))
        raise _bad(text, f"{scheme} cannot serve the link; serve it over one of {servers}")
    return parse_endpoint(text, host)


def transport(endpoint: Endpoint) -> Transport:
    """The registered transport of ``endpoint.kind`` (ValueError naming the known schemes otherwise)."""
    try:
        return TRANSPORTS[endpoint.kind]
    except KeyError:
        raise _bad(str(endpoint), f"unknown scheme {endpoint.kind!r}") from None


def open_server(endpoint: Endpoint):
    """The serving side of ``endpoint`` (the simulator): raises OSError, e.g. EADDRINUSE, when it is taken."""
    return transport(endpoint).serve(endpoint)


def open_client(endpoint: Endpoint):
    """The client side of ``endpoint`` (the autopilot): a socket-like stream; OSError when unreachable."""
    return transport(endpoint).connect(endpoint)


class ConnectError(RuntimeError):
    """``connect_client`` could not open the link: one line saying what and how to fix. ``reason`` is the
    last attempt's error in a few words (e.g. "Connection refused"); empty for what no retry mends."""

    def __init__(self, text: str, reason: str = "") -> None:
        super().__init__(text)
        self.reason = reason


def connect_client(
    endpoint: Endpoint,
    timeout_s: float,
    peer: str = "the peer",
    hint: str = "",
    hello: bytes = b"",
    retry_s: float = RETRY_S,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
):
    """The client side of ``endpoint``, non-blocking, once the peer answers: tried at once, then every
    ``retry_s`` until ``timeout_s`` has passed (at least one attempt; the last wait is cut to the deadline).

    ``hello`` is sent on each fresh stream before it is handed out (UDP and serial have no connection: the
    server learns of a client from its first bytes); a stream whose hello fails is closed and tried again.
    ConnectError (one line) at once for what no retry mends (the scheme cannot be a client, e.g. ``tcpin:``;
    pyserial is not installed), and when the time is up: "cannot reach {peer} at {endpoint} ({reason})" and
    ``: {hint}`` (what the user should do). ``clock`` and ``sleep`` are the monotonic clock and its wait
    (tests pass their own)."""
    deadline = clock() + timeout_s
    while True:
        stream = None
        try:
            stream = open_client(endpoint)
            if hello:
                stream.send(hello)
            stream.setblocking(False)
            return stream
        except (ValueError, SerialMissing) as exc:
            if stream is not None:
                stream.close()
            raise ConnectError(str(exc)) from None
        except OSError as exc:
            if stream is not None:
                stream.close()
            left = deadline - clock()
            if left <= 0:
                reason = str(exc.strerror or exc)
                text = f"cannot reach {peer} at {endpoint} ({reason})" + (f": {hint}" if hint else "")
                raise ConnectError(text, reason) from None
            sleep(min(retry_s, left))
