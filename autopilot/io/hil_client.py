"""The autopilot's end of the HIL link: a MAVLink 2 client of the simulator (PX4 simulator API).

The simulator listens (TCP 4560 by default, UDP or a serial port as options); we connect (on UDP and serial
announcing ourselves with a HEARTBEAT, as those have no connection), read HIL_SENSOR, ODOMETRY, HIL_GPS
(and HIL_STATE_QUATERNION, which is truth: counted and dropped here so nothing downstream steers by it),
and answer with HIL_ACTUATOR_CONTROLS. Non-blocking: the loop selects on `fileno()` and calls `poll()`.
On real hardware this link is a serial MAVLink port to a sensor board; nothing else in the autopilot changes.
"""

from __future__ import annotations

import math
import socket
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from autopilot.io.reads import read_waiting
from bridge.mavlink.codec import Frames, MavCodec, accept_mask, mavlink2
from bridge.mavlink.endpoint import ConnectError, Endpoint, connect_client, parse_endpoint, transport
from bridge.mavlink.hil_frames import HIL_TYPES, PLAN_INDEX, PLANS, encode_controls
from bridge.mavlink.hil_frames import warm_up as warm_frames

# Messages the autopilot may use for estimation. HIL_STATE_QUATERNION is deliberately not among them.
# NAMED_VALUE_INT carries the leak probe ("LEAK" 0/1), see autopilot.failsafe.monitor.
SENSOR_MESSAGES = frozenset({"HIL_SENSOR", "ODOMETRY", "HIL_GPS", "SCALED_PRESSURE", "NAMED_VALUE_INT"})


_ALL_HIL = accept_mask(HIL_TYPES)  # every HIL type through the compiled scan (the truth too: CRC-checked)
_NAMES = tuple(c.msgname for c in HIL_TYPES)
_TRUTH_PLAN = PLAN_INDEX[mavlink2.MAVLink_hil_state_quaternion_message]
_CONTROLS_PLAN = PLAN_INDEX[mavlink2.MAVLink_hil_actuator_controls_message]
_TRUTH, _IGNORED = 1, 2
# per PLANS row: (type name, what else it counts as: _TRUTH, _IGNORED (not a sensor message) or 0)
_COUNTED = tuple(
    (n, _TRUTH if p == _TRUTH_PLAN else 0 if n in SENSOR_MESSAGES else _IGNORED) for p, n in enumerate(_NAMES)
)
_FRAME_ROOM = 280  # bytes: room for any MAVLink 2 frame
_F64 = np.dtype(np.float64)
_EXACT = 2**53  # integers the compiled encoder takes (a float64 holds them exactly; hil_frames)


class HilLinkError(RuntimeError):
    """The HIL link could not be opened (one line: what and how to fix)."""


@dataclass
class HilCounters:
    messages: int = 0
    bad_bytes: int = 0
    truth_dropped: int = 0
    ignored: int = 0
    reconnects: int = 0
    sent: int = 0
    by_type: dict[str, int] = field(default_factory=dict)


class HilClient:
    """MAVLink client of the simulator's HIL link."""

    def __init__(
        self, endpoint: str | Endpoint = "tcp:127.0.0.1:4560", sysid: int = 1, compid: int = 1
    ) -> None:
        try:
            self.endpoint = endpoint if isinstance(endpoint, Endpoint) else parse_endpoint(endpoint)
            t = transport(self.endpoint)
            self._datagram = t.datagram  # UDP: one recv is one datagram
            # UDP, serial: the simulator learns of us from our first bytes (a HEARTBEAT at connect)
            self._announce = not getattr(t, "connection", True)
        except ValueError as exc:
            raise HilLinkError(f"{exc} (give the simulator's address, e.g. tcp:127.0.0.1:4560)") from None
        self.codec = MavCodec(sysid, compid)
        self._out = np.zeros(
            _FRAME_ROOM, np.uint8
        )  # the answer's frame (HIL_ACTUATOR_CONTROLS: 93 bytes at most)
        self._out_view = memoryview(self._out)  # its bytes as the socket sends them (no copy per answer)
        self.sock: socket.socket | None = None
        warm_frames()
        self.counters = HilCounters()

    # -- connection --------------------------------------------------------------------------------
    def connect(self, timeout_s: float = 30.0) -> None:
        """Connect through the endpoint's transport, retrying until the simulator listens or `timeout_s`
        passes (bridge.mavlink.endpoint.connect_client); HilLinkError (one line) then."""
        hello = b""
        if self._announce:  # the simulator learns of us (UDP: our address) from our first bytes
            hb = mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_SUBMARINE,
                mavlink2.MAV_AUTOPILOT_PX4,
                mavlink2.MAV_MODE_FLAG_HIL_ENABLED,  # a HIL client, as PX4 in HITL says it is
                0,
                0,
                3,
            )
            hello = self.codec.encode(hb)
        try:
            hint = "start vehicle-sim first or pass --hil with its address"
            self.sock = connect_client(self.endpoint, timeout_s, "the simulator", hint, hello=hello)
        except ConnectError as exc:
            raise HilLinkError(str(exc)) from None

    def fileno(self) -> int:
        return self.sock.fileno() if self.sock else -1

    def close(self) -> None:
        if self.sock:
            self.sock.close()
            self.sock = None

    @property
    def connected(self) -> bool:
        return self.sock is not None

    # -- receive -----------------------------------------------------------------------------------
    def poll(self) -> list[Frames]:
        """Read everything waiting (non-blocking); the decoded HIL-type frames of each read, in arrival order
        (bridge.mavlink.codec.Frames; the truth and other types counted here, left to the caller to skip)."""
        if self.sock is None:
            return []
        reads, up = read_waiting(self.sock, self._datagram)
        if not up:
            self.close()
        out = []
        for data in reads:
            frames = self._parse(data)
            if frames.plans:
                out.append(frames)
        return out

    def _parse(self, data: bytes) -> Frames:
        before = self.codec.counters.bad_bytes
        frames, others = self.codec.decode_frames(data, _ALL_HIL)  # one compiled scan per read
        c = self.counters
        by_type = c.by_type
        plans = frames.plans
        c.messages += len(plans) + len(others)
        for p in plans:
            kind, counted = _COUNTED[p]
            by_type[kind] = by_type.get(kind, 0) + 1
            if counted == _TRUTH:
                c.truth_dropped += 1  # truth is for logs only: never steer by it
            elif counted == _IGNORED:
                c.ignored += 1
        for m in others:
            kind = m.get_type()
            by_type[kind] = by_type.get(kind, 0) + 1
            c.ignored += 1
        c.bad_bytes += self.codec.counters.bad_bytes - before
        return frames

    # -- send --------------------------------------------------------------------------------------
    def send_actuators(self, time_usec: int, controls: Sequence[float], flags: int, mode: int = 0) -> None:
        """HIL_ACTUATOR_CONTROLS: `controls` clamped to [-1, 1] (non-finite: 0; padded to 16), `flags` bit 0 =
        lockstep; clamped and framed in one compiled call (bridge.mavlink.hil_frames.encode_controls)."""
        if isinstance(controls, np.ndarray) and controls.dtype is _F64 and controls.ndim == 1:
            cmd = controls  # the core's commands (flat float64) as they are: what asarray would give
        else:
            cmd = np.asarray(controls, dtype=np.float64).reshape(-1)
        t = int(time_usec)
        n = -1
        if 0 <= t < _EXACT and 0 <= flags < _EXACT and 0 <= mode < 256:  # else no int64 argument holds it
            seq, sysid, compid = self.codec.header
            n = encode_controls(self._out, PLANS, _CONTROLS_PLAN, seq, sysid, compid, t, cmd, mode, flags)
        if n < 0:  # a time (an echoed hostile one) or flags beyond 2**53: framed by pymavlink (which judges)
            vals = [0.0] * 16
            for i, c in enumerate(cmd[:16].tolist()):
                vals[i] = (-1.0 if c < -1.0 else 1.0 if c > 1.0 else c) if math.isfinite(c) else 0.0
            args = (t, vals, mode, flags)
            self._send(self.codec.encode_args(mavlink2.MAVLink_hil_actuator_controls_message, args))
            return
        self._send(self._out_view[:n])

    def _send(self, buf: bytes | memoryview) -> None:
        if self.sock is None:
            return
        try:
            if not self._datagram:
                # a lockstep answer must not be dropped: what the (non-blocking) send leaves, with the TCP
                # buffer full, is sent blocking (briefly); the usual whole send costs one system call
                try:
                    sent = self.sock.send(buf)
                except BlockingIOError:
                    sent = 0
                if sent < len(buf):
                    self.sock.setblocking(True)
                    try:
                        self.sock.sendall(buf[sent:])
                    finally:
                        self.sock.setblocking(False)
            else:
                self.sock.send(buf)
            self.counters.sent += 1
        except OSError:
            self.close()
