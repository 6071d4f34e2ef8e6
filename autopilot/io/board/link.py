"""BoardLink: the autopilot's MAVLink connection to a flight controller (the sensor board), any endpoint.

One byte stream (serial:DEVICE:BAUD for a USB or UART port, tcp:HOST:PORT or udp:HOST:PORT for a board
behind a router such as BlueOS's mavlink-router), framed and parsed by bridge.mavlink.codec.MavCodec in
pymavlink's ardupilotmega dialect (a superset of common: VISION_POSITION_DELTA and AHRS2 live there).
Non-blocking: the loop selects on `fileno()` and calls `poll()`; what it sends (stream requests, HEARTBEAT,
TIMESYNC, RC_CHANNELS_OVERRIDE, actuator commands) goes out at once and a failing send closes the link,
which the loop reopens.

Identity: system 255, component 191 (MAV_COMP_ID_ONBOARD_COMPUTER). ArduSub takes RC_CHANNELS_OVERRIDE only
from the system id in its SYSID_MYGCS parameter, 255 by default (docs/hardware.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as apm

from autopilot.io.reads import read_waiting
from bridge.mavlink.codec import MavCodec
from bridge.mavlink.endpoint import ConnectError, Endpoint, connect_client, parse_endpoint, transport

# what may wait to be written (bytes): ~0.35 s of a 115200-baud link, 8 control steps of RC_CHANNELS_OVERRIDE
# and the stream requests; beyond it a new message is dropped whole rather than sent late
OUT_QUEUE_BYTES = 4096
GCS_SYSID = 255  # ArduPilot's SYSID_MYGCS default
COMPANION_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER


class BoardLinkError(RuntimeError):
    """The board link could not be opened (one line: what and how to fix)."""


@dataclass
class BoardCounters:
    messages: int = 0
    bad_bytes: int = 0
    unknown: int = 0  # messages of ids the dialect does not know
    reconnects: int = 0
    sent: int = 0
    send_errors: int = 0
    by_type: dict[str, int] = field(default_factory=dict)


class BoardLink:
    """MAVLink link to the board: connect, poll() -> messages, send(msg)."""

    def __init__(self, endpoint: str | Endpoint, sysid: int = GCS_SYSID, compid: int = COMPANION_COMPID):
        try:
            self.endpoint = endpoint if isinstance(endpoint, Endpoint) else parse_endpoint(endpoint)
            self._datagram = transport(self.endpoint).datagram
        except ValueError as exc:
            raise BoardLinkError(
                f"{exc} (give the flight controller's port, e.g. serial:/dev/ttyACM0:115200)"
            ) from None
        self.sysid, self.compid = sysid, compid
        self._codec = MavCodec(sysid, compid, dialect=apm)  # packs what we send, parses what the board sends
        self.sock = None
        self._out = bytearray()
        self.counters = BoardCounters()

    # -- connection
    def connect(self, timeout_s: float = 5.0) -> None:
        """Open the endpoint, retrying until it answers or `timeout_s` passes
        (bridge.mavlink.endpoint.connect_client); BoardLinkError (one line) then."""
        try:
            hint = "check the cable / port, or pass --sensors fc:LINK with its address"
            self.sock = connect_client(self.endpoint, timeout_s, "the flight controller", hint)
        except ConnectError as exc:
            raise BoardLinkError(str(exc)) from None
        self._out.clear()
        self._codec.reset_parser()

    @property
    def connected(self) -> bool:
        return self.sock is not None

    def fileno(self) -> int:
        return self.sock.fileno() if self.sock is not None else -1

    def close(self) -> None:
        if self.sock is not None:
            try:
                self.sock.close()
            finally:
                self.sock = None

    # -- receive
    def poll(self) -> list:
        """Everything waiting, parsed (CRC-valid messages of known ids, in arrival order); what waits to be
        written goes first."""
        if self._out:
            self.flush()
        if self.sock is None:
            return []
        reads, up = read_waiting(self.sock, self._datagram)
        if not up:
            self.close()
        out: list = []
        for data in reads:
            out.extend(self._parse(data))
        return out

    def _parse(self, data: bytes) -> list:
        """The CRC-valid messages of known ids in data (junk and CRC failures counted as bad bytes, unknown
        ids as unknown)."""
        c, k = self.counters, self._codec.counters
        msgs = self._codec.decode(data)
        c.messages, c.bad_bytes, c.unknown = k.messages, k.bad_bytes, k.unknown_messages
        for m in msgs:
            kind = m.get_type()
            c.by_type[kind] = c.by_type.get(kind, 0) + 1
        return msgs

    # -- send
    def send(self, msg) -> bool:
        """Queue one message and write what the link takes now; False when the link is down or the queue
        is full (the message is dropped whole, counted). A stream that takes part of a write (a full pty or
        socket buffer) keeps the rest queued, so no frame is cut on the wire."""
        if self.sock is None:
            return False
        if len(self._out) > OUT_QUEUE_BYTES:
            self.counters.send_errors += 1
            self.flush()
            return False
        self._out += self._codec.encode(msg)
        self.counters.sent += 1
        return self.flush()

    def flush(self) -> bool:
        """Write what is queued as far as the link takes it; False when the link failed (closed)."""
        while self._out and self.sock is not None:
            try:
                n = self.sock.send(bytes(self._out))
            except (BlockingIOError, InterruptedError):
                return True
            except OSError:
                self.counters.send_errors += 1
                self._out.clear()
                self.close()
                return False
            if not n:
                return True
            del self._out[:n]
        return self.sock is not None
