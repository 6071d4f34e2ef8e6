"""Simulated payload gripper: a DroneCAN actuator node that releases the multicopter's payloads.

Interface (agreed with the autopilot side, NOTES-quad.md):
- in: uavcan.equipment.actuator.ArrayCommand (1010) with a command for ``actuator_id`` (default 0),
  command_type COMMAND_TYPE_UNITLESS, command_value 1.0 = "release the next payload", 0.0 = idle. A release
  happens on a rising edge (value crosses 0.5 upwards); holding 1.0 releases nothing more. Commands for other
  actuator ids are ignored; a wrong command_type or a non-finite value is ignored and counted.
- out: uavcan.equipment.actuator.Status (1011), actuator_id, position = number of payloads released so far,
  power_rating_pct 0; at ``status_rate_hz`` and at once after each release. NodeStatus at 1 Hz (health
  WARNING once a release was refused), GetNodeInfo answered.
- a release with no payload left is refused: counted (``counters["refused"]``), one warning line through
  ``warn``, state unchanged, never an exception.

Pure edge logic (``ReleaseLatch``) is separate from the bus I/O (``GripperNode``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import dronecan

from bridge.can import CanBus
from bridge.dronecan.port import MSG, NODE_STATUS, DroneCanPort

ARRAY_COMMAND = dronecan.uavcan.equipment.actuator.ArrayCommand
ACTUATOR_STATUS = dronecan.uavcan.equipment.actuator.Status
COMMAND_TYPE_UNITLESS = dronecan.uavcan.equipment.actuator.Command().COMMAND_TYPE_UNITLESS
GRIPPER_NODE_ID = 30
RELEASE_THRESHOLD = 0.5


class ReleaseLatch:
    """Rising-edge detector on the unitless release command (0 idle, 1 release): ``update(v)`` returns True
    once per 0 -> 1 edge. The latch starts low, so a first command of 1.0 is an edge."""

    def __init__(self, threshold: float = RELEASE_THRESHOLD) -> None:
        self.threshold = float(threshold)
        self.high = False

    def update(self, value: float) -> bool:
        high = value >= self.threshold
        edge = high and not self.high
        self.high = high
        return edge


class GripperNode:
    """The gripper's DroneCAN node (see module docstring).

    bus: a bus spec or CanBus (share the ESC bank's: ``EscBank.bus``); release: called on each accepted
    edge, returns a label of what was dropped or raises ValueError when nothing is left; warn: where the
    refusal line goes. poll(now) with the caller's clock (sim s in lockstep, monotonic s in real time).
    """

    def __init__(
        self,
        bus: str | CanBus,
        release: Callable[[], str],
        node_id: int = GRIPPER_NODE_ID,
        actuator_id: int = 0,
        status_rate_hz: float = 10.0,
        warn: Callable[[str], None] = print,
    ) -> None:
        if not (math.isfinite(status_rate_hz) and 0.5 <= status_rate_hz <= 100.0):
            raise ValueError(f"gripper status_rate_hz must be 0.5..100 Hz, got {status_rate_hz}")
        if not 0 <= int(actuator_id) <= 255:
            raise ValueError(f"actuator_id must be 0..255, got {actuator_id}")
        self.port = DroneCanPort(bus, node_id=node_id, name="org.hilstack.gripper")
        self.port.subscribe(ARRAY_COMMAND, self._on_command, kind=MSG)
        self.actuator_id = int(actuator_id)
        self.release_fn = release
        self.warn = warn
        self.latch = ReleaseLatch()
        self.released = 0
        self.period_s = 1.0 / float(status_rate_hz)
        self._next_status: float | None = None
        self._send_now = False
        self.log: list[tuple[float, str]] = []  # (time, payload label) of each release
        self.counters = {"commands": 0, "releases": 0, "refused": 0, "bad_commands": 0, "status_sent": 0}
        self.counters["send_errors"] = 0

    def _on_command(self, tr, now: float) -> None:
        for c in tr.payload.commands:
            if int(c.actuator_id) != self.actuator_id:
                continue
            v = float(c.command_value)
            if int(c.command_type) != COMMAND_TYPE_UNITLESS or not math.isfinite(v):
                self.counters["bad_commands"] += 1
                continue
            self.counters["commands"] += 1
            if self.latch.update(v):
                self._release(now)

    def _release(self, now: float) -> None:
        try:
            label = self.release_fn()
        except ValueError as e:
            self.counters["refused"] += 1
            self.port.health = NODE_STATUS().HEALTH_WARNING
            self.warn(f"gripper: release refused at t={now:.3f}s ({e}); refused={self.counters['refused']}")
            return
        self.released += 1
        self.counters["releases"] += 1
        self.log.append((now, str(label)))
        self._send_now = True

    def poll(self, now: float) -> None:
        """Read the bus (commands take effect here), publish actuator.Status when due."""
        self.port.poll(now)
        if self._next_status is None:
            self._next_status = now
        if self._send_now or now >= self._next_status:
            self._send_now = False
            msg = ACTUATOR_STATUS(actuator_id=self.actuator_id, position=float(self.released))
            try:
                self.port.broadcast(msg)
                self.counters["status_sent"] += 1
            except Exception:  # a full socket buffer must not stop the simulator
                self.counters["send_errors"] += 1
            if now >= self._next_status:
                self._next_status += self.period_s
                if self._next_status <= now:
                    self._next_status = now + self.period_s

    def close(self) -> None:
        self.port.close()
