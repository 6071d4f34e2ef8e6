"""bridge.dronecan.port: the RawCommand publisher against dronecan's Node.broadcast, the esc.Status
listener against dronecan's decoding, DroneCanPort.poll without a wire read, and TransferDecoder's
reassembly against dronecan's transfer manager."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from dronecan import transport as dronecan_transport
from dronecan.driver.common import CANFrame

from bridge.can import VirtualBus
from bridge.dronecan.port import (
    ESC_STATUS,
    MSG,
    NODE_STATUS,
    DroneCanPort,
    EscStatusListener,
    PendingTransfer,
    TransferDecoder,
    id_fields,
)


def test_raw_command_publisher_frames_equal_dronecan_node_broadcast():
    """The publisher's fast path puts on the bus what dronecan's Node.broadcast puts there (same ids, same
    transfer-id sequence), and the simulator side decodes it with dronecan."""
    import os

    from bridge.can import open_bus
    from bridge.dronecan.port import RAW_COMMAND, DroneCanPort, RawCommandPublisher

    name = f"virtual:fast-{os.getpid()}-{random.random()}"
    bus_fast, bus_ref = open_bus(name + "a"), open_bus(name + "b")
    rx_fast, rx_ref = bus_fast.driver(), bus_ref.driver()
    pub = RawCommandPublisher(bus_fast, node_id=42)
    ref = DroneCanPort(bus_ref, node_id=42, name="org.hilstack.autopilot")
    rng = np.random.default_rng(2)
    for _ in range(70):  # past the 5-bit transfer id wrap
        cmds = list(rng.uniform(-1.1, 1.1, 8))
        raw = pub.publish(cmds)
        ref.broadcast(RAW_COMMAND(cmd=raw))
        got, want = [], []
        while (f := rx_fast.receive(0)) is not None:
            got.append((f.id, bytes(f.data), f.extended))
        while (f := rx_ref.receive(0)) is not None:
            want.append((f.id, bytes(f.data), f.extended))
        assert got == want and len(got) == 3
    pub.close()
    ref.close()


def test_raw_command_publisher_on_mcast_sends_dronecans_frames_and_keeps_its_transfer_ids(mcast_bus):
    """On a real mcast bus where the publisher's driver is the bus's only one (the packets built compiled
    from the framer's arrays: BusDriver.send_packed), a peer bus receives dronecan's own frames of each
    RawCommand (Transfer.to_frames with the node's transfer id, past the 5-bit wrap); a bad command raises
    raw_command's error, sends nothing and takes no transfer id."""
    import pytest
    from dronecan import transport
    from dronecan.node import DEFAULT_TRANSFER_PRIORITY

    from bridge.can import open_bus
    from bridge.dronecan.esc_wire import raw_command
    from bridge.dronecan.port import RAW_COMMAND, RawCommandPublisher

    rx_bus = open_bus(mcast_bus)
    pub = RawCommandPublisher(open_bus(mcast_bus), node_id=42)
    rx = rx_bus.driver()
    rng = np.random.default_rng(5)
    try:
        for k in range(70):
            cmds = rng.uniform(-1.1, 1.1, rng.integers(1, 21))
            if k == 40:
                with pytest.raises(ValueError) as info:
                    pub.publish([0.0, float("nan")])
                with pytest.raises(ValueError) as plain:
                    raw_command([0.0, float("nan")])
                assert str(info.value) == str(plain.value)
            raw = pub.publish(cmds)
            assert raw == raw_command(cmds) and pub.last_ok
            want = [
                (f.message_id, bytes(f.bytes))
                for f in transport.Transfer(
                    payload=RAW_COMMAND(cmd=raw),
                    source_node_id=42,
                    transfer_id=k,
                    transfer_priority=DEFAULT_TRANSFER_PRIORITY,
                ).to_frames()
            ]
            got = []
            for _ in range(200):  # the datagrams cross the kernel: wait a little for all of them
                rx_bus.wait(0.01)
                while (f := rx.receive(0)) is not None:
                    got.append((f.id, bytes(f.data)))
                if len(got) >= len(want):
                    break
            assert got == want, k
    finally:
        pub.close()
        pub.port.bus.close()
        rx_bus.close()


def test_esc_status_listener_with_fast_decoder_stores_dronecan_values():
    """The autopilot's lazy listener decodes with the fast decoder and stores what dronecan decodes; both
    note in `stored` the esc_index of each Status they store."""
    import os

    from bridge.can import open_bus
    from bridge.dronecan.port import DroneCanPort, EscStatusListener
    from vehicle_sim.faces.esc_nodes import EscBank

    name = f"virtual:escl-{os.getpid()}-{random.random()}"
    bus_a, bus_b = open_bus(name), open_bus(name)
    bank = EscBank(bus_a, [(0, 31, "e0"), (1, 32, "e1")], status_rate_hz=20.0, stagger=False)
    port_fast = DroneCanPort(bus_b, node_id=90, name="org.hilstack.t")
    fast = EscStatusListener(port_fast, decode_period_s=0.01, max_decodes_per_poll=4)
    port_ref = DroneCanPort(open_bus(name), node_id=91, name="org.hilstack.r")
    ref = EscStatusListener(port_ref)  # eager: dronecan's Transfer.from_frames
    for k in range(50):
        now = 0.05 * k
        bank.set_telemetry(0, 1234.0 - 60 * k, 15.9, 3.3 + k, 301.7, 42.0)
        bank.set_telemetry(1, -800.0, 16.1, 0.01 * k, 299.0, 7.0, error=k % 10 == 0)
        bank.poll(now)
        before = [dict(x.latest) for x in (fast, ref)]
        fast.poll(now)
        ref.poll(now)
        for x, was in zip((fast, ref), before, strict=True):  # `stored`: exactly the ESCs stored anew
            assert x.stored == {i for i, st in x.latest.items() if was.get(i) is not st}, k
            x.stored.clear()
        for i in (0, 1):
            a, b = fast.get(i), ref.get(i)
            assert a is not None and a == b, (k, i)
    assert fast.count == ref.count >= 90
    for x in (bank, port_fast, port_ref):
        x.close()


def test_poll_without_wire_read_dispatches_only_queued_frames():
    """wire="none" takes what an earlier poll moved off the transport, never the transport itself; the
    tickers (here the listener's decode schedule) run as in a full poll."""
    name = f"apfast-{random.randrange(1 << 30)}"
    esc_bus, ap_bus = VirtualBus(name), VirtualBus(name)  # two attachments: frames cross the "wire"
    try:
        esc = DroneCanPort(esc_bus, node_id=20, name="esc", node_status_period_s=None)
        ap = DroneCanPort(ap_bus, node_id=10, name="ap", node_status_period_s=None)
        listener = EscStatusListener(ap, decode_period_s=0.05)
        arrivals = []
        ap.subscribe(ESC_STATUS, lambda p, now: arrivals.append(now), lazy=True)

        def status(rpm: int) -> None:
            esc.broadcast(
                ESC_STATUS(error_count=0, voltage=16.0, current=1.0, temperature=300.0, rpm=rpm, esc_index=3)
            )

        status(1200)
        assert ap.poll(0.0, wire="none") == 0 and arrivals == [] and listener.count == 0
        assert ap.poll(0.004, wire="once") == 3 and arrivals == [0.004] and listener.get(3).rpm == 1200
        status(1300)
        ap.driver.bus.pump()  # on the driver's queue now (what a poll that stopped at max_frames leaves)
        assert ap.poll(0.008, wire="none") == 3 and arrivals == [0.004, 0.008]
        assert listener.count == 2 and listener.get(3).rpm == 1200  # decoded no sooner than 0.05 s after
        ap.poll(0.06, wire="none")  # no frame, but the ticker runs: the pending Status decoded now
        assert listener.get(3).rpm == 1300 and listener.get(3).t == 0.008
        with pytest.raises(ValueError, match="wire must be"):
            ap.poll(0.07, wire="sometimes")
    finally:
        esc_bus.close()
        ap_bus.close()


def _reference_feed(stream, wanted):
    """What TransferDecoder.feed returned before its reassembly was inlined: dronecan's TransferManager."""
    tm = dronecan_transport.TransferManager()
    out = []
    for raw in stream:
        kind, type_id, _src, _dest = id_fields(raw.id)
        if not raw.extended or (kind, type_id) not in wanted or not raw.data:
            out.append(None)
            continue
        frame = dronecan_transport.Frame(raw.id, raw.data)
        if not frame.start_of_transfer and frame.transfer_key not in tm.active_transfers:
            out.append(None)
            continue
        frames = tm.receive_frame(frame)
        out.append(None if not frames else [bytes(f.bytes) for f in frames])
    return out, sorted(tm.active_transfers)


def test_feed_reassembles_as_dronecans_transfer_manager():
    """Interleaved multi-frame transfers with lost starts and ends, repeats, empty and base-id frames: the
    same transfers complete from the same frames, and the same ones are left half done."""
    rng = random.Random(7)
    stream = []
    for k in range(1500):
        nid = rng.randint(20, 27)
        if rng.random() < 0.7:
            msg = ESC_STATUS(
                error_count=k, voltage=16.0, current=0.5, temperature=300.0, rpm=rng.randint(-9, 9)
            )
        else:
            msg = NODE_STATUS(uptime_sec=k, health=0, mode=0)
        tr = dronecan_transport.Transfer(payload=msg, source_node_id=nid, transfer_id=rng.randint(0, 31))
        frames = [(f.message_id, bytes(f.bytes)) for f in tr.to_frames()]
        r = rng.random()
        if r < 0.05:
            frames = frames[1:]
        elif r < 0.1:
            frames = frames[:-1]
        elif r < 0.13:
            frames = frames + frames
        elif r < 0.15:
            frames = [(frames[0][0], b"")]
        stream += [CANFrame(i, bytearray(b), rng.random() > 0.01) for i, b in frames]
        if rng.random() < 0.3 and len(stream) > 2:
            j = rng.randrange(len(stream) - 1)
            stream[j], stream[-1] = stream[-1], stream[j]
    dec = TransferDecoder()
    dec.want(ESC_STATUS)
    dec.want(NODE_STATUS)
    dec.lazy.add((MSG, ESC_STATUS.default_dtid))  # kept reassembled (PendingTransfer), as the autopilot does
    want, half_done = _reference_feed(stream, dec.wanted)
    completed = 0
    for raw, ref in zip(stream, want, strict=True):
        tr = dec.feed(raw)
        assert (tr is None) == (ref is None)
        if isinstance(tr, PendingTransfer):
            assert [bytes(f.data) for f in tr._frames] == ref  # the very frames dronecan completed
            completed += 1
        elif tr is not None:
            assert tr.payload.uptime_sec == _node_status_of(ref).uptime_sec
    assert sorted(dec._active) == half_done and half_done  # the same transfers left half done
    assert completed > 500 and dec.counters["frames"] == len(stream) and dec.counters["bad_frames"] > 0


def _node_status_of(frames: list[bytes]):
    tr = dronecan_transport.Transfer()
    tr.from_frames([dronecan_transport.Frame(NODE_STATUS.default_dtid << 8 | 20, b) for b in frames])
    return tr.payload


class _EveryPollPort(DroneCanPort):
    """The reference port: every ticker runs at every poll (none reports when it next has work), so no poll
    is ever skipped."""

    def add_ticker(self, fn) -> None:
        super().add_ticker(lambda now: (fn(now), None)[1])


def test_quiet_polls_change_nothing_a_poll_every_time_would_do():
    """The autopilot's lockstep polls ("once" after each answer, "none" at the other sensor frames, a "none"
    poll with nothing queued and no ticker or NodeStatus due returning at once) leave its ESC feedback
    (EscStatusListener latest/count, NodeMonitor nodes, per-node arrivals) and its own NodeStatus exactly
    as a port that runs every ticker at every poll, through a clock restart."""
    import os

    from bridge.can import open_bus
    from bridge.dronecan.port import NodeMonitor

    rng = random.Random(21)
    name = f"virtual:quiet-{os.getpid()}-{random.random()}"
    sides = []
    for tag, cls in (("fast", DroneCanPort), ("ref", _EveryPollPort)):
        bus = open_bus(f"{name}-{tag}")
        port = cls(bus, node_id=10, name="org.hilstack.autopilot")
        arrivals: dict[int, int] = {}

        def arrived(p, now, a=arrivals) -> None:
            a[p.source_node_id] = a.get(p.source_node_id, 0) + 1

        port.subscribe(ESC_STATUS, arrived, lazy=True)
        listener = EscStatusListener(port, decode_period_s=0.05)
        monitor = NodeMonitor(port, query_info=False)
        sides.append((bus, bus.driver(), bus.driver(), port, listener, monitor, arrivals))
    tid = dict.fromkeys(range(20, 28), 0)
    t, quiet = 0.0, 0
    for k in range(3000):
        if k == 1800:
            t = 0.3  # a new run on the same port: the clock goes back
        t = round(t + 0.004, 6)
        wire = "once" if k % 5 == 0 else "none"
        if wire == "once":
            for nid in rng.sample(range(20, 28), rng.choice([0, 1, 1, 2, 3])):
                msg = (
                    ESC_STATUS(esc_index=nid - 20, rpm=rng.randint(-3000, 3000), voltage=16.0, error_count=k)
                    if rng.random() < 0.85
                    else NODE_STATUS(uptime_sec=k, health=rng.randint(0, 3), mode=0)
                )
                frames = dronecan_transport.Transfer(
                    payload=msg, source_node_id=nid, transfer_id=tid[nid]
                ).to_frames()
                tid[nid] = (tid[nid] + 1) & 31
                for _bus, tx, *_ in sides:
                    for f in frames:
                        tx.send(f.message_id, f.bytes, extended=True)
        got = []
        for _bus, _tx, rx, port, listener, monitor, arrivals in sides:
            before = port._quiet_until
            n = port.poll(t, max_frames=2048, wire=wire)
            quiet += port is sides[0][3] and wire == "none" and n == 0 and t < before
            own = [(f.id, bytes(f.data)) for f in rx.receive_all()]
            got.append((n, dict(listener.latest), listener.count, dict(monitor.nodes), dict(arrivals), own))
        assert got[0] == got[1], k
    assert quiet > 1500 and sides[0][4].count > 500 and len(sides[0][5].nodes) == 8  # the fast path ran
    for bus, _tx, _rx, port, *_ in sides:
        port.close()
        bus.close()


def test_own_node_status_frames_equal_dronecan_node_broadcast():
    """The port's NodeStatus (fast-encoded) is what dronecan's Node.broadcast of the same message sends."""
    import os

    import dronecan

    from bridge.can import open_bus
    from bridge.dronecan.port import fill_node_status

    name = f"virtual:ns-{os.getpid()}-{random.random()}"
    bus_fast, bus_ref = open_bus(name + "a"), open_bus(name + "b")
    rx_fast, rx_ref = bus_fast.driver(), bus_ref.driver()
    port = DroneCanPort(bus_fast, node_id=10)
    node = dronecan.node.Node(bus_ref.driver(), node_id=10)
    for k in range(40):  # past the transfer id wrap
        port.health = k % 4
        port.poll(0.5 * k)
        if k % 2 == 0:
            node.broadcast(fill_node_status(NODE_STATUS(), 0.5 * k, port.health, port.mode))
        got = [(f.id, bytes(f.data)) for f in rx_fast.receive_all()]
        want = [(f.id, bytes(f.data)) for f in rx_ref.receive_all()]
        assert got == want and len(got) == (k % 2 == 0), k
    port.close()
    for b in (bus_fast, bus_ref):
        b.close()


def test_node_monitor_health_version_moves_exactly_when_a_node_appears_or_its_health_changes():
    """EscFeedback.bank rereads the nodes' health only when NodeMonitor.health_version moved: a NodeStatus
    from a new node or with another health moves it, one repeating a node's health does not."""
    from types import SimpleNamespace

    from bridge.dronecan.port import NodeMonitor

    monitor = NodeMonitor(VirtualBus(f"hv-{random.randrange(1 << 30)}"), query_info=False)
    rng = random.Random(5)
    for k in range(400):
        nid, health = rng.choice((10, 11, 12)), rng.choice((0, 0, 0, 1, 2))
        before = (monitor.health_version, {n: e.health for n, e in monitor.nodes.items()})
        msg = SimpleNamespace(health=health, mode=0, uptime_sec=k, vendor_specific_status_code=0)
        monitor._on_status(SimpleNamespace(payload=msg, source_node_id=nid), 0.1 * k)
        changed = before[1].get(nid) != health
        assert monitor.health_version == before[0] + changed, k
        assert monitor.nodes[nid].health == health
    monitor.close()


def _plain_decode_due(pending: dict, next_decode: dict, now: float, most: int) -> tuple[list, float]:
    """The reference schedule of EscStatusListener._decode_due: the due nodes (now >= their next decode
    time, -inf for a node never decoded) oldest-due first, node id breaking ties, at most ``most``; then the
    earliest next decode time of the nodes still pending (inf for none)."""
    due = sorted(
        (next_decode.get(nid, -math.inf), nid) for nid in pending if now >= next_decode.get(nid, -math.inf)
    )
    picked = [nid for _t, nid in due[:most]]
    left = [nid for nid in pending if nid not in picked]
    return picked, min((next_decode.get(nid, -math.inf) for nid in left), default=math.inf)


class _Damaged:
    """A pending Status that notes its decode (``esc_status``) in ``order`` and turns out damaged (nothing
    stored: the schedule moves as for a good one)."""

    def __init__(self, nid: int, order: list) -> None:
        self.nid, self.order = nid, order

    def esc_status(self, t: float):
        self.order.append(self.nid)


@pytest.mark.parametrize("most", [1, 3])
def test_decode_schedule_picks_as_the_plain_schedule(most):
    """_decode_due over random pending sets and schedules (ties, never-decoded nodes, node 0, nothing due)
    decodes the nodes the plain schedule picks, in its order, and returns its next due time."""
    from bridge.dronecan.port import EscStatusListener

    listener = EscStatusListener(VirtualBus(f"dd-{random.randrange(1 << 30)}"), decode_period_s=0.05,
                                 max_decodes_per_poll=most)  # fmt: skip
    rng = random.Random(11 + most)
    for k in range(2000):
        nodes = rng.sample(range(0, 12), rng.randint(1, 6))
        times = [-math.inf, 0.0, 0.01, 0.02, 0.02, 0.05]
        nd = {nid: rng.choice(times) for nid in nodes if rng.random() < 0.8}
        order: list[int] = []
        pending = {nid: (_Damaged(nid, order), 0.0) for nid in nodes}
        listener._pending, listener._next_decode, listener._earliest_due = dict(pending), dict(nd), -math.inf
        now = rng.choice([0.0, 0.01, 0.02, 0.03])
        want, want_due = _plain_decode_due(pending, nd, now, most)
        got_due = listener._decode_due(now)
        assert order == want, k
        assert set(listener._pending) == set(nodes) - set(want), k
        if want:
            assert got_due == want_due, k
    listener.close()
