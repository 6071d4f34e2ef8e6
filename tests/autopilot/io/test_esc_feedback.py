"""EscFeedback.bank (autopilot.io.esc_feedback): the per-step EscBank against the plain per-thruster
observations it replaces (`plain_observations`, kept here as the reference: one EscObservation per
thruster from arrival counts, the listener's `latest`, the node monitor's `nodes` and the last commands).

Both read the same EscFeedback on a virtual bus through random histories: esc.Status arrivals per node
(two ESCs on one node included), decoded Status replaced or dropped (each noted in the listener's
`stored`, as it notes every Status it stores), nodes appearing and their health
changing in place, commands missing, short, long or NaN; the bank must hold the same values step by step.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from autopilot.failsafe.thrusters import EscBank, EscObservation
from autopilot.io.esc_feedback import EscFeedback
from bridge.dronecan.port import DroneCanPort, EscStatus, NodeEntry


class PlainObservations:
    """The reference: arrivals counted per node, one EscObservation per thruster per step."""

    def __init__(self, fb: EscFeedback) -> None:
        self.fb = fb
        self.arrivals: dict[int, int] = {}
        self.seen: list[tuple[int, float | None]] = []

    def on_arrival(self, p, now: float) -> None:
        self.arrivals[p.source_node_id] = self.arrivals.get(p.source_node_id, 0) + 1

    def observations(self, t: float, thrusters, last_commands) -> list[EscObservation]:
        if len(self.seen) != len(thrusters):
            self.seen = [(0, None)] * len(thrusters)
        out = []
        n_last = 0 if last_commands is None else len(last_commands)
        latest, nodes = self.fb.listener.latest, self.fb.node_monitor.nodes
        for i, th in enumerate(thrusters):
            n = self.arrivals.get(th.node_id, 0)
            count, seen = self.seen[i]
            if n != count:
                self.seen[i] = (n, t)
                seen = t
            st = latest.get(th.esc_index)
            node = nodes.get(th.node_id)
            cmd = float(last_commands[i]) if i < n_last else None
            health = None if node is None else node.health
            if st is None:
                out.append(EscObservation(seen, None, health, cmd))
            else:
                out.append(EscObservation(seen, st.error_count, health, cmd, float(st.rpm), st.t))
        return out


def test_the_bank_holds_what_the_plain_observations_say():
    port = DroneCanPort("virtual:test-esc-feedback", node_id=100)
    # thrusters 6 and 7 share node 20 (two ESCs on one node); node 99 is on the bus but drives none
    thrusters = [SimpleNamespace(node_id=10 + i, esc_index=i) for i in range(6)]
    thrusters += [SimpleNamespace(node_id=20, esc_index=6), SimpleNamespace(node_id=20, esc_index=7)]
    fb = EscFeedback(port, [th.esc_index for th in thrusters], commanded=True)
    ref = PlainObservations(fb)
    rng = np.random.default_rng(3)
    nodes = [10, 11, 12, 13, 14, 15, 20, 99]
    t = 0.0
    checked = set()
    for k in range(3000):
        t += 0.02
        for nid in nodes:
            if rng.random() < 0.3:
                p = SimpleNamespace(source_node_id=nid)
                fb._on_arrival(p, t)
                ref.on_arrival(p, t)
        for idx in range(9):  # esc_index 8 is nobody's
            r = rng.random()
            if r < 0.15:
                rpm = int(rng.integers(-4000, 4000))
                errors = int(rng.integers(0, 3))
                fb.listener.latest[idx] = EscStatus(idx, 10 + idx, rpm, 16.0, 1.0, 300.0, 0, errors, t)
                fb.listener.stored.add(idx)  # as EscStatusListener notes each Status it stores
            elif r < 0.16:
                fb.listener.latest.pop(idx, None)
                fb.listener.stored.add(idx)
            elif r < 0.17 and idx in fb.listener.latest:  # a new object with the same values
                old = fb.listener.latest[idx]
                fb.listener.latest[idx] = EscStatus(*(getattr(old, f) for f in EscStatus.__slots__))
                fb.listener.stored.add(idx)
        for nid in nodes:
            if rng.random() < 0.02:
                e = fb.node_monitor.nodes.get(nid)
                health = int(rng.integers(0, 4))
                if e is None:
                    fb.node_monitor.nodes[nid] = NodeEntry(nid, health, 0, 0, 0, t)
                else:
                    e.health = health  # NodeMonitor updates its entries in place
                fb.node_monitor.health_version += 1  # as NodeMonitor counts a new node or health
        r = rng.random()
        if k == 0 or r < 0.02:
            cmds = None
        elif r < 0.04:
            cmds = rng.uniform(-1, 1, int(rng.integers(0, 8)))
        elif r < 0.06:
            cmds = rng.uniform(-1, 1, 10)
        else:
            cmds = rng.uniform(-1, 1, 8)
            if rng.random() < 0.05:
                cmds[int(rng.integers(8))] = math.nan
        bank = fb.bank(t, thrusters, cmds)
        want = EscBank(8).load(ref.observations(t, thrusters, cmds))
        assert np.array_equal(bank.present, want.present), f"step {k}"
        assert np.array_equal(bank.obs, want.obs, equal_nan=True), f"step {k}\n{bank.obs}\n{want.obs}"
        checked.update(map(tuple, np.argwhere(bank.present)))
    assert len(checked) == 6 * 8  # every field of every thruster was present at some step


def test_no_bank_without_our_commands_on_the_bus():
    port = DroneCanPort("virtual:test-esc-feedback-2", node_id=100)
    fb = EscFeedback(port, [0], commanded=False)
    assert fb.bank(1.0, [SimpleNamespace(node_id=10, esc_index=0)], np.zeros(1)) is None


def test_can_observation_carries_the_bus_health_fields():
    from autopilot.failsafe.monitor import CanObservation

    port = DroneCanPort("virtual:test-esc-feedback-3", node_id=100)
    fb = EscFeedback(port, [0], commanded=True)
    bus = port.bus
    for step in range(4):
        h = bus.health()
        assert fb.can_observation() == CanObservation(
            h.tx_frames, h.tx_errors, h.error_frames, h.state, h.last_error
        ), step
        bus.counters["tx_frames"] += 3
        bus.note_send_failure(OSError(105, "No buffer space available"))
        bus.note_error_frame(0x040 if step == 2 else 0x004, bytes([0, 0x10]))
    assert fb.can_observation().state == "bus-off"
