"""Payload release: the count of loads left (pure) and its DroneCAN face (the simulated gripper's interface).

Interface agreed with the simulator (vehicle_sim.faces.gripper_node): broadcast
uavcan.equipment.actuator.ArrayCommand with one command, actuator_id 0, COMMAND_TYPE_UNITLESS,
command_value 1.0 to release the next payload, then 0.0 again (the gripper acts on the rising edge);
uavcan.equipment.actuator.Status of actuator 0 reports `position` = payloads released so far. A release
with no payload left is refused here (never sent).
"""

from __future__ import annotations

import math

import dronecan

from bridge.dronecan.port import DroneCanPort

ARRAY_COMMAND = dronecan.uavcan.equipment.actuator.ArrayCommand
ACTUATOR_COMMAND = dronecan.uavcan.equipment.actuator.Command
ACTUATOR_STATUS = dronecan.uavcan.equipment.actuator.Status
RELEASE_PULSE_S = 0.2  # the command goes back to 0.0 after this long (caller's clock, s)


class PayloadCounter:
    """Loads aboard: `n` from the vehicle file, minus what we released or the gripper reports released."""

    def __init__(self, n_payloads: int) -> None:
        self.n = int(n_payloads)
        self.sent = 0  # releases we commanded
        self.reported: int | None = None  # released count from the gripper's Status (None: not heard yet)

    @property
    def remaining(self) -> int:
        return max(self.n - max(self.sent, self.reported or 0), 0)

    def request(self) -> tuple[bool, str]:
        """(True, notice) and count the release, or (False, one-line reason) with nothing changed."""
        if self.remaining <= 0:
            return False, f"Release denied: no payload left ({self.n} released)"
        self.sent = max(self.sent, self.reported or 0) + 1
        return True, f"Releasing payload {self.sent}/{self.n}"

    def on_status(self, position: float) -> None:
        """Gripper Status: `position` payloads released so far (non-finite or negative values ignored)."""
        if math.isfinite(position) and position >= 0:
            self.reported = min(round(position), self.n)


class CanPayloadRelease:
    """Release over DroneCAN on a DroneCanPort (polled by its owner: the ticker ends the pulse)."""

    def __init__(
        self, port: DroneCanPort, n_payloads: int, actuator_id: int = 0, pulse_s: float = RELEASE_PULSE_S
    ) -> None:
        self.port = port
        self.counter = PayloadCounter(n_payloads)
        self.actuator_id = int(actuator_id)
        self.pulse_s = float(pulse_s)
        self._low_at: float | None = None
        self.status_seen = 0
        port.subscribe(ACTUATOR_STATUS, self._on_status)
        port.add_ticker(self._tick)

    def release(self, now: float | None = None) -> tuple[bool, str]:
        """Release the next payload at `now` (s, the port's clock; None: its last poll time); (ok, notice)."""
        now = self.port.now if now is None else now
        ok, text = self.counter.request()
        if not ok:
            return ok, text
        if self._low_at is not None:  # still high from the last release: a fresh edge needs a low first
            self._send(0.0)
        self._send(1.0)
        self._low_at = now + self.pulse_s
        return ok, text

    def _send(self, value: float) -> None:
        c = ACTUATOR_COMMAND()
        c.actuator_id = self.actuator_id
        c.command_type = c.COMMAND_TYPE_UNITLESS
        c.command_value = float(value)
        msg = ARRAY_COMMAND()
        msg.commands = [c]
        self.port.broadcast(msg)

    def _tick(self, now: float) -> None:
        if self._low_at is not None and now >= self._low_at:
            self._low_at = None
            self._send(0.0)

    def _on_status(self, tr, now: float) -> None:
        msg = tr.payload
        if int(msg.actuator_id) == self.actuator_id:
            self.status_seen += 1
            self.counter.on_status(float(msg.position))
