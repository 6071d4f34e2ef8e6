"""The ESCs' side of the thruster bus as the autopilot reads it: esc.Status per ESC and NodeStatus per node.

It feeds the GCS (battery and ESC telemetry, streams <= 5 Hz: each ESC's Status decoded at most every 0.05 s,
20 Hz, the ESCs' Status rate), the thruster failsafes (autopilot.failsafe.monitor: every esc.Status noted
per sending node, not decoded, its NodeStatus health and the command sent, as one EscBank per control step,
autopilot.failsafe.thrusters) and the bus's own faults (refused frames, error frames, bus-off:
bridge.can.BusHealth) to the CAN failsafe, the status line and telemetry. Times are the port's clock (s):
sensor time in lockstep, monotonic in real time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import repeat

from autopilot.failsafe.kernels import OBS_CMD, OBS_ERRORS, OBS_HEALTH, OBS_RPM, OBS_RPM_T, OBS_SEEN
from autopilot.failsafe.monitor import CanObservation
from autopilot.failsafe.thrusters import EscBank
from autopilot.gcs.view import EscTelemetry
from bridge.can.driver import STATES
from bridge.dronecan.port import ESC_STATUS, DroneCanPort, EscStatusListener, NodeMonitor

ESC_DECODE_PERIOD_S = 0.05
_HEALTH, _NONE = repeat("health"), repeat(None)  # getattr(node or None, "health", None) over map()


def _flat(a) -> memoryview:
    """A C-contiguous array's elements as one flat memoryview over its memory (row r, column i of an
    r x n array at r * n + i): an element written from a Python float or bool costs no numpy scalar."""
    return memoryview(a).cast("B").cast(a.dtype.char)


def _put_status(obs, present, n: int, i: int, st) -> None:
    """Column i's Status values (error count, rpm, its arrival time) from an EscStatus, or none, into the
    flat views (_flat) of an EscBank of n columns (float() of each value: what numpy stores for it)."""
    have = st is not None
    present[OBS_ERRORS * n + i] = present[OBS_RPM * n + i] = present[OBS_RPM_T * n + i] = have
    if have:
        obs[OBS_ERRORS * n + i] = float(st.error_count)
        obs[OBS_RPM * n + i] = float(st.rpm)
        obs[OBS_RPM_T * n + i] = float(st.t)
    else:
        obs[OBS_ERRORS * n + i] = obs[OBS_RPM * n + i] = obs[OBS_RPM_T * n + i] = math.nan


class EscFeedback:
    """ESC telemetry and per-node arrivals on `port`; `commanded`: our RawCommands go on this bus, so rpm
    against command is meaningful (False with --output mavlink)."""

    def __init__(self, port: DroneCanPort, esc_indices: Sequence[int], commanded: bool) -> None:
        self.esc_indices = list(esc_indices)
        self.commanded = commanded
        self.bus = port.bus
        self.listener = EscStatusListener(port, decode_period_s=ESC_DECODE_PERIOD_S)
        self.node_monitor = NodeMonitor(port, query_info=False)
        self._heard: set[int] = set()  # nodes with an esc.Status since the last bank()
        self._thrusters = None
        port.subscribe(ESC_STATUS, self._on_arrival, lazy=True)

    def _on_arrival(self, p, now: float) -> None:
        self._heard.add(p.source_node_id)

    def _setup(self, thrusters) -> None:
        """The bank and the per-thruster lookups for this thruster set (the vehicle's: once per run; a new
        set starts with every ESC unheard)."""
        self._thrusters = thrusters
        n = len(thrusters)
        self._bank = EscBank(n)
        self._obs_flat, self._present_flat = _flat(self._bank.obs), _flat(self._bank.present)
        self._node_ids = [th.node_id for th in thrusters]
        self._esc_of = [th.esc_index for th in thrusters]
        self._thr_of_node: dict[int, list[int]] = {}
        for i, nid in enumerate(self._node_ids):
            self._thr_of_node.setdefault(nid, []).append(i)
        self._status: list = [None] * n  # the EscStatus each column was filled from
        self._cols_of_esc: dict[int, list[int]] = {}
        for i, idx in enumerate(self._esc_of):
            self._cols_of_esc.setdefault(idx, []).append(i)
        self.listener.stored.update(self._esc_of)  # a new set: every column compared once
        self._health: list = [None] * n
        self._health_version = -1  # NodeMonitor.health_version the health row was read at (-1: never)
        self._n_cmd = 0  # columns with a command

    def bank(self, t: float, thrusters, last_commands) -> EscBank | None:
        """Per thruster (vehicle file order) at loop time t (s), in one EscBank refilled in place: when its
        node was last heard (the first step that saw a new esc.Status from it), its ESC's error count and
        rpm (and that Status's arrival time) from the newest decoded Status, node health, the command sent;
        None when our commands do not go on this bus. Only what changed since the last step is written."""
        if not self.commanded:
            return None
        if thrusters is not self._thrusters:
            self._setup(thrusters)
        b = self._bank
        obs, present = b.obs, b.present
        n = len(self._esc_of)
        if self._heard:
            obs_f, present_f, tf, k0 = self._obs_flat, self._present_flat, float(t), OBS_SEEN * n
            for nid in self._heard:
                for i in self._thr_of_node.get(nid, ()):
                    obs_f[k0 + i] = tf
                    present_f[k0 + i] = True
            self._heard.clear()
        stored = self.listener.stored  # the ESCs whose Status was stored since (EscStatusListener.stored)
        if stored:
            latest, status, cols = self.listener.latest, self._status, self._cols_of_esc
            obs_f, present_f = self._obs_flat, self._present_flat
            for idx in stored:
                st = latest.get(idx)  # EscStatusListener.get(i) is latest.get(i)
                for i in cols.get(idx, ()):
                    if st is not status[i]:  # by identity: no field compares
                        _put_status(obs_f, present_f, n, i, st)
                        status[i] = st
            stored.clear()
        mon = self.node_monitor
        if mon.health_version != self._health_version:  # a node appeared or its health changed
            self._health_version = mon.health_version
            health = list(map(getattr, map(mon.nodes.get, self._node_ids), _HEALTH, _NONE))
            if health != self._health:
                present[OBS_HEALTH] = [h is not None for h in health]
                obs[OBS_HEALTH] = [math.nan if h is None else h for h in health]
                self._health = health
        cmd = obs[OBS_CMD]
        m = 0 if last_commands is None else min(len(last_commands), len(cmd))
        if m:
            cmd[:m] = last_commands[:m]
        if m != self._n_cmd:  # the commands' count changed (none before the first step)
            cmd[m:] = math.nan
            present[OBS_CMD] = False
            present[OBS_CMD, :m] = True
            self._n_cmd = m
        return b

    def can_observation(self) -> CanObservation | None:
        """The bus's fault counters for the CAN failsafe; None when our commands do not go on this bus."""
        if not self.commanded:
            return None
        return CanObservation(*self.bus.tx_health())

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
