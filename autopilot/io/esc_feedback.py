"""The ESCs' side of the thruster bus as the autopilot reads it: esc.Status per ESC and NodeStatus per node.

It feeds the GCS (battery and ESC telemetry, streams <= 5 Hz: each ESC's Status decoded at most every 0.05 s,
20 Hz, the ESCs' Status rate) and the thruster failsafes (autopilot.failsafe.monitor: every esc.Status
counted per sending node, not decoded, and its NodeStatus health, against the command sent), and the bus's
own faults (refused frames, error frames, bus-off: bridge.can.BusHealth) to the CAN failsafe, the status
line and telemetry. Times are the port's clock (s): sensor time in lockstep, monotonic in real time.
"""

from __future__ import annotations

from collections.abc import Sequence

from autopilot.failsafe.monitor import CanObservation, EscObservation
from autopilot.gcs.view import EscTelemetry
from bridge.can.driver import STATES
from bridge.dronecan.port import ESC_STATUS, DroneCanPort, EscStatusListener, NodeMonitor

ESC_DECODE_PERIOD_S = 0.05


class EscFeedback:
    """ESC telemetry and per-node arrivals on `port`; `commanded`: our RawCommands go on this bus, so rpm
    against command is meaningful (False with --output mavlink)."""

    def __init__(self, port: DroneCanPort, esc_indices: Sequence[int], commanded: bool) -> None:
        self.esc_indices = list(esc_indices)
        self.commanded = commanded
        self.bus = port.bus
        self.listener = EscStatusListener(port, decode_period_s=ESC_DECODE_PERIOD_S)
        self.node_monitor = NodeMonitor(port, query_info=False)
        self._arrivals: dict[int, int] = {}
        self._seen: list[tuple[int, float | None]] = []
        port.subscribe(ESC_STATUS, self._on_arrival, lazy=True)

    def _on_arrival(self, p, now: float) -> None:
        self._arrivals[p.source_node_id] = self._arrivals.get(p.source_node_id, 0) + 1

    def observations(self, t: float, thrusters, last_commands) -> list[EscObservation] | None:
        """Per thruster (vehicle file order): when its node was last heard (loop s), its ESC's error count,
        node health, the command sent and rpm; None when our commands do not go on this bus."""
        if not self.commanded:
            return None
        if len(self._seen) != len(thrusters):
            self._seen = [(0, None)] * len(thrusters)
        out = []
        n_last = 0 if last_commands is None else len(last_commands)
        arrivals, seen_at = self._arrivals, self._seen
        latest = self.listener.latest  # EscStatusListener.get(i) is latest.get(i)
        nodes = self.node_monitor.nodes
        for i, th in enumerate(thrusters):
            n = arrivals.get(th.node_id, 0)
            count, seen = seen_at[i]
            if n != count:
                seen_at[i] = (n, t)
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

    def can_observation(self) -> CanObservation | None:
        """The bus's fault counters for the CAN failsafe; None when our commands do not go on this bus."""
        if not self.commanded:
            return None
        h = self.bus.health()
        return CanObservation(h.tx_frames, h.tx_errors, h.error_frames, h.state, h.last_error)

    def can_counters(self) -> dict[str, int]:
        """The bus's fault counters by their telemetry names (NAMED_VALUE_INT, <= 10 characters) and state
        code (CAN_STATE: index in bridge.can.driver.STATES, 0 ok .. 4 down)."""
        h = self.bus.health()
        return {
            "CAN_TXERR": h.tx_errors,
            "CAN_ENOBUF": h.tx_enobufs,
            "CAN_DOWN": h.tx_down,
            "CAN_ERRFR": h.error_frames,
            "CAN_BUSOFF": h.bus_off,
            "CAN_RXERR": h.rx_errors,
            "CAN_STATE": STATES.index(h.state) if h.state in STATES else -1,
        }

    def status_fields(self) -> str:
        """The bus's state and fault counters as the autopilot's status line shows them (and `hil up`'s
        status board reads them): 'can=STATE can_txerr=N can_errfr=N can_busoff=N', and can_reopens=N on a
        bus that reopens a lost adapter (bridge.can.pythoncan)."""
        h = self.bus.health()
        reopens = self.bus.counters.get("reopens")
        return f"can={h.state} can_txerr={h.tx_errors} can_errfr={h.error_frames} can_busoff={h.bus_off}" + (
            "" if reopens is None else f" can_reopens={reopens}"
        )

    def telemetry(self) -> list[EscTelemetry]:
        """Per allocator output: its ESC's last rpm, voltage (V), current (A), temperature (deg C)."""
        out = []
        for idx in self.esc_indices:
            st = self.listener.get(idx)
            out.append(
                EscTelemetry()
                if st is None
                else EscTelemetry(st.rpm, st.voltage, st.current, st.temperature_k - 273.15)
            )
        return out

    def battery_voltage(self) -> float | None:
        """The first ESC's positive supply voltage (V), None before any reports one."""
        for idx in self.esc_indices:
            st = self.listener.get(idx)
            if st is not None and st.voltage > 0:
                return float(st.voltage)
        return None
