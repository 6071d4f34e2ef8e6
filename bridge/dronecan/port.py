"""DroneCAN endpoints the autopilot and the tests use, on a bridge.can bus.

- `TransferDecoder`: CAN frames -> decoded dronecan Transfers, filtering by data type *before*
  reassembly so uninteresting traffic costs almost nothing; counts unknown ids and bad frames.
- `DroneCanPort`: one local node (its own driver, one decoder): subscribe by DSDL type, `poll(now)`
  dispatches, answers GetNodeInfo, publishes NodeStatus at 1 Hz when it has a node id.
- `RawCommandPublisher`: normalised commands [-1, 1] -> uavcan.equipment.esc.RawCommand (1030), int14.
- `EscStatusListener`: latest uavcan.equipment.esc.Status (1034) per esc_index.
- `NodeMonitor`: nodes seen via uavcan.protocol.NodeStatus (341), with GetNodeInfo names.

Everything is non-blocking: `poll(now)` reads what is there; `now` is the caller's clock in seconds
(sim time in lockstep, monotonic in real time), used for NodeStatus timing and "last seen" stamps.
RawCommand, esc.Status and NodeStatus are framed, encoded and decoded by bridge.dronecan's fast codecs
(dronecan's bytes and values, proven against it in tests/bridge/dronecan); every other type by dronecan
(transport.Transfer, Node.broadcast). A port whose esc.Status handlers are all lazy (the autopilot's:
autopilot.io.esc_feedback) reads its "once" and "none" polls into arrays and reassembles and checks the
Status transfers of a whole read in one compiled call (bridge.dronecan.status_intake; the other frames go
through TransferDecoder.feed, the transfers reach the handlers in the same order with the same values and
counts: tests/bridge/dronecan/test_status_intake.py).
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import dronecan
from dronecan import transport
from dronecan.driver.common import CANFrame
from dronecan.dsdl import CompoundType
from dronecan.node import DEFAULT_TRANSFER_PRIORITY

from bridge.can import BusDriver, CanBus, as_bus
from bridge.can.driver import PackedFrames, WireFrame
from bridge.dronecan.esc_status_fast import (
    ESC_STATUS_DTID,
    NODE_STATUS_CRC,
    NODE_STATUS_DTID,
    _f16_float,
    broadcast_payload,
    decode_esc_status_datas,
    decode_node_status_datas,
    esc_status_transfer,
    node_status_payload,
)
from bridge.dronecan.esc_status_fast import PLAN_OK as STATUS_PLAN_OKS
from bridge.dronecan.esc_wire import raw_command
from bridge.dronecan.node_access import transfer_id_counters
from bridge.dronecan.raw_command_fast import (
    RAW_COMMAND_DTID,
    RAW_COMMAND_PLAN_OK,
    CommandFramer,
    decode_raw_command_datas,
)
from bridge.dronecan.status_intake import EV_FRAME, EV_ID, EV_IDX, EV_OK, EV_TID, StatusIntake

uavcan = dronecan.uavcan
RAW_COMMAND = uavcan.equipment.esc.RawCommand
ESC_STATUS = uavcan.equipment.esc.Status
NODE_STATUS = uavcan.protocol.NodeStatus
GET_NODE_INFO = uavcan.protocol.GetNodeInfo

#: Transfers waiting for more frames beyond this many are dropped (a lost end frame must not leak memory).
MAX_ACTIVE_TRANSFERS = 256
#: CAN ids whose fields the decoder remembers (a DroneCAN bus carries a few per node; a flood of distinct
#: ids clears the memo instead of growing it)
MAX_KNOWN_IDS = 4096

MSG = CompoundType.KIND_MESSAGE
SRV = CompoundType.KIND_SERVICE
#: esc.Status: a port whose handlers of it are all lazy reads it through bridge.dronecan.status_intake
_STATUS_KEY = (MSG, ESC_STATUS_DTID)
STATUS_PLAN_OK = STATUS_PLAN_OKS[ESC_STATUS_DTID]

#: the fast decoders by (kind, data type id): fn(can_id, frame datas, ts_monotonic, ts_real) -> a
#: Transfer-like (bridge.dronecan.raw_command_fast.FastTransfer), ValueError for what dronecan must judge
FAST: dict[tuple[int, int], Callable] = {
    (MSG, RAW_COMMAND_DTID): decode_raw_command_datas,
    (MSG, ESC_STATUS_DTID): decode_esc_status_datas,
    (MSG, NODE_STATUS_DTID): decode_node_status_datas,
}


def dtid(dtype: object) -> int:
    """Default data type id of a DSDL type (e.g. RawCommand -> 1030)."""
    return dtype.default_dtid  # type: ignore[attr-defined]


def id_fields(can_id: int) -> tuple[int, int, int, int]:
    """(kind, data_type_id, source_node_id, dest_node_id) from a 29-bit DroneCAN CAN id.

    DroneCAN/UAVCAN v0 id layout: priority 28..24, service bit 7, source node 6..0; message: type id
    23..8 (anonymous: 2 bits 9..8); service: type id 23..16, request bit 15, dest node 14..8. dest is 0
    for messages. Only used to filter before the dronecan decoder does the real work.
    """
    src = can_id & 0x7F
    if can_id & 0x80:
        return SRV, (can_id >> 16) & 0xFF, src, (can_id >> 8) & 0x7F
    if src == 0:
        return MSG, (can_id >> 8) & 0x3, 0, 0
    return MSG, (can_id >> 8) & 0xFFFF, src, 0


class TransferDecoder:
    """Reassemble and decode DroneCAN transfers of wanted types; count the rest.

    wanted: set of (kind, data_type_id) to decode; `dest_ids` (optional) restricts services to those
    destination node ids. counters: frames, decoded, unknown_id (non-extended or a type id dronecan does
    not know), ignored (known type, not wanted), bad_frames (empty, bad tail/CRC/payload).

    Reassembly follows dronecan's TransferManager.receive_frame (same keys, same rules: the tail byte's start
    bit restarts a transfer, its end bit completes one; tests/bridge/dronecan/test_port.py) on the CAN
    frames themselves, no per-frame transport.Frame. A completed transfer of a type in FAST (RawCommand,
    esc.Status, NodeStatus) is decoded by its fast decoder (dronecan's checks and values, proven against
    it in tests/bridge/dronecan); dronecan's Transfer.from_frames decodes every other type and what a fast
    decoder refuses (CAN FD, a DSDL its plan does not match).
    """

    def __init__(self, wanted: set[tuple[int, int]] | None = None, dest_ids: set[int] | None = None) -> None:
        self.wanted = set(wanted or ())
        #: keys reassembled but not decoded: feed returns a PendingTransfer
        self.lazy: set[tuple[int, int]] = set()
        self.dest_ids = dest_ids
        #: (message id, transfer id) -> the CAN frames of a transfer so far
        self._active: dict[tuple[int, int], list] = {}
        #: CAN id -> (kind, type id, source, dest) (id_fields, memoised: a bus carries few distinct ids)
        self._ids: dict[int, tuple[int, int, int, int]] = {}
        self.counters: dict[str, int] = {
            "frames": 0,
            "decoded": 0,
            "unknown_id": 0,
            "ignored": 0,
            "bad_frames": 0,
        }

    def want(self, dtype: object, kind: int | None = None) -> None:
        self.wanted.add((dtype.kind if kind is None else kind, dtid(dtype)))  # type: ignore[attr-defined]

    def feed(self, raw: CANFrame) -> transport.Transfer | None:
        """One CAN frame in; a decoded Transfer out when it completes one, else None. Never raises."""
        c = self.counters
        c["frames"] += 1
        if not raw.extended:
            c["unknown_id"] += 1
            return None
        can_id = raw.id
        fields = self._ids.get(can_id)
        if fields is None:
            if len(self._ids) >= MAX_KNOWN_IDS:
                self._ids.clear()
            fields = self._ids[can_id] = id_fields(can_id)
        kind, type_id, src, dest = fields
        key = (kind, type_id)
        if key not in self.wanted:
            if (type_id, kind) in dronecan.DATATYPES:
                c["ignored"] += 1
            else:
                c["unknown_id"] += 1
            return None
        if kind == SRV and self.dest_ids is not None and dest not in self.dest_ids:
            c["ignored"] += 1
            return None
        data = raw.data
        if not data:
            c["bad_frames"] += 1
            return None
        tail = data[-1]
        active = self._active
        if tail & 0xC0 == 0xC0:  # a single-frame transfer (start and end): nothing to keep
            active.pop((can_id, tail & 0x1F), None)
            frames = [raw]
        else:
            tkey = (can_id, tail & 0x1F)
            if tail & 0x80:
                active[tkey] = parts = [raw]
            else:
                parts = active.get(tkey)
                if parts is None:
                    c["bad_frames"] += 1  # continuation of a transfer we never saw start
                    return None
                parts.append(raw)
            if not tail & 0x40:
                if len(active) > MAX_ACTIVE_TRANSFERS:
                    active.clear()
                return None
            frames = active.pop(tkey)
        if key in self.lazy:
            return PendingTransfer(self, frames, kind, type_id, src)
        return self.decode(frames, key)

    def decode(self, frames: list, key: tuple[int, int]) -> transport.Transfer | None:
        """The Transfer of one reassembled transfer's CAN ``frames`` of type ``key`` (CRC checked, payload
        decoded: its FAST decoder, else or when that refuses it dronecan) or None (counted in bad_frames).
        Never raises."""
        try:
            tr = None
            fast = FAST.get(key)
            if fast is not None and not any(f.canfd for f in frames):
                f0 = frames[0]
                try:
                    tr = fast(f0.id, [f.data for f in frames], f0.ts_monotonic, f0.ts_real)
                except ValueError:
                    tr = None  # damaged, or a form the fast decoder leaves to dronecan: dronecan judges
            if tr is None:
                tr = transport.Transfer()
                tr.from_frames(
                    [transport.Frame(f.id, f.data, f.ts_monotonic, f.ts_real, f.canfd) for f in frames]
                )
        except Exception:  # dronecan raises TransferError, ValueError, IndexError... on garbage
            self.counters["bad_frames"] += 1
            return None
        self.counters["decoded"] += 1
        return tr


class PendingTransfer:
    """A reassembled transfer of a lazily decoded type: who sent what, decoded only on ``decode()``.

    kind (MSG/SRV), data_type_id and source_node_id come from the CAN id; ``decode()`` decodes it
    (TransferDecoder.decode: the fast decoder of its type, else dronecan) once and caches it."""

    __slots__ = ("_decoder", "_done", "_frames", "_tr", "data_type_id", "kind", "source_node_id")

    def __init__(
        self, decoder: TransferDecoder | None, frames: list, kind: int, data_type_id: int, src: int
    ) -> None:
        self._decoder, self._frames = decoder, frames
        self.kind, self.data_type_id, self.source_node_id = kind, data_type_id, src
        self._tr: transport.Transfer | None = None
        self._done = False

    @classmethod
    def of(cls, tr: transport.Transfer) -> PendingTransfer:
        """An already decoded Transfer seen as a PendingTransfer (for lazy handlers of an eager type)."""
        p = cls(None, [], SRV if tr.service_not_message else MSG, tr.data_type_id, tr.source_node_id)
        p._tr, p._done = tr, True
        return p

    @property
    def service_not_message(self) -> bool:
        return self.kind == SRV

    def decode(self) -> transport.Transfer | None:
        """The decoded transfer (cached; None if damaged)."""
        if not self._done and self._decoder is not None:
            self._done = True
            self._tr = self._decoder.decode(self._frames, (self.kind, self.data_type_id))
            self._frames = []
        return self._tr

    def esc_status(self, t: float) -> EscStatus | None:
        """``status_of(self.decode(), t)`` for an esc.Status (EscStatusListener's record of it, arrival time
        t); None if damaged."""
        tr = self.decode()
        return None if tr is None else status_of(tr, t)


class _IntakePending(PendingTransfer):
    """A PendingTransfer of an esc.Status the port's intake reassembled (DroneCanPort._dispatch_packed):
    ``_fields`` (transfer id and raw fields) when the intake accepted it, decoded on ``decode()`` as the fast
    decoder decodes it (esc_status_transfer, counted as decoded); else ``_datas`` (its frames' data), which
    the decoder judges on ``decode()`` (TransferDecoder.decode: the fast decoder, then dronecan) as it would
    have judged the frames."""

    __slots__ = ("_datas", "_fields", "_id", "_ts")

    def __init__(self, decoder: TransferDecoder, can_id: int, ts: tuple, fields, datas) -> None:
        # PendingTransfer's fields set here in one call (a Status per ESC per 100 ms goes through this)
        self._decoder, self._frames, self._tr, self._done = decoder, [], None, False
        self.kind, self.data_type_id, self.source_node_id = MSG, ESC_STATUS_DTID, can_id & 0x7F
        self._id, self._ts, self._fields, self._datas = can_id, ts, fields, datas

    def decode(self) -> transport.Transfer | None:
        if not self._done:
            self._judge()
        if self._tr is None and self._fields is not None:
            mono, real = self._ts
            self._tr = esc_status_transfer(self._id, *self._fields, mono, real)
        return self._tr

    def _judge(self) -> None:
        """The first decode's verdict: an accepted Status counted as decoded, a refer decoded (and counted)
        by the decoder."""
        self._done = True
        if self._fields is not None:
            self._decoder.counters["decoded"] += 1
        else:
            mono, real = self._ts
            frames = [WireFrame(self._id, bytearray(d), True, mono, real) for d in self._datas]
            self._tr = self._decoder.decode(frames, (self.kind, self.data_type_id))
            self._datas = None

    def esc_status(self, t: float) -> EscStatus | None:
        """``status_of(self.decode(), t)`` (EscStatusListener's record of it, arrival time t), counted as
        decode() counts; for an accepted Status straight from the intake's fields, the values
        esc_status_transfer gives, without the Transfer and payload objects."""
        if not self._done:
            self._judge()
        f = self._fields
        if f is None:
            return None if self._tr is None else status_of(self._tr, t)
        _tid, ec, volt, cur, temp, rpm, pct, idx = f
        return EscStatus(
            idx, self.source_node_id, rpm, _f16_float(volt), _f16_float(cur), _f16_float(temp), pct, ec, t
        )


def _held_status(can_id: int, parts: list) -> bool:
    """Whether a transfer under way in TransferDecoder's table (its CAN id, its frames) is one the intake
    reassembles: classic extended esc.Status message frames of a named node."""
    return (
        not can_id & 0x80
        and can_id & 0x7F != 0
        and (can_id >> 8) & 0xFFFF == ESC_STATUS_DTID
        and all(f.extended and not f.canfd for f in parts)
    )


def node_info_response(
    name: str,
    node_id: int,
    sw_version: tuple[int, int] = (0, 1),
    hw_version: tuple[int, int] = (1, 0),
    unique_id: bytes | None = None,
) -> object:
    """A uavcan.protocol.GetNodeInfo.Response for a hil-stack node (unique id: 16 bytes, hash of name+id)."""
    info = GET_NODE_INFO.Response()
    info.name = name.encode()[:80]
    info.software_version.major, info.software_version.minor = sw_version
    info.hardware_version.major, info.hardware_version.minor = hw_version
    uid = (
        unique_id
        if unique_id is not None
        else hashlib.blake2b(f"{name}/{node_id}".encode(), digest_size=16).digest()
    )
    if len(uid) != 16:
        raise ValueError("unique_id must be 16 bytes")
    info.hardware_version.unique_id = list(uid)
    return info


def fill_node_status(msg: object, uptime_s: float, health: int, mode: int, vendor: int = 0) -> object:
    """Fill a NodeStatus (or GetNodeInfo.Response.status) compound; uptime in whole seconds."""
    msg.uptime_sec = max(0, min(int(uptime_s), 0xFFFFFFFF))  # type: ignore[attr-defined]
    msg.health = health  # type: ignore[attr-defined]
    msg.mode = mode  # type: ignore[attr-defined]
    msg.vendor_specific_status_code = vendor  # type: ignore[attr-defined]
    return msg


Handler = Callable[[transport.Transfer, float], None]


class DroneCanPort:
    """One local DroneCAN node on a bus, polled by the caller (no threads).

    node_id None makes a passive listener (it can still decode everything but sends nothing except
    what its users publish, which then needs a node id). With a node id it publishes NodeStatus every
    `node_status_period_s` of the caller's clock and answers GetNodeInfo.
    """

    def __init__(
        self,
        bus: str | CanBus,
        node_id: int | None = None,
        name: str = "org.hilstack.node",
        node_status_period_s: float | None = 1.0,
    ) -> None:
        if node_id is not None and not 1 <= int(node_id) <= 127:
            raise ValueError(f"DroneCAN node id must be 1..127, got {node_id}")
        self.bus, self._owns_bus = as_bus(bus)
        self.driver: BusDriver = self.bus.driver()
        self.node_id = node_id
        self.name = name
        self.health = NODE_STATUS().HEALTH_OK
        self.mode = NODE_STATUS().MODE_OPERATIONAL
        self.node_info = node_info_response(name, node_id or 0)
        # The Node is used for sending only (transfer ids, framing); we never spin it: poll() reads.
        self.node = dronecan.node.Node(self.driver, node_id=node_id, node_info=self.node_info, mode=self.mode)
        self.decoder = TransferDecoder(dest_ids={node_id} if node_id else set())
        self._handlers: dict[tuple[int, int], list[Handler]] = {}
        #: per key: some handler is eager (a PendingTransfer of that key is decoded before dispatch)
        self._eager_of_lazy: dict[tuple[int, int], bool] = {}
        #: per key whose handlers are all lazy: their functions, called straight with a PendingTransfer
        self._lazy_fns: dict[tuple[int, int], list[Callable[[PendingTransfer, float], None]]] = {}
        self._tickers: list[Callable[[float], float | None]] = []
        self._ticker_due: list[float] = []  # per ticker: the earliest poll time it has work at (its answer)
        self._prev_now = -math.inf  # the clock of the last poll
        self._quiet_until = -math.inf  # a "none" poll with nothing queued before this does nothing
        #: the last poll's clock was behind the one before (a restarted run): for tickers that keep schedules
        self.clock_went_back = False
        self._status_period = node_status_period_s
        self._t0: float | None = None
        self._next_status: float | None = None
        self._request_tid: dict[tuple[int, int], int] = {}
        self.now = 0.0
        #: the esc.Status transfers under way are in the intake's table (True) or the decoder's (False)
        self._packed = False
        #: the intake and the PackedFrames it reads, made when esc.Status gets its first (lazy) handler
        self._intake: StatusIntake | None = None
        self._rx: PackedFrames | None = None
        if node_id:
            self.subscribe(GET_NODE_INFO, self._on_get_node_info, kind=SRV)

    @property
    def counters(self) -> dict[str, int]:
        return self.decoder.counters

    def subscribe(self, dtype: object, handler: Handler, kind: int | None = None, lazy: bool = False) -> None:
        """Call handler(transfer, now) for each decoded transfer of `dtype` (services: those to us).

        lazy: the handler gets a PendingTransfer instead (reassembled, decoded when it calls .decode()),
        for types whose content is needed at a lower rate than it arrives. A type keeps lazy decoding only
        while every handler of it is lazy; eager handlers of a lazy type get the decoded Transfer."""
        key = (dtype.kind if kind is None else kind, dtid(dtype))  # type: ignore[attr-defined]
        self.decoder.wanted.add(key)
        handlers = self._handlers.setdefault(key, [])
        if lazy and (not handlers or key in self.decoder.lazy):
            self.decoder.lazy.add(key)
        elif not lazy:
            self.decoder.lazy.discard(key)
        handlers.append(_Lazy(handler) if lazy else handler)
        all_lazy = all(isinstance(h, _Lazy) for h in handlers)
        self._eager_of_lazy[key] = not all_lazy
        # a PendingTransfer of an all-lazy key goes to the handlers' own functions (what each _Lazy calls)
        self._lazy_fns[key] = [h.fn for h in handlers] if all_lazy else []
        if key == _STATUS_KEY and all_lazy and STATUS_PLAN_OK and self._intake is None:
            # the intake of "once"/"none" polls, its kernel loaded here, before any timed loop
            self._intake, self._rx = StatusIntake(), PackedFrames()

    def add_ticker(self, fn: Callable[[float], float | None]) -> None:
        """Call fn(now) at the end of every poll (periodic work of the port's users, e.g. requests). fn may
        return the earliest clock time it next has work at: polls before it skip fn unless a transfer was
        dispatched or the clock went back (a "none" poll with nothing queued then costs next to nothing);
        None: every poll."""
        self._tickers.append(fn)
        self._ticker_due.append(-math.inf)

    def uptime(self, now: float) -> float:
        return 0.0 if self._t0 is None else now - self._t0

    def poll(
        self, now: float, deadline: float | None = None, max_frames: int | None = None, wire: str = "drain"
    ) -> int:
        """Read every pending frame, dispatch decoded transfers, publish NodeStatus if due; returns frames.

        deadline (time.monotonic() s, wire "drain"): stop reading there, the rest waits for the next poll (a
        flooded bus then costs the caller a bounded time; the excess overflows the socket buffer, as on a
        real bus).
        max_frames: read at most this many frames, the rest waits for the next poll: the bound of a caller
        whose polls must not depend on the wall clock (lockstep), where a deadline would make what it
        sees depend on how fast this machine is at the moment.
        wire: how the transport is read. "drain": until it is empty (frames arriving during the poll are
        taken too). "once": everything it holds now, in one read, then the queue (no last read just to find
        it empty). "none": no read, only the frames already queued for this port (moved off the transport by
        an earlier poll, or sent by other local drivers): for the polls of a caller that knows nothing new
        can have reached the wire since its last one (lockstep: the later HIL_SENSORs of one batch).
        NodeStatus and the due tickers run as in any poll (a "none" poll with nothing queued, no NodeStatus
        and no ticker due returns at once)."""
        went_back = now < self._prev_now  # the caller's clock restarted (a new lockstep run)
        self._prev_now = self.now = now
        self.clock_went_back = went_back
        if wire == "none" and not self.driver.queue and now < self._quiet_until and not went_back:
            return 0  # nothing queued, no read, no NodeStatus and no ticker due: the poll would do nothing
        if self._t0 is None:
            self._t0 = now
            self._next_status = now
        n = 0
        if wire != "drain" and wire != "once" and wire != "none":
            raise ValueError(f"wire must be 'drain', 'once' or 'none', got {wire!r}")
        # lazy esc.Status on a "once" / "none" poll: read packed, Status through the intake
        packed = wire != "drain" and _STATUS_KEY in self.decoder.lazy and STATUS_PLAN_OK
        if packed != self._packed:  # the Status transfers under way move to the table of this poll's path
            self._move_held(packed)
        if packed:
            n, ran = self._dispatch_packed(self._read_packed(wire, max_frames), now)
        else:
            if wire == "drain":
                recv = self.driver.receive
                frames = None
            else:
                if wire == "once":
                    self.driver.bus.pump()
                recv = None
                frames = self._take_queued(max_frames)
            n, ran = self._dispatch(frames, recv, now, deadline, max_frames) if frames or recv else (0, False)
        if (
            self.node_id
            and self._status_period
            and self._next_status is not None
            and now >= self._next_status
        ):
            self._broadcast_node_status(now)
            self._next_status += self._status_period
            if self._next_status <= now:  # caller's clock jumped: do not burst
                self._next_status = now + self._status_period
        quiet = (
            self._next_status
            if self.node_id and self._status_period and self._next_status is not None
            else math.inf
        )
        dues = self._ticker_due
        every = ran or went_back  # a handler ran: a ticker's schedule may have moved
        for i, fn in enumerate(self._tickers):
            if every or now >= dues[i]:
                due = fn(now)
                dues[i] = -math.inf if due is None else due
            if dues[i] < quiet:
                quiet = dues[i]
        self._quiet_until = quiet
        return n

    def _move_held(self, packed: bool) -> None:
        """Hand the esc.Status transfers under way to the path that reads on: packed True, from the plain
        decoder's table to the intake's (StatusIntake, created on first use); False, back. Either table
        then holds them all, so a transfer split between polls of both paths completes as it would in one."""
        self._packed = packed
        active = self.decoder._active
        if packed:
            if self._intake is None:
                self._intake, self._rx = StatusIntake(), PackedFrames()
            for tkey in [k for k, parts in active.items() if _held_status(k[0], parts)]:
                if self._intake.hold(tkey[0] * 32 + tkey[1], [bytes(f.data) for f in active[tkey]]):
                    del active[tkey]
        elif self._intake is not None:
            for key, datas in self._intake.held():
                active[(key >> 5, key & 0x1F)] = [
                    WireFrame(key >> 5, bytearray(d), True, 0.0, 0.0) for d in datas
                ]
            self._intake.clear()

    def _read_packed(self, wire: str, max_frames: int | None) -> PackedFrames:
        """The frames of a "once" or "none" poll (poll's rules: the transport read once, or not at all, then
        this driver's queue; at most max_frames, the rest left queued in order) in the port's PackedFrames:
        straight from the transport's read where it can (BusDriver.receive_packed's rule: nothing queued, no
        IO hooks, the bus's only driver), else copied from the frames."""
        d, pk = self.driver, self._rx
        if wire == "once" and not d.queue and not d._io_hooks:
            k = d.bus.pump_packed(d, pk)
            if k is not None:
                if max_frames is not None and k > max_frames:  # the rest waits in the queue, in order
                    mono, real = time.monotonic(), time.time()
                    d._enqueue_all([pk.frame(i, mono, real) for i in range(max_frames, k)])
                    pk.n = max_frames
                return pk
        if wire == "once":
            d.bus.pump()
        frames = self._take_queued(max_frames)
        if frames:
            pk.fill(frames)
        else:
            pk.n = 0
        return pk

    def _dispatch_packed(self, pk: PackedFrames, now: float) -> tuple[int, bool]:
        """``_dispatch`` of the frames in ``pk``: the esc.Status frames through the intake (one compiled call,
        bridge.dronecan.status_intake; counted in the decoder's counters as its feed counts them), every
        other frame through the decoder's feed; the completed transfers go to their handlers in the order of
        their last frames, as one frame at a time would. A Status goes to its (all lazy) handlers as an
        _IntakePending: decoded from the intake's fields, or, one the intake did not accept, by the decoder
        (TransferDecoder.decode) on its first decode(). Returns (frames, a transfer was dispatched)."""
        n = pk.n
        if not n:
            return 0, False
        it = self._intake
        ne = it.feed(pk.ids, pk.flags, pk.lens, pk.data, n)
        out = it.out
        c = self.decoder.counters
        nf, nbad, nr = out[:3].tolist()
        c["frames"] += nf
        if nbad:
            c["bad_frames"] += nbad
        if not ne and not nr:
            return n, False
        ts = mono, real = time.monotonic(), time.time()
        routed = out[4 : 4 + nr].tolist() if nr else []
        ran = False
        deliver = self._deliver
        decoder = self.decoder
        feed = decoder.feed
        # the Status handlers, as _deliver finds them for a PendingTransfer of a lazy key
        if self._eager_of_lazy.get(_STATUS_KEY):
            fns = None
        else:
            fns = self._lazy_fns.get(_STATUS_KEY, ())
        j = 0
        for e, ev in enumerate(it.ev[:ne].tolist() if ne else ()):
            while j < nr and routed[j] < ev[EV_FRAME]:  # other frames before this Status' last frame
                tr = feed(pk.frame(routed[j], mono, real))
                j += 1
                if tr is not None:
                    ran = deliver(tr, now) or ran
            if ev[EV_OK]:
                p = _IntakePending(decoder, ev[EV_ID], ts, ev[EV_TID : EV_IDX + 1], None)
            else:
                p = _IntakePending(decoder, ev[EV_ID], ts, None, it.refer_datas(e))
            if fns is None:
                ran = deliver(p, now) or ran
                continue
            ran = True  # lazy handlers: delivered as it is
            for h in fns:
                try:
                    h(p, now)
                except Exception:
                    c["handler_errors"] = c.get("handler_errors", 0) + 1
        while j < nr:
            tr = feed(pk.frame(routed[j], mono, real))
            j += 1
            if tr is not None:
                ran = deliver(tr, now) or ran
        return n, ran

    def _take_queued(self, max_frames: int | None) -> list:
        """Up to ``max_frames`` frames off this port's driver queue (all of them for None), in order, with
        the driver's IO hooks called as its ``queued`` would."""
        d = self.driver
        q = d.queue
        if not q:
            return []
        if max_frames is None or len(q) <= max_frames:
            frames = list(q)
            q.clear()
        else:
            frames = [q.popleft() for _ in range(max_frames)]
        if d._io_hooks:
            for f in frames:
                d._rx_hook(f)
        return frames

    def _dispatch(
        self, frames, recv, now: float, deadline: float | None, max_frames: int | None
    ) -> tuple[int, bool]:
        """Feed ``frames`` (or what ``recv(0)`` returns until None, at most max_frames, until the deadline)
        to the decoder and the completed transfers to their handlers; returns (frames read, a transfer was
        dispatched)."""
        feed = self.decoder.feed
        deliver = self._deliver
        n, ran = 0, False
        it = frames if frames is not None else iter(lambda: recv(0), None)
        for raw in it:
            n += 1
            tr = feed(raw)
            if tr is not None and deliver(tr, now):
                ran = True
            if frames is None:
                if max_frames is not None and n >= max_frames:
                    break
                if deadline is not None and n % 16 == 0 and time.monotonic() >= deadline:
                    break
        return n, ran

    def _deliver(self, tr, now: float) -> bool:
        """One completed transfer (a decoded one, or a PendingTransfer of a lazy type) to the handlers of its
        type; False when there was none to deliver (a PendingTransfer decoded for an eager handler that
        turned out damaged). A handler's exception is counted (handler_errors), never raised."""
        if isinstance(tr, PendingTransfer):
            key = (tr.kind, tr.data_type_id)
            if self._eager_of_lazy.get(key):
                tr = tr.decode()  # an eager handler was added after a lazy one
                if tr is None:
                    return False
                handlers = self._handlers.get(key, ())
            else:  # every handler lazy: what each _Lazy would call, without the wrapper
                handlers = self._lazy_fns.get(key, ())
        else:
            key = (SRV if tr.service_not_message else MSG, tr.data_type_id)
            handlers = self._handlers.get(key, ())
        for h in handlers:
            try:
                h(tr, now)
            except Exception:
                c = self.decoder.counters
                c["handler_errors"] = c.get("handler_errors", 0) + 1
        return True

    def _broadcast_node_status(self, now: float) -> None:
        """Our NodeStatus (uptime, health, mode), fast-encoded (bridge.dronecan.esc_status_fast, dronecan's
        bytes), through dronecan for a node that path does not handle."""
        up = max(0, min(int(self.uptime(now)), 0xFFFFFFFF))
        payload = node_status_payload(up, self.health, self.mode)
        if not broadcast_payload(self.node, payload, NODE_STATUS_DTID, NODE_STATUS_CRC):
            self.broadcast(fill_node_status(NODE_STATUS(), self.uptime(now), self.health, self.mode))

    def _queued(self, _timeout: float = 0.0) -> CANFrame | None:
        """The next frame already queued for this port's driver (no transport read), or None."""
        return self.driver.queued()

    def broadcast(self, msg: object, priority: int | None = None) -> None:
        """Broadcast a DSDL message from this node (needs a node id)."""
        self.node.broadcast(msg, priority=priority)

    def request(self, payload: object, dest_node_id: int, priority: int = 30) -> None:
        """Send a service request (responses arrive through subscribe(Type, h, kind=SRV))."""
        if not self.node_id:
            raise ValueError("a passive port (node_id None) cannot send service requests")
        key = (dtid(dronecan.get_dronecan_data_type(payload)), dest_node_id)
        tid = self._request_tid.get(key, 0)
        self._request_tid[key] = (tid + 1) & 0x1F
        tr = transport.Transfer(
            payload=payload,
            source_node_id=self.node_id,
            dest_node_id=dest_node_id,
            transfer_id=tid,
            transfer_priority=priority,
            service_not_message=True,
            request_not_response=True,
        )
        for f in tr.to_frames():
            self.driver.send(f.message_id, f.bytes, extended=True)

    def _on_get_node_info(self, tr: transport.Transfer, now: float) -> None:
        if not tr.request_not_response or not 1 <= int(tr.source_node_id) <= 127:
            return  # a response, or a request from an anonymous node (invalid: nobody to answer)
        fill_node_status(self.node_info.status, self.uptime(now), self.health, self.mode)
        self.node.respond(self.node_info, tr.source_node_id, tr.transfer_id, tr.transfer_priority)

    def close(self) -> None:
        self.driver.close()
        if self._owns_bus:
            self.bus.close()


class _Lazy:
    """A lazy subscriber: gets a PendingTransfer (an already decoded one when the type is eager)."""

    __slots__ = ("fn",)

    def __init__(self, fn: Callable[[PendingTransfer, float], None]) -> None:
        self.fn = fn

    def __call__(self, tr: object, now: float) -> None:
        if not isinstance(tr, PendingTransfer):  # decoded already (an eager subscriber of the same type)
            tr = PendingTransfer.of(tr)  # type: ignore[arg-type]
        self.fn(tr, now)


def _port(bus: str | CanBus | DroneCanPort, node_id: int | None, name: str) -> tuple[DroneCanPort, bool]:
    if isinstance(bus, DroneCanPort):
        return bus, False
    return DroneCanPort(bus, node_id=node_id, name=name), True


class RawCommandPublisher:
    """Broadcasts uavcan.equipment.esc.RawCommand from node `node_id` (the autopilot's ESC output)."""

    def __init__(
        self,
        bus: str | CanBus | DroneCanPort,
        node_id: int = 100,
        name: str = "org.hilstack.autopilot",
        priority: int | None = None,
    ) -> None:
        self.port, self._owns = _port(bus, node_id, name)
        if not self.port.node_id:
            raise ValueError("RawCommandPublisher needs a port with a node id")
        self.priority = priority
        self.sent = 0
        #: the last publish went out whole (the bus refused none of its frames: bridge.can.driver)
        self.last_ok = True
        self._framer = CommandFramer()

    def publish(self, cmds: Sequence[float]) -> list[int]:
        """Broadcast one RawCommand of the normalised commands (index = esc_index); returns the int14s.
        Never raises for a bus fault: a refused frame is counted by the bus and `last_ok` turns False.

        Classic CAN without transfer hooks (always, here): the int14 values and the whole frames (tail
        bytes, CAN ids) come from one compiled call into preallocated arrays
        (bridge.dronecan.raw_command_fast.CommandFramer, byte-identical to dronecan's encoder) with the
        dronecan node's next transfer id (``transfer_id_counters``: stored on only once the commands are
        good), and go to the bus from those arrays in one call (BusDriver.send_packed); otherwise the
        dronecan node encodes them."""
        port = self.port
        counters = transfer_id_counters(port.node) if RAW_COMMAND_PLAN_OK else None
        if counters is not None:
            framer = self._framer
            tid = counters[RAW_COMMAND_DTID]
            nf = framer.pack(cmds, tid, port.node_id, self.priority or DEFAULT_TRANSFER_PRIORITY)
            counters[RAW_COMMAND_DTID] = (tid + 1) & 0x1F  # taken only for good commands, as broadcast
            self.last_ok = port.driver.send_packed(framer.ids, framer.data, framer.lens, nf) == 0
            raw = framer.raw[: len(cmds)].tolist()
        else:
            raw = raw_command(cmds)
            bus_counters = port.bus.counters
            refused = bus_counters["tx_errors"]
            port.broadcast(RAW_COMMAND(cmd=raw), priority=self.priority)
            self.last_ok = bus_counters["tx_errors"] == refused
        self.sent += 1
        return raw

    def poll(self, now: float) -> int:
        return self.port.poll(now)

    def close(self) -> None:
        if self._owns:
            self.port.close()


@dataclass(slots=True)
class EscStatus:
    """One uavcan.equipment.esc.Status as received: SI units, temperature in K, `t` the caller's clock (s)."""

    esc_index: int
    node_id: int
    rpm: int
    voltage: float
    current: float
    temperature_k: float
    power_rating_pct: int
    error_count: int
    t: float


def status_of(tr: transport.Transfer, t: float) -> EscStatus:
    """The EscStatus of a decoded esc.Status transfer that arrived at ``t`` (the caller's clock, s)."""
    m = tr.payload
    return EscStatus(  # positional: EscStatus's field order
        int(m.esc_index),
        int(tr.source_node_id),
        int(m.rpm),
        float(m.voltage),
        float(m.current),
        float(m.temperature),
        int(m.power_rating_pct),
        int(m.error_count),
        t,
    )


class EscStatusListener:
    """Latest esc.Status per esc_index (and how many arrived).

    decode_period_s = 0 (default): every Status is decoded as it arrives. > 0: Status messages are
    reassembled as they arrive but decoded (dronecan's Transfer.from_frames, ~0.2 ms each in Python) at
    most once per ``decode_period_s`` of the caller's clock per sending node, the newest one, and at most
    ``max_decodes_per_poll`` per port poll (spreading the cost instead of a burst of n ESCs). `count`
    counts every Status received; `latest`/`get` give the last decoded one (t = its arrival time). For the
    autopilot, whose only use of ESC telemetry is the GCS (ESC streams at <= 5 Hz).
    """

    def __init__(
        self,
        bus: str | CanBus | DroneCanPort,
        node_id: int | None = None,
        name: str = "org.hilstack.esc-listener",
        decode_period_s: float = 0.0,
        max_decodes_per_poll: int = 1,
    ) -> None:
        if not (math.isfinite(decode_period_s) and decode_period_s >= 0):
            raise ValueError(f"decode_period_s must be >= 0 s, got {decode_period_s}")
        if int(max_decodes_per_poll) < 1:
            raise ValueError(f"max_decodes_per_poll must be >= 1, got {max_decodes_per_poll}")
        self.port, self._owns = _port(bus, node_id, name)
        self.latest: dict[int, EscStatus] = {}
        #: the esc_index of every Status stored in ``latest`` since its one consumer last cleared it (the
        #: autopilot's EscFeedback.bank: it rewrites only those columns); at most one entry per ESC
        self.stored: set[int] = set()
        self.count = 0
        self.decode_period_s = float(decode_period_s)
        self.max_decodes_per_poll = int(max_decodes_per_poll)
        self._pending: dict[int, tuple[PendingTransfer, float]] = {}  # source node -> newest undecoded
        self._next_decode: dict[int, float] = {}  # source node -> earliest caller time of its next decode
        self._earliest_due = math.inf  # min of _next_decode over _pending: no decode pass is due before it
        if self.decode_period_s > 0:
            self.port.subscribe(ESC_STATUS, self._on_pending, lazy=True)
            self.port.add_ticker(self._decode_due)
        else:
            self.port.subscribe(ESC_STATUS, self._on_status)

    def _on_pending(self, p: PendingTransfer, now: float) -> None:
        self.count += 1
        nid = p.source_node_id
        if nid not in self._pending:
            self._earliest_due = min(self._earliest_due, self._next_decode.get(nid, -math.inf))
        self._pending[nid] = (p, now)

    def _decode_due(self, now: float) -> float:
        """Port ticker: decode the due pending Status messages, oldest-due first, a few per poll; returns the
        earliest time a pending one is due (inf with none pending: only an arrival brings work)."""
        if self.port.clock_went_back:  # the caller's clock restarted (a new lockstep run): new schedule
            self._next_decode.clear()
            self._earliest_due = -math.inf
        if not self._pending:
            return math.inf
        if now < self._earliest_due:  # nothing pending is due yet
            return self._earliest_due
        nd = self._next_decode
        pending = self._pending
        if self.max_decodes_per_poll == 1:  # the oldest-due one only (node id breaks ties): no list
            first, t_first = None, math.inf
            for nid in pending:
                t_due = nd.get(nid, -math.inf)
                if now >= t_due and (first is None or t_due < t_first or (t_due == t_first and nid < first)):
                    first, t_first = nid, t_due
            if first is None:
                return self._earliest_due
            due: list = [first]
        else:
            due = sorted((nd.get(nid, -math.inf), nid) for nid in pending if now >= nd.get(nid, -math.inf))
            if not due:
                return self._earliest_due
            due = [nid for _t, nid in due[: self.max_decodes_per_poll]]  # oldest-due first, node id ties
        for nid in due:
            p, t_arrival = self._pending.pop(nid)
            nxt = self._next_decode.get(nid, -math.inf) + self.decode_period_s
            self._next_decode[nid] = nxt if nxt > now else now + self.decode_period_s  # no catch-up burst
            # read packed: the record straight from the intake's fields (_IntakePending); else decoded by
            # bridge.dronecan.esc_status_fast (dronecan's values, ~50x faster) and recorded
            st = p.esc_status(t_arrival)
            if st is not None:
                self.latest[st.esc_index] = st
                self.stored.add(st.esc_index)
        earliest = math.inf
        for nid in pending:
            t_due = nd.get(nid, -math.inf)
            if t_due < earliest:
                earliest = t_due
        self._earliest_due = earliest
        return earliest

    def _on_status(self, tr: transport.Transfer, now: float) -> None:
        self.count += 1
        self._store(tr, now)

    def _store(self, tr: transport.Transfer, now: float) -> None:
        st = status_of(tr, now)
        self.latest[st.esc_index] = st
        self.stored.add(st.esc_index)

    def poll(self, now: float) -> int:
        return self.port.poll(now)

    def get(self, esc_index: int) -> EscStatus | None:
        return self.latest.get(esc_index)

    def close(self) -> None:
        if self._owns:
            self.port.close()


@dataclass
class NodeEntry:
    """A node seen on the bus: NodeStatus fields, `last_seen` (caller's clock, s), GetNodeInfo name."""

    node_id: int
    health: int
    mode: int
    uptime_s: int
    vendor_status: int
    last_seen: float
    name: str | None = None
    sw_version: tuple[int, int] | None = None
    unique_id: bytes | None = None
    info_requests: int = 0
    next_request: float = field(default=0.0, repr=False)


class NodeMonitor:
    """Nodes seen via NodeStatus; with a node id (and query_info) asks each new node for GetNodeInfo."""

    def __init__(
        self,
        bus: str | CanBus | DroneCanPort,
        node_id: int | None = None,
        query_info: bool = True,
        name: str = "org.hilstack.monitor",
        retry_s: float = 1.0,
        max_requests: int = 3,
    ) -> None:
        self.port, self._owns = _port(bus, node_id, name)
        self.nodes: dict[int, NodeEntry] = {}
        #: bumped whenever a node appears or its health changes (the autopilot's EscFeedback.bank rereads
        #: the nodes' health only then)
        self.health_version = 0
        self.query_info = query_info and bool(self.port.node_id)
        self.retry_s = retry_s
        self.max_requests = max_requests
        self.port.subscribe(NODE_STATUS, self._on_status)
        if self.query_info:
            self.port.subscribe(GET_NODE_INFO, self._on_info, kind=SRV)
            self.port.add_ticker(self._request_missing_info)

    def _on_status(self, tr: transport.Transfer, now: float) -> None:
        m = tr.payload
        nid = int(tr.source_node_id)
        e = self.nodes.get(nid)
        health = int(m.health)
        if e is None:
            e = self.nodes[nid] = NodeEntry(nid, 0, 0, 0, 0, now, next_request=now)
            self.health_version += 1
        elif e.health != health:
            self.health_version += 1
        e.health, e.mode, e.uptime_s = health, int(m.mode), int(m.uptime_sec)
        e.vendor_status, e.last_seen = int(m.vendor_specific_status_code), now

    def _on_info(self, tr: transport.Transfer, now: float) -> None:
        if tr.request_not_response:
            return
        m = tr.payload
        nid = int(tr.source_node_id)
        e = self.nodes.get(nid)
        if e is None:
            e = self.nodes[nid] = NodeEntry(
                nid, int(m.status.health), int(m.status.mode), int(m.status.uptime_sec), 0, now
            )
            self.health_version += 1
        e.name = bytes(m.name).decode(errors="replace")
        e.sw_version = (int(m.software_version.major), int(m.software_version.minor))
        e.unique_id = bytes(m.hardware_version.unique_id)

    def _request_missing_info(self, now: float) -> None:
        for e in self.nodes.values():
            if e.name is None and e.info_requests < self.max_requests and now >= e.next_request:
                e.info_requests += 1
                e.next_request = now + self.retry_s
                try:
                    self.port.request(GET_NODE_INFO.Request(), e.node_id)
                except Exception:  # bus trouble: retried at the next due poll
                    self.port.counters["send_errors"] = self.port.counters.get("send_errors", 0) + 1

    def poll(self, now: float) -> int:
        """Poll the port (which also sends due GetNodeInfo requests); returns frames read."""
        return self.port.poll(now)

    def names(self) -> dict[int, str | None]:
        return {nid: e.name for nid, e in self.nodes.items()}

    def close(self) -> None:
        if self._owns:
            self.port.close()
