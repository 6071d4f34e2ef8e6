"""Test rigs for the simulator's ESC bank on private virtual CAN buses (shared by the fast-path and pipeline
unit tests): a bank of three ESCs, an autopilot-side RawCommand publisher and a listener on the same bus."""

from __future__ import annotations

import os
import random
from dataclasses import dataclass

from bridge.can import open_bus
from bridge.dronecan.port import RawCommandPublisher
from vehicle_sim.faces.esc_nodes import EscBank

#: (thruster index, node id, name) of the bank's ESCs
ESCS = [(0, 10, "e0"), (1, 11, "e1"), (3, 13, "e3")]


def bus_name(tag: str) -> str:
    """A virtual bus no other test shares."""
    return f"virtual:{tag}-{os.getpid()}-{random.randrange(1 << 30)}"


@dataclass
class EscRig:
    bank: EscBank
    pub: RawCommandPublisher  # node 100, the autopilot's RawCommand
    listener: object  # a driver on the bus: what the bank put on it
    buses: tuple

    def close(self) -> None:
        self.listener.close()
        self.bank.close()
        self.pub.close()
        for b in self.buses:
            b.close()


def esc_rig(tag: str, timeout_s: float = 0.5, status_rate_hz: float = 20.0) -> EscRig:
    """A bank of ESCS on its own bus with a RawCommand publisher and a listener."""
    name = bus_name(tag)
    sim_bus, ap_bus = open_bus(name), open_bus(name)
    bank = EscBank(sim_bus, ESCS, timeout_s=timeout_s, status_rate_hz=status_rate_hz)
    return EscRig(bank, RawCommandPublisher(ap_bus, node_id=100), ap_bus.driver(), (sim_bus, ap_bus))
