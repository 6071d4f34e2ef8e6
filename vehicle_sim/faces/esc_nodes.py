"""Simulated DroneCAN ESCs: one DroneCAN node per ESC, all on one bus connection.

Each ESC (esc_index, node_id, name):
- takes its command from uavcan.equipment.esc.RawCommand (1030): cmd[esc_index], int14 -8192..8191,
  normalised c = cmd / 8191 clipped to [-1, 1] (architecture.md, "Thrusters");
- publishes uavcan.equipment.esc.Status (1034) at `status_rate_hz` (default 20 Hz, >= 10 Hz) with the
  telemetry the simulator sets (rpm, V, A, temperature in K, power_rating_pct, error_count);
- publishes uavcan.protocol.NodeStatus (341) at 1 Hz (health OK or WARNING after errors, mode
  OPERATIONAL, uptime since the first poll) and answers uavcan.protocol.GetNodeInfo;
- drops to zero command when no RawCommand covering its index has arrived for `timeout_s` (0.5 s).

Faults (vehicle_sim.faults.board; ``set_fault(position, mode)``, ``bus_off``): an ESC in mode "silent" sends
nothing (no Status, no NodeStatus, no GetNodeInfo answer) and ignores commands (its command is 0); in mode
"error" it keeps running, its error_count rises by one per Status and NodeStatus says health ERROR. While
``bus_off`` is set the bank reads and discards every frame and sends none (commands then time out).

Status of ESC k (position in `escs`, of n) is due at t0 + (k/n + j) / status_rate_hz (NodeStatus likewise
at k/n of its 1 s period): the bank's messages are spread over the period rather than sent as one burst.

Cost: every RawCommand is decoded once for the bank and dispatched to all ESCs. A read's frames arrive in
arrays (BusDriver.receive_packed: on mcast, with no other local driver, straight from the socket's batch)
and its RawCommand transfers are reassembled and decoded in one compiled call
(bridge.dronecan.raw_command_fast.RawCommandIntake: the TransferDecoder's rules and values, proven against
it); the other frames go through the bank's TransferDecoder, which drops unwanted types on their CAN id
before reassembly. The ESCs' telemetry, faults,
schedules and Status / NodeStatus transfer ids are rows of preallocated arrays, and one compiled call
(bridge.dronecan.esc_status_fast.bank_publish) runs every ESC's schedule and frames every message due
(dronecan's bytes; tests/vehicle_sim/faces/test_esc_nodes.py against the plain rules framed by dronecan);
the frames go to the bus from those arrays in one call (BusDriver.send_packed; on mcast the packets are
built compiled too, still one UDP datagram per CAN frame). Nodes that framing does not cover (CAN FD,
transfer hooks) send through dronecan on the same schedule. Time is the caller's: `poll(now)` with sim
time in lockstep or a monotonic clock in real time, so runs are deterministic.

Run a bank by itself (integration tests, manual checks):
    python -m vehicle_sim.faces.esc_nodes run --bus mcast:1 --escs 0:10,1:11 --rpm-per-cmd 3000
    python -m vehicle_sim.faces.esc_nodes bench         # us per RawCommand handled
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

import dronecan
import numpy as np
from numba import njit

from bridge.can import CanBus, as_bus, open_bus
from bridge.can.driver import PackedFrames
from bridge.dronecan.esc_status_fast import (
    ESC_STATUS_DTID,
    FAULT_ERROR,
    FAULT_NONE,
    FAULT_SILENT,
    FRAMES_PER_ESC,
    FV_CURRENT,
    FV_LEN,
    FV_NEXT_NODE,
    FV_NEXT_STATUS,
    FV_TEMP,
    FV_VOLTAGE,
    IV_ERRORS,
    IV_FAULT,
    IV_INDEX,
    IV_LEN,
    IV_NODE,
    IV_PCT,
    IV_RPM,
    NODE_STATUS_DTID,
    PLAN_OK,
    SC_LEN,
    SC_NEXT_DUE,
    SC_NODE_PERIOD,
    SC_NODE_SENT,
    SC_NOW,
    SC_PERIOD,
    SC_SENT,
    SC_STAGGER,
    SC_T0,
    bank_publish,
)
from bridge.dronecan.esc_wire import RAW_COMMAND_MAX_LEN, command_from_raw
from bridge.dronecan.node_access import classic_broadcaster
from bridge.dronecan.port import (
    ESC_STATUS,
    GET_NODE_INFO,
    MSG,
    NODE_STATUS,
    RAW_COMMAND,
    SRV,
    RawCommandPublisher,
    TransferDecoder,
    dtid,
    fill_node_status,
    node_info_response,
)
from bridge.dronecan.raw_command_fast import RAW_COMMAND_PLAN_OK, RawCommandIntake
from bridge.dronecan.raw_command_fast import broadcast as fast_broadcast
from common.crc16 import CRC16_TABLE_I64

_RAW_KEY = (MSG, dtid(RAW_COMMAND))
_INFO_KEY = (SRV, dtid(GET_NODE_INFO))
_NS = NODE_STATUS()
RPM_LIMIT = 131071  # Status.rpm is int18
_STATUS_FIELDS = ("error_count", "voltage", "current", "temperature", "rpm", "power_rating_pct")
NODE_STATUS_PERIOD_S = 1.0
_TIMEOUT_MARGIN_S = 1e-6  # _timeouts looks this much before a command can time out (float rounding)
_FAULT_CODES = {None: FAULT_NONE, "silent": FAULT_SILENT, "error": FAULT_ERROR}


@njit(cache=True)
def store_telemetry(tel, iv, fv):
    """Rows tel[k] = (rpm, V, A, K, power_pct) into the bank's telemetry of ESC k, as set_telemetry stores
    them (rpm and pct rounded half to even and clamped, the temperature at least 0 as Python's max(0.0, t)
    keeps it). Returns -1, or the first row with a non-finite value, nothing stored then."""
    n = tel.shape[0]
    for k in range(n):
        for j in range(5):
            if not np.isfinite(tel[k, j]):
                return k
    for k in range(n):
        r = np.rint(tel[k, 0])
        r = float(RPM_LIMIT) if r > RPM_LIMIT else r
        iv[k, IV_RPM] = int(-RPM_LIMIT - 1.0 if r < -RPM_LIMIT - 1.0 else r)
        q = np.rint(tel[k, 4])
        q = 127.0 if q > 127.0 else q
        iv[k, IV_PCT] = int(0.0 if q < 0.0 else q)
        fv[k, FV_VOLTAGE] = tel[k, 1]
        fv[k, FV_CURRENT] = tel[k, 2]
        t = tel[k, 3]
        fv[k, FV_TEMP] = t if t > 0.0 else 0.0
    return -1


@dataclass
class _Esc:
    """One ESC's command state; its telemetry, schedules and transfer ids are rows of the bank's arrays."""

    pos: int  # position in the bank (its rows in EscBank._iv / _fv)
    index: int
    node_id: int
    name: str
    node: dronecan.node.Node
    info: object
    cmd: float = 0.0
    fresh: bool = False
    last_cmd: float | None = None
    status_msg: object | None = None  # one esc.Status per ESC, reused: only changed fields are re-encoded
    status_msg_vals: tuple = ()  # the values set in status_msg (the dronecan fallback)
    fault: str | None = None  # None, "silent" or "error" (vehicle_sim.faults.board)


class EscBank:
    """A set of simulated DroneCAN ESC nodes sharing one bus connection (see module docstring)."""

    def __init__(
        self,
        bus: str | CanBus,
        escs: Sequence[tuple[int, int, str]],
        timeout_s: float = 0.5,
        status_rate_hz: float = 20.0,
        stagger: bool = True,
    ) -> None:
        """bus: a bus spec or CanBus; escs: (esc_index, node_id, name) each; timeout_s: command timeout (s);
        status_rate_hz: esc.Status per ESC (10..1000 Hz); stagger: spread the ESCs' Status (and NodeStatus)
        over their period (ESC k at k/n of it) instead of sending all n in one poll."""
        if not escs:
            raise ValueError("EscBank needs at least one (esc_index, node_id, name)")
        idx = [int(e[0]) for e in escs]
        nids = [int(e[1]) for e in escs]
        if any(not 0 <= i < RAW_COMMAND_MAX_LEN for i in idx):
            raise ValueError(f"esc_index must be 0..{RAW_COMMAND_MAX_LEN - 1}, got {idx}")
        if any(not 1 <= n <= 127 for n in nids):
            raise ValueError(f"node ids must be 1..127, got {nids}")
        if len(set(idx)) != len(idx) or len(set(nids)) != len(nids):
            raise ValueError(f"esc indices and node ids must be unique, got {list(escs)}")
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        if not (math.isfinite(status_rate_hz) and 10.0 <= status_rate_hz <= 1000.0):
            raise ValueError(f"status_rate_hz must be in 10..1000 Hz, got {status_rate_hz}")
        self.timeout_s = float(timeout_s)
        self.stagger = bool(stagger)
        self.status_period_s = 1.0 / float(status_rate_hz)
        self.bus, self._owns_bus = as_bus(bus)
        # One driver for the whole bank: our own Status frames are not looped back to us, and every
        # incoming frame is read and decoded once.
        self.driver = self.bus.driver()
        # RawCommand decoded by bridge.dronecan.raw_command_fast (dronecan's values), GetNodeInfo by dronecan
        self.decoder = TransferDecoder(wanted={_RAW_KEY, _INFO_KEY}, dest_ids=set(nids))
        self._rx = PackedFrames()  # each read's frames (BusDriver.receive_packed)
        self._intake = RawCommandIntake() if RAW_COMMAND_PLAN_OK else None  # None: dronecan decodes them
        self._escs: list[_Esc] = []
        for k, (i, nid, name) in enumerate(escs):
            info = node_info_response(str(name), int(nid))
            node = dronecan.node.Node(
                self.driver, node_id=int(nid), node_info=info, mode=_NS.MODE_OPERATIONAL
            )
            self._escs.append(_Esc(k, int(i), int(nid), str(name), node, info))
        self._by_node = {e.node_id: e for e in self._escs}
        self._init_publish_state()
        self._index_set = set(idx)
        self._max_index = max(idx)
        self.raw_command_count = 0
        self._own = {
            "raw_commands": 0,
            "absent_esc": 0,
            "timeouts": 0,
            "info_requests": 0,
            "status_sent": 0,
            "node_status_sent": 0,
            "send_errors": 0,
            "bus_off_dropped": 0,
        }
        self.bus_off = False  # CAN bus-off fault: no frames in or out
        self._now: float | None = None
        self._next_due = -math.inf  # earliest next_status / next_node_status of the ESCs (_publish)
        self._fresh = False  # some ESC has a command not yet stamped by _timeouts
        self._cmd_view: np.ndarray | None = None  # commands_view(), None after any command changed
        self._timeout_check = -math.inf  # _timeouts has nothing to do before this (caller's clock, s)
        self._t0: float | None = None
        self.closed = False
        # GetNodeInfo requests read while this is set are answered at the next poll(), not at once (a
        # pipelined lockstep simulator: nothing of ours goes on the bus while it waits, vehicle_sim.simulator)
        self.defer_answers = False
        self._deferred: list = []

    # --- reading and dispatch ---
    @property
    def counters(self) -> dict[str, int]:
        """raw_commands, absent_esc, timeouts, unknown_id, bad_frames, ignored, info_requests, malformed,
        tx_refused..."""
        d = self.decoder.counters
        out = dict(self._own)
        out.update(
            unknown_id=d["unknown_id"],
            bad_frames=d["bad_frames"],
            ignored=d["ignored"],
            frames=d["frames"],
            malformed=self.bus.counters["malformed"],
            tx_refused=self.bus.counters["tx_errors"],  # frames the bus refused (bridge.can never raises)
        )
        return out

    def _read(self) -> int:
        """Read and dispatch every frame available now; returns how many. The frames arrive in arrays
        (BusDriver.receive_packed: on mcast with no other local driver, straight from the socket's batch);
        the RawCommand transfers among them are reassembled and decoded in one compiled call
        (bridge.dronecan.raw_command_fast.RawCommandIntake, the TransferDecoder's rules and values), every
        other frame (GetNodeInfo requests, other types) goes through the TransferDecoder."""
        pk = self._rx
        n = self.driver.receive_packed(pk)
        if not n:
            return 0
        if self.bus_off:
            self._own["bus_off_dropped"] += n
            return n
        intake = self._intake
        if intake is not None:
            cmds, transfers = intake.read(pk, self.decoder)
            for cmd in cmds:
                self._on_raw_command(cmd)
        else:
            feed = self.decoder.feed
            transfers = [tr for i in range(n) if (tr := feed(pk.frame(i))) is not None]
        for tr in transfers:
            if tr.service_not_message:
                if tr.request_not_response and tr.data_type_id == _INFO_KEY[1]:
                    self._answer_info(tr)
            elif tr.data_type_id == _RAW_KEY[1]:
                self._on_raw_command(tr.payload.cmd)
        return n

    def _on_raw_command(self, cmd: Sequence[int]) -> None:
        vals = list(cmd)  # decoded once for the whole bank
        k = len(vals)
        self.raw_command_count += 1
        self._cmd_view = None
        self._own["raw_commands"] += 1
        hosted = 0
        fresh = False
        for e in self._escs:
            if e.fault == "silent":
                e.cmd = 0.0
                hosted += 1
            elif e.index < k:
                e.cmd = command_from_raw(vals[e.index])
                e.fresh = fresh = True
                hosted += 1
            else:
                self._own["absent_esc"] += 1  # our ESC's index is beyond this (short) array
        self._fresh = self._fresh or fresh
        if k > hosted:  # entries for ESC indices no node of ours serves: fine on a shared bus, counted
            self._own["absent_esc"] += sum(1 for j in range(k) if j not in self._index_set)

    def _answer_info(self, tr: object) -> None:
        if self.defer_answers:
            self._deferred.append(tr)
            return
        e = self._by_node.get(tr.dest_node_id)  # type: ignore[attr-defined]
        if e is None or e.fault == "silent":
            return
        self._own["info_requests"] += 1
        now = self._now if self._now is not None else 0.0
        fill_node_status(e.info.status, self._uptime(now), self._health(e.pos), _NS.MODE_OPERATIONAL)
        self._send(lambda: e.node.respond(e.info, tr.source_node_id, tr.transfer_id, tr.transfer_priority))

    def _send(self, fn) -> None:
        try:
            fn()
        except Exception:  # a full socket buffer or closed bus must not kill the simulator loop
            self._own["send_errors"] += 1

    def _uptime(self, now: float) -> float:
        return 0.0 if self._t0 is None else now - self._t0

    def _health(self, k: int) -> int:
        """NodeStatus health of the ESC at position k: ERROR in fault "error", WARNING after errors, OK."""
        if self._escs[k].fault == "error":
            return _NS.HEALTH_ERROR
        return _NS.HEALTH_WARNING if self._iv[k, IV_ERRORS] else _NS.HEALTH_OK

    def set_fault(self, i: int, mode: str | None) -> None:
        """Fault of the ESC at position ``i``: None, "silent" or "error" (see module doc)."""
        if mode not in (None, "silent", "error"):
            raise ValueError(f"ESC fault must be None, 'silent' or 'error', got {mode!r}")
        e = self._escs[i]
        if mode == "silent":
            e.cmd = 0.0
            self._cmd_view = None
        e.fault = mode
        self._iv[i, IV_FAULT] = _FAULT_CODES[mode]

    def faults(self) -> list[str | None]:
        return [e.fault for e in self._escs]

    # --- public API ---
    def poll(self, now: float, read: bool = True) -> None:
        """Non-blocking: read all frames, dispatch, apply the command timeout, publish due Status/NodeStatus.

        now: the caller's clock in s (sim time in lockstep, monotonic in real time); must not go backwards.
        read=False: the bus is not read (the caller has just read it with ``read()`` and knows nothing can
        have come since: a lockstep simulator right after its peer's answer, which the peer sends after its
        RawCommand), which saves a receive system call (~3 us); all else as with read.
        """
        if self.closed:
            return
        if self._t0 is None:
            self._t0 = now
        elif self._now is not None and now < self._now:  # the caller's clock restarted: restart schedules
            self._t0 = now
            self._fv[:, FV_NEXT_STATUS] = self._fv[:, FV_NEXT_NODE] = math.nan
            for e in self._escs:
                e.last_cmd = now if e.last_cmd is not None else None
            self._next_due = self._timeout_check = -math.inf
        self._now = now
        if read:
            self._read()
        self._timeouts(now)
        if self._deferred:
            self._answer_deferred()
        if not self.bus_off:  # bus off: the commands time out as usual; nothing goes out
            self._publish(now)

    def _answer_deferred(self) -> None:
        """Answer the GetNodeInfo requests held by ``defer_answers`` in arrival order (dropped if bus off)."""
        held, self._deferred = self._deferred, []
        if self.bus_off:
            return
        defer, self.defer_answers = self.defer_answers, False
        try:
            for tr in held:
                self._answer_info(tr)
        finally:
            self.defer_answers = defer

    def tick(self, now: float, publish: bool = True) -> None:
        """``poll(now)`` without reading the bus: the command timeout and the due Status/NodeStatus only.

        For a lockstep simulator between two waited steps (lockstep_every > 1), where its peer sends
        nothing that must be read at once: what arrived is read at the next poll()/read() (one recv
        syscall per waited step instead of one per tick). Same clock rule as poll().

        publish=False: the command timeout only; what falls due now goes out with the next poll() (each
        ESC once, on its own schedule: a pipelined lockstep simulator publishes only right after a waited
        step's answer, before the next HIL_SENSOR, so its peer reads the frames on sensor time only)."""
        if self.closed or self._t0 is None or (self._now is not None and now < self._now):
            if publish:  # first call or a restarted clock: poll() sets the schedules up (publish=False:
                self.poll(now)  # the next poll() does, nothing is stamped before it)
            return
        self._now = now
        self._timeouts(now)
        if publish and not self.bus_off and now >= self._next_due:
            self._publish(now)

    def tick_quiet_until(self) -> float:
        """The time before which ``tick(now, publish=False)`` (now not behind the bank's clock) changes
        nothing but that clock: no command is fresh (to be stamped) and none can time out yet (``_timeouts``'
        own early look); inf when such a tick changes nothing at all (closed, or before the first poll)."""
        if self.closed or self._t0 is None:
            return math.inf
        return -math.inf if self._fresh else self._timeout_check

    def publishes(self, now: float) -> bool:
        """Whether ``poll(now)`` would send an esc.Status or NodeStatus (or set their schedules up: the first
        poll, a restarted clock), read-only. A caller whose telemetry only matters in a Status sent sets it
        just before the polls this says yes to (vehicle_sim.json_physics.frame): set_telemetry overwrites
        every Status figure, so the Status sent are the same as with the telemetry set after every step."""
        if self.closed or self.bus_off:
            return False
        return now >= self._next_due or (self._now is not None and now < self._now)

    def read(self) -> None:
        """Non-blocking: read and dispatch every frame (RawCommand, GetNodeInfo), publish nothing. For a
        lockstep simulator waiting for its peer's answer: Status due at this step go out with the next poll(),
        after the answer, so they never race the peer's reads of the step it is answering."""
        if not self.closed:
            self._read()

    def _timeouts(self, now: float) -> None:
        """Stamp fresh commands with ``now``; zero those older than timeout_s. Skipped (most calls) while no
        command is fresh and none can have timed out yet (``_timeout_check``, a little early: float-safe)."""
        if not self._fresh and now < self._timeout_check:
            return
        self._fresh = False
        check = math.inf
        for e in self._escs:
            if e.fresh:
                e.fresh = False
                e.last_cmd = now
            elif e.last_cmd is not None and e.cmd != 0.0 and now - e.last_cmd > self.timeout_s:
                e.cmd = 0.0
                self._cmd_view = None
                self._own["timeouts"] += 1
            if e.last_cmd is not None and e.cmd != 0.0 and e.last_cmd + self.timeout_s < check:
                check = e.last_cmd + self.timeout_s
        self._timeout_check = check - _TIMEOUT_MARGIN_S

    def _init_publish_state(self) -> None:
        """The arrays bridge.dronecan.esc_status_fast.bank_publish works on (one row per ESC: telemetry,
        fault, schedules, transfer ids of Status and NodeStatus) and its output buffers, its kernel loaded."""
        n = len(self._escs)
        self._iv = np.zeros((n, IV_LEN), dtype=np.int64)
        self._fv = np.zeros((n, FV_LEN))
        self._fv[:, FV_TEMP] = 293.15  # 20 degC until the simulator sets a temperature
        self._fv[:, FV_NEXT_STATUS] = self._fv[:, FV_NEXT_NODE] = math.nan  # set at the first publish
        for e in self._escs:
            self._iv[e.pos, IV_INDEX], self._iv[e.pos, IV_NODE] = e.index, e.node_id
        self._sc = np.zeros(SC_LEN)
        self._sc[SC_PERIOD], self._sc[SC_NODE_PERIOD] = self.status_period_s, NODE_STATUS_PERIOD_S
        self._sc[SC_STAGGER] = 1.0 if self.stagger else 0.0
        self._scratch = np.zeros(19, dtype=np.uint8)
        self._frame_ids = np.zeros(FRAMES_PER_ESC * n, dtype=np.int64)
        self._frame_data = np.zeros((FRAMES_PER_ESC * n, 8), dtype=np.uint8)
        self._frame_len = np.zeros(FRAMES_PER_ESC * n, dtype=np.int64)
        self._transfers = np.zeros((2 * n, 4), dtype=np.int64)
        # the frames are ours to build when both DSDL plans hold and every node broadcasts classic CAN with no
        # transfer hook (node_access.classic_transfer_id's rule); then the transfer-id counters of Status and
        # NodeStatus are the bank's own (IV_TID_*, its nodes send neither otherwise), else dronecan frames
        nodes_ok = all(classic_broadcaster(e.node) for e in self._escs)
        self._fast = PLAN_OK[ESC_STATUS_DTID] and PLAN_OK[NODE_STATUS_DTID] and nodes_ok
        # loads (or compiles, once per machine) the kernel on copies: the bank's state stays untouched
        sc = self._sc.copy()
        sc[SC_NOW] = 0.0
        bank_publish(sc, self._iv.copy(), self._fv.copy(), CRC16_TABLE_I64, self._scratch, self._frame_ids,
                     self._frame_data, self._frame_len, self._transfers)  # fmt: skip
        store_telemetry(np.zeros((n, 5)), self._iv.copy(), self._fv.copy())  # set_telemetry_rows' kernel

    def _publish(self, now: float) -> None:
        """Send every esc.Status and NodeStatus due at ``now``, ESC by ESC (Status, then NodeStatus): the
        schedules, the "error" ESCs' error counts and (``_fast``) the frames of all of them in one compiled
        call (bank_publish), the frames to the bus in one call (BusDriver.send_frames); otherwise each due
        message goes through dronecan's broadcast, in the same order."""
        if now < self._next_due:  # no ESC's Status or NodeStatus is due yet (most polls)
            return
        sc = self._sc
        sc[SC_NOW], sc[SC_T0] = now, self._t0
        nt = bank_publish(sc, self._iv, self._fv, CRC16_TABLE_I64, self._scratch, self._frame_ids,
                          self._frame_data, self._frame_len, self._transfers)  # fmt: skip
        self._next_due = float(sc[SC_NEXT_DUE])
        if nt == 0:
            return
        sent, node_sent = int(sc[SC_SENT]), int(sc[SC_NODE_SENT])
        self._own["status_sent"] += sent
        self._own["node_status_sent"] += node_sent
        if self._fast:
            tr = self._transfers
            nf = int(tr[nt - 1, 2] + tr[nt - 1, 3])
            try:  # the frames from the arrays in one bus call (mcast: the packets built compiled too)
                self.driver.send_packed(self._frame_ids, self._frame_data, self._frame_len, nf)
            except Exception:  # a closed bus: every transfer of the batch is a send error; the loop goes on
                self._own["send_errors"] += nt
            return
        for k, kind, _, _ in self._transfers[:nt].tolist():  # dronecan frames them
            e = self._escs[k]
            if kind == 0:
                msg = self._status_msg(k)
            else:
                up, health = self._uptime(now), self._health(k)
                msg = fill_node_status(NODE_STATUS(), up, health, _NS.MODE_OPERATIONAL)
            self._send(lambda e=e, msg=msg: fast_broadcast(e.node, msg))

    def _send_batch(self, batch: list, transfers: int) -> None:
        """One bus call for ``batch`` ([(can_id, data), ...]); a bus that raises (closed) costs every transfer
        in it a send error, and the simulator loop goes on."""
        try:
            self.driver.send_frames(batch)
        except Exception:
            self._own["send_errors"] += transfers

    def _status_msg(self, k: int) -> object:
        """The esc.Status of the ESC at position k with its current telemetry (dronecan's path). The message
        is built once and only the fields that changed are set again (each float16 field costs ~25 us to
        encode in Python)."""
        e = self._escs[k]
        iv, fv = self._iv[k].tolist(), self._fv[k].tolist()
        vals = (iv[IV_ERRORS], fv[FV_VOLTAGE], fv[FV_CURRENT], fv[FV_TEMP], iv[IV_RPM], iv[IV_PCT])
        if e.status_msg is None:
            e.status_msg = ESC_STATUS(esc_index=e.index)
            old: tuple = (None,) * len(vals)
        else:
            old = e.status_msg_vals
        msg = e.status_msg
        for name, v, was in zip(_STATUS_FIELDS, vals, old):
            if v != was:
                setattr(msg, name, v)
        e.status_msg_vals = vals
        return msg

    def esc_state(self, i: int) -> dict:
        """The figures the next esc.Status of the ESC at position ``i`` carries and its schedules (None before
        the first publish), read-only: error_count, rpm, power_pct, voltage, current, temperature_k,
        next_status, next_node_status (the caller's clock, s)."""
        iv, fv = self._iv[i].tolist(), self._fv[i].tolist()
        nxt, nxt_node = fv[FV_NEXT_STATUS], fv[FV_NEXT_NODE]
        return {
            "error_count": iv[IV_ERRORS],
            "rpm": iv[IV_RPM],
            "power_pct": iv[IV_PCT],
            "voltage": fv[FV_VOLTAGE],
            "current": fv[FV_CURRENT],
            "temperature_k": fv[FV_TEMP],
            "next_status": None if math.isnan(nxt) else nxt,
            "next_node_status": None if math.isnan(nxt_node) else nxt_node,
        }

    def commands(self) -> np.ndarray:
        """Normalised commands in [-1, 1] per ESC, in the order given (0 before any and after timeout)."""
        return np.array([e.cmd for e in self._escs], dtype=float)

    def commands_view(self) -> np.ndarray:
        """``commands()`` as one read-only array, built again only after a command changed (a simulator
        asks every tick; the commands change at the control rate)."""
        v = self._cmd_view
        if v is None:
            v = self._cmd_view = self.commands()
            v.flags.writeable = False
        return v

    def wait_raw_commands(self, count: int, timeout_s: float) -> bool:
        """Block (select on the bus fd) until raw_command_count >= count or timeout_s passes (wall clock).

        Frames read here are dispatched as in poll(); their commands take effect at the next poll(now).
        """
        if self.raw_command_count >= count:  # already read (the caller's read() while it waited)
            return True
        deadline = time.monotonic() + max(0.0, timeout_s)
        while True:
            self._read()
            if self.raw_command_count >= count:
                return True
            left = deadline - time.monotonic()
            if left <= 0 or self.closed:
                return False
            # short slices also catch frames handed over by local drivers (no fd wake-up for those)
            self.bus.wait(min(left, 0.002))

    def set_telemetry(
        self,
        i: int,
        rpm: float,
        voltage: float,
        current: float,
        temperature_k: float,
        power_pct: float,
        error: bool = False,
    ) -> None:
        """Telemetry of ESC `i` (position in `escs`) for its next Status: rpm (signed), V, A, K, % of rating.

        error True adds one to error_count (and makes NodeStatus health WARNING). Raises IndexError /
        ValueError on a bad index or non-finite values without changing the state.
        """
        if not 0 <= i < len(self._escs):
            raise IndexError(f"ESC position {i} outside 0..{len(self._escs) - 1}")
        fin, f = math.isfinite, float
        if not (
            fin(f(rpm))
            and fin(f(voltage))
            and fin(f(current))
            and fin(f(temperature_k))
            and fin(f(power_pct))
        ):
            vals = (rpm, voltage, current, temperature_k, power_pct)
            raise ValueError(f"telemetry of ESC {i} must be finite, got {vals}")
        iv, fv = self._iv, self._fv
        iv[i, IV_RPM] = int(max(-RPM_LIMIT - 1, min(RPM_LIMIT, round(float(rpm)))))
        iv[i, IV_PCT] = int(max(0, min(127, round(float(power_pct)))))
        fv[i, FV_VOLTAGE] = float(voltage)
        fv[i, FV_CURRENT] = float(current)
        fv[i, FV_TEMP] = max(0.0, float(temperature_k))
        if error:
            iv[i, IV_ERRORS] = min(int(iv[i, IV_ERRORS]) + 1, 0xFFFFFFFF)

    def set_telemetry_rows(self, tel: np.ndarray) -> None:
        """set_telemetry of every ESC at once, row k = (rpm, V, A, K, power_pct) of the ESC at position k, in
        one compiled call (store_telemetry; the same stored values). ``tel``: (number of ESCs, 5), best a
        writable C-contiguous float64 array (anything else is copied into one first: one kernel signature).
        Raises ValueError on a non-finite value, nothing changed then."""
        if not (tel.dtype == np.float64 and tel.flags.c_contiguous and tel.flags.writeable):
            tel = np.array(tel, dtype=np.float64)
        if tel.shape != (len(self._escs), 5):
            raise ValueError(f"telemetry rows must be ({len(self._escs)}, 5), got {tel.shape}")
        bad = store_telemetry(tel, self._iv, self._fv)
        if bad >= 0:
            raise ValueError(f"telemetry of ESC {bad} must be finite, got {tuple(tel[bad].tolist())}")

    @property
    def node_ids(self) -> list[int]:
        return [e.node_id for e in self._escs]

    @property
    def esc_indices(self) -> list[int]:
        return [e.index for e in self._escs]

    def fileno(self) -> int:
        return self.bus.fileno()

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self.driver.close()
        if self._owns_bus:
            self.bus.close()


# ---------------------------------------------------------------------------------------------- CLI
def parse_escs(text: str) -> list[tuple[int, int, str]]:
    """'0:10,1:11' -> [(0, 10, 'org.hilstack.esc0'), (1, 11, 'org.hilstack.esc1')]."""
    out = []
    for part in text.split(","):
        i, _, nid = part.strip().partition(":")
        out.append((int(i), int(nid), f"org.hilstack.esc{int(i)}"))
    return out


def _run(args: argparse.Namespace) -> int:
    """Real-time bank with a toy rotor model: rpm = rpm_per_cmd * command (for tests and manual checks)."""
    bank = EscBank(args.bus, parse_escs(args.escs), timeout_s=args.timeout, status_rate_hz=args.rate)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    print(f"ESC bank ready on {args.bus}: nodes {bank.node_ids} esc {bank.esc_indices}", flush=True)
    t_end = time.monotonic() + args.duration if args.duration > 0 else math.inf
    try:
        while (now := time.monotonic()) < t_end:
            bank.poll(now)
            for k, c in enumerate(bank.commands()):
                bank.set_telemetry(
                    k,
                    rpm=args.rpm_per_cmd * c,
                    voltage=16.0,
                    current=20.0 * abs(c),
                    temperature_k=300.0,
                    power_pct=100.0 * abs(c),
                )
            bank.bus.wait(0.005)
    except KeyboardInterrupt:
        pass
    finally:
        print(f"ESC bank counters {bank.counters}", flush=True)
        bank.close()
    return 0


def _bench(args: argparse.Namespace) -> int:
    """Time RawCommand handling on an in-process bus: us per RawCommand (decode + dispatch, no Status due)."""

    bus_a, bus_b = open_bus("virtual:esc-bench"), open_bus("virtual:esc-bench")
    n_esc = args.escs_n
    bank = EscBank(bus_b, [(i, 10 + i, f"esc{i}") for i in range(n_esc)], status_rate_hz=10.0)
    pub = RawCommandPublisher(bus_a, node_id=100)
    cmds = [0.1 * ((i % 7) - 3) for i in range(n_esc)]
    bank.poll(0.0)
    t_handle = 0.0
    for _ in range(args.n):
        pub.publish(cmds)
        t0 = time.perf_counter()
        bank._read()
        t_handle += time.perf_counter() - t0
    # full poll at a 50 Hz command rate in sim time: includes Status at 20 Hz and NodeStatus at 1 Hz
    bank2 = EscBank(bus_b, [(i, 40 + i, f"esc{i}") for i in range(n_esc)], status_rate_hz=20.0)
    t_poll = 0.0
    for k in range(args.n):
        pub.publish(cmds)
        t0 = time.perf_counter()
        bank2.poll(k * 0.02)
        t_poll += time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(args.n):
        pub.publish(cmds)
    t_pub = time.perf_counter() - t0
    print(
        f"{n_esc} ESCs: {1e6 * t_handle / args.n:.1f} us per RawCommand handled (decode once + dispatch); "
        f"{1e6 * t_poll / args.n:.1f} us per poll at 50 Hz commands with Status 20 Hz + NodeStatus 1 Hz; "
        f"publisher {1e6 * t_pub / args.n:.1f} us per RawCommand sent"
    )
    for x in (bank, bank2, pub):
        x.close()
    bus_a.close()
    bus_b.close()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m vehicle_sim.faces.esc_nodes", description=__doc__.split("\n")[0]
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run an ESC bank in real time")
    r.add_argument("--bus", default="mcast:0")
    r.add_argument("--escs", default="0:10,1:11,2:12,3:13", help="esc_index:node_id,...")
    r.add_argument("--timeout", type=float, default=0.5)
    r.add_argument("--rate", type=float, default=20.0, help="Status rate, Hz")
    r.add_argument("--rpm-per-cmd", type=float, default=3000.0)
    r.add_argument("--duration", type=float, default=0.0, help="s, 0 = until SIGTERM")
    b = sub.add_parser("bench", help="time RawCommand handling")
    b.add_argument("--n", type=int, default=2000)
    b.add_argument("--escs-n", type=int, default=8)
    args = ap.parse_args(argv)
    return _run(args) if args.cmd == "run" else _bench(args)


if __name__ == "__main__":
    sys.exit(main())
