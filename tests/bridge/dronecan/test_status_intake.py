"""bridge.dronecan.status_intake through DroneCanPort's "once"/"none" polls (lazy esc.Status read packed,
one compiled call per read) against the plain TransferDecoder fed the same frames one by one: the same
transfers delivered in the same order with the same decoded values (or None for a damaged one), the same
counters, over random streams of good and damaged Status transfers among other traffic, split across reads
and across polls of every wire mode (drain polls reassemble with the plain decoder: the transfers under way
move between the two tables). tests/bridge/dronecan/test_port.py and test_esc_status_fast.py prove the
plain decoder and the fast Status decoder against dronecan."""

from __future__ import annotations

import math
import os
import random

import dronecan
from dronecan import transport

from bridge.can import open_bus
from bridge.can.driver import WireFrame
from bridge.dronecan.port import ESC_STATUS, MSG, NODE_STATUS, DroneCanPort, TransferDecoder
from bridge.dronecan.status_intake import INTAKE_MAX_FRAMES

STATUS_KEY, NODE_KEY = (MSG, ESC_STATUS.default_dtid), (MSG, NODE_STATUS.default_dtid)
F16_EDGES = [0.0, -0.0, 65504.0, 1e9, -1e9, math.inf, -math.inf, math.nan, 6e-8, 1e-9, 15.9, -3.25]


def _status(rng) -> object:
    st = ESC_STATUS()
    st.error_count = rng.choice([0, 1, rng.randrange(1 << 32), (1 << 32) - 1])
    st.voltage = rng.choice([*F16_EDGES, rng.uniform(0, 60)])
    st.current = rng.choice([*F16_EDGES, rng.uniform(-100, 100)])
    st.temperature = rng.choice([*F16_EDGES, rng.uniform(250, 400)])
    st.rpm = rng.choice([0, -(1 << 17), (1 << 17) - 1, rng.randint(-(1 << 17), (1 << 17) - 1)])
    st.power_rating_pct = rng.randrange(128)
    st.esc_index = rng.randrange(32)
    return st


def _frames(payload, node: int, tid: int, prio: int = 16) -> list[tuple[int, bytearray]]:
    tr = transport.Transfer(payload=payload, source_node_id=node, transfer_id=tid, transfer_priority=prio)
    return [(f.message_id, bytearray(f.bytes)) for f in tr.to_frames()]


def _stream(rng) -> list[tuple[int, bytearray, bool, bool]]:
    """Frames (can_id, data, extended, canfd): interleaved esc.Status transfers of five nodes, good and
    damaged (a bit flipped, a frame dropped, doubled or swapped, an empty frame, a continuation never
    started, a one-frame Status too short to decode, a restart of a transfer under way), among NodeStatus,
    RawCommand, a GetNodeInfo request, base ids, and a CAN FD Status frame of a sixth node."""
    transfers = []
    for _ in range(150):
        fr = _frames(
            _status(rng), rng.choice([1, 10, 11, 42, 127]), rng.randrange(32), rng.choice([0, 16, 31])
        )
        damage = rng.random()
        if damage < 0.06:
            f = rng.randrange(len(fr))
            if fr[f][1]:
                fr[f][1][rng.randrange(len(fr[f][1]))] ^= 1 << rng.randrange(8)
        elif damage < 0.11:
            del fr[rng.randrange(len(fr))]
        elif damage < 0.15:
            fr.insert(rng.randrange(len(fr) + 1), fr[rng.randrange(len(fr))])
        elif damage < 0.18:
            fr[0], fr[1] = fr[1], fr[0]
        elif damage < 0.20:
            fr.insert(rng.randrange(len(fr) + 1), (fr[0][0], bytearray()))
        elif damage < 0.22:
            fr.insert(0, (fr[0][0], bytearray([1, 2, 3, 0x20 | (fr[0][1][-1] & 0x1F)])))
        elif damage < 0.24:
            fr = [(fr[0][0], bytearray([1, 2, 3, 4, 5, 6, 7, 0xC0 | (fr[0][1][-1] & 0x1F)]))]
        elif damage < 0.26:
            fr = fr[:1] + fr  # a start frame again: the transfer restarts
        transfers.append([(i, d, True, False) for i, d in fr])
    for k in range(6):
        ns = dronecan.uavcan.protocol.NodeStatus(uptime_sec=k, health=k % 4)
        transfers.append([(i, d, True, False) for i, d in _frames(ns, 10 + k, k)])
    rc = dronecan.uavcan.equipment.esc.RawCommand(cmd=[100, -200, 300, 0, 1, 2])
    transfers.append([(i, d, True, False) for i, d in _frames(rc, 100, 7)])
    req = transport.Transfer(
        payload=dronecan.uavcan.protocol.GetNodeInfo.Request(),
        source_node_id=5,
        dest_node_id=9,
        transfer_id=2,
        service_not_message=True,
        request_not_response=True,
    )
    transfers.append([(f.message_id, bytearray(f.bytes), True, False) for f in req.to_frames()])
    transfers.append([(0x123, bytearray(b"base"), False, False)])
    st = _status(rng)
    fd = transport.Transfer(payload=st, source_node_id=77, transfer_id=4, canfd=True).to_frames()
    transfers.append([(f.message_id, bytearray(f.bytes), True, True) for f in fd])
    rng.shuffle(transfers)
    out = []
    todo = [list(t) for t in transfers]
    live: list[list] = []
    while todo or live:  # interleaved: a few transfers under way at once, as on a bus of a few nodes
        while todo and len(live) < 5:
            live.append(todo.pop())
        t = rng.randrange(len(live))
        out.append(live[t].pop(0))
        if not live[t]:
            live.pop(t)
    return out


def _record(tr) -> tuple:
    """A delivered transfer as comparable values (floats by repr: NaN equal to NaN)."""
    if tr is None:
        return (None,)
    m = tr.payload
    if tr.data_type_id == ESC_STATUS.default_dtid:
        vals = (m.error_count, m.voltage, m.current, m.temperature, m.rpm, m.power_rating_pct, m.esc_index)
    else:
        vals = (m.uptime_sec, m.health, m.mode, m.sub_mode, m.vendor_specific_status_code)
    return (tr.data_type_id, tr.source_node_id, tr.transfer_id, tr.transfer_priority, repr(vals))


def _plain(stream) -> tuple[list, dict]:
    dec = TransferDecoder(wanted={STATUS_KEY, NODE_KEY}, dest_ids=set())
    dec.lazy.add(STATUS_KEY)
    got = []
    for can_id, data, ext, fd in stream:
        tr = dec.feed(WireFrame(can_id, bytearray(data), ext, 0.0, 0.0, fd))
        if tr is not None:
            if tr.data_type_id == ESC_STATUS.default_dtid:
                got.append(("status", tr.source_node_id, _record(tr.decode())))
            else:
                got.append(("node", _record(tr)))
    return got, dec.counters


def _port(bus) -> tuple[DroneCanPort, list]:
    port = DroneCanPort(bus, node_id=None)
    got: list = []
    port.subscribe(
        ESC_STATUS, lambda p, now: got.append(("status", p.source_node_id, _record(p.decode()))), lazy=True
    )
    port.subscribe(NODE_STATUS, lambda tr, now: got.append(("node", _record(tr))))
    return port, got


def test_packed_polls_deliver_what_the_plain_decoder_decodes():
    for seed in range(10):
        rng = random.Random(seed)
        stream = _stream(rng)
        want, want_counters = _plain(stream)
        port, got = _port(f"virtual:intake-{os.getpid()}-{seed}")
        try:
            assert port._intake is not None
            i, t, modes = 0, 0.0, set()
            while i < len(stream) or port.driver.queue:
                chunk = stream[i : i + rng.choice([0, 1, 2, 3, 5, 8, 70])]
                i += len(chunk)
                port.driver.queue.extend(WireFrame(c, bytearray(d), e, 0.0, 0.0, f) for c, d, e, f in chunk)
                wire = rng.choice(["once", "none", "none", "drain"])
                modes.add(wire)
                t += 0.004
                port.poll(t, max_frames=rng.choice([None, 1, 4, 2048]), wire=wire)
            assert got == want, seed
            assert port.counters == want_counters, seed
            assert modes == {"once", "none", "drain"}
            c = want_counters
            assert c["bad_frames"] > 0 and c["ignored"] > 0 and c["unknown_id"] > 0 and c["decoded"] > 80
            assert any(r[2] == (None,) for r in want if r[0] == "status")  # damaged Status delivered as None
        finally:
            port.close()


def test_packed_polls_read_straight_from_mcast(mcast_bus):
    """The "once" poll on an mcast bus reads into the arrays (pump_packed): the classic frames of a random
    stream sent by another node arrive as the plain decoder decodes them."""
    rng = random.Random(99)
    stream = [f for f in _stream(rng) if not f[3] and f[2]]
    want, want_counters = _plain(stream)
    tx, rx = open_bus(mcast_bus), open_bus(mcast_bus)
    port, got = _port(rx)
    try:
        sender = tx.driver()
        for k in range(0, len(stream), 40):  # 40 frames per read: well inside the socket buffer
            assert sender.send_frames([(c, bytes(d)) for c, d, _e, _f in stream[k : k + 40]]) == 0
            for _ in range(100):
                before = port.counters["frames"]
                port.poll(k * 0.01, wire="once")
                if port.counters["frames"] >= min(k + 40, len(stream)):
                    break
                assert port.counters["frames"] >= before
        assert got == want
        assert port.counters == want_counters
    finally:
        port.close()
        rx.close()
        tx.close()


def test_a_status_longer_than_the_table_holds_is_a_bad_frame():
    """The one bound where the intake and the plain decoder part: a Status transfer of more frames than
    INTAKE_MAX_FRAMES (no ESC sends one) is dropped and counted in bad_frames."""
    can_id = (16 << 24) | (ESC_STATUS.default_dtid << 8) | 10
    n = INTAKE_MAX_FRAMES + 2
    tails = [(0x80 if f == 0 else 0x40 if f == n - 1 else 0) | 0x20 * (f & 1) | 3 for f in range(n)]
    port, got = _port(f"virtual:intake-long-{os.getpid()}")
    try:
        port.driver.queue.extend(
            WireFrame(can_id, bytearray([f] * 7 + [t]), True, 0.0, 0.0) for f, t in enumerate(tails)
        )
        port.poll(0.0, wire="none")
        assert got == [] and port.counters["bad_frames"] == 1 and port.counters["frames"] == n
    finally:
        port.close()


def test_a_lazy_listener_records_the_same_statuses_read_packed_as_read_plain():
    """EscStatusListener (decode_period_s > 0: its records come from the intake's fields when read packed)
    polled "none" holds, poll by poll, the records of one polled "drain" (the plain decoder) over the same
    frames and clock: the same latest Status per ESC, the same count and counters."""
    from bridge.dronecan.port import EscStatusListener

    for seed in range(4):
        rng = random.Random(100 + seed)
        stream = _stream(rng)
        sides = []
        for wire in ("none", "drain"):
            port = DroneCanPort(f"virtual:intake-l-{os.getpid()}-{seed}-{wire}", node_id=None)
            sides.append((wire, port, EscStatusListener(port, decode_period_s=0.05, max_decodes_per_poll=1)))
        try:
            i, t = 0, 0.0
            while i < len(stream) + 40:
                chunk = stream[i : i + rng.choice([0, 1, 3, 6])]
                i += max(1, len(chunk))
                t += 0.004
                for wire, port, _listener in sides:
                    port.driver.queue.extend(
                        WireFrame(c, bytearray(d), e, 0.0, 0.0, f) for c, d, e, f in chunk
                    )
                    port.poll(t, wire=wire)
                (_, p_packed, packed), (_, p_plain, plain) = sides
                assert {k: repr(v) for k, v in packed.latest.items()} == {
                    k: repr(v) for k, v in plain.latest.items()
                }
                assert packed.count == plain.count and p_packed.counters == p_plain.counters, (seed, t)
            assert len(plain.latest) > 10 and p_plain.counters["decoded"] > 30
        finally:
            for _wire, port, _listener in sides:
                port.close()
