"""ActuatorSink: where a control step's commands go (normalised, one per allocator output, -1..1).

`send(time_usec, commands, flags) -> flags`: the sink puts the commands on its wire and returns `flags` with
its own bits added (bridge.mavlink.hil_contract: CAN_SENT when a RawCommand went out), so the sink after it
can
carry them. The loop sends each control step to its command sinks, then to its answer sink: the link that
tells the sensor source which sensor time the commands belong to (in lockstep, the answer the simulator waits
for, sent on every answered frame).

Implementations: RawCommandSink (DroneCAN esc.RawCommand on a DroneCanPort) and HilActuatorSink
(HIL_ACTUATOR_CONTROLS on the HIL link: the answer, and the thruster path with --output mavlink).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from autopilot.io.hil_client import HilClient
from bridge.mavlink.hil_contract import CAN_SENT


class ActuatorSink(Protocol):
    """A destination of thruster / rotor commands (see the module docstring)."""

    def send(self, time_usec: int, commands: Sequence[float], flags: int) -> int:
        """Put `commands` on the wire for sensor time `time_usec` (us); return flags plus this sink's bits."""


class RawCommandSink:
    """uavcan.equipment.esc.RawCommand: command i goes to ESC slot esc_indices[i] (other slots 0)."""

    def __init__(self, publisher, esc_indices: Sequence[int]) -> None:
        self.publisher = publisher  # bridge.dronecan.port.RawCommandPublisher
        self.esc_indices = list(esc_indices)
        self._n_slots = max(self.esc_indices) + 1
        # command i is slot i (the usual layout): the commands go out as they are, no slot list to fill
        self._identity = self.esc_indices == list(range(len(self.esc_indices)))

    def send(self, time_usec: int, commands: Sequence[float], flags: int) -> int:
        if self._identity and len(commands) == self._n_slots:
            cmds = commands  # as they are: the publisher converts and checks each value (its framer)
        else:
            out = commands.tolist() if hasattr(commands, "tolist") else list(commands)
            cmds = [0.0] * self._n_slots
            for idx, c in zip(self.esc_indices, out):
                cmds[idx] = float(c)
        self.publisher.publish(cmds)
        # CAN_SENT only when the bus took the whole RawCommand: a lockstep simulator then waits for it; one
        # the bus refused (counted there, judged by the CAN failsafe) it would wait for in vain
        return flags | CAN_SENT if self.publisher.last_ok else flags


class HilActuatorSink:
    """HIL_ACTUATOR_CONTROLS on a HilClient: time_usec echoed, controls clipped to [-1, 1], the flags."""

    def __init__(self, client: HilClient) -> None:
        self.client = client

    def send(self, time_usec: int, commands: Sequence[float], flags: int) -> int:
        if self.client.connected:
            self.client.send_actuators(time_usec, commands, flags)
        return flags
