"""bridge.dronecan.raw_command_fast: RawCommand frames, the fast broadcast and the RawCommand decoder,
byte for byte against dronecan (good and damaged transfers)."""

from __future__ import annotations

import random


def test_raw_command_frames_byte_identical_to_dronecan():
    import dronecan
    from dronecan import transport

    from bridge.dronecan.raw_command_fast import raw_command_frames

    rng = random.Random(11)
    cases = [[], [0], [8191], [-8192], [-1, 1], [8191] * 20, [-8192] * 20]
    cases += [[rng.randint(-8192, 8191) for _ in range(rng.randint(1, 20))] for _ in range(300)]
    for k, raw in enumerate(cases):
        node, tid, prio = rng.randint(1, 127), k % 40, rng.choice([0, 20, 30, 31])
        ref = transport.Transfer(
            payload=dronecan.uavcan.equipment.esc.RawCommand(cmd=list(raw)),
            source_node_id=node,
            transfer_id=tid,
            transfer_priority=prio,
            service_not_message=False,
        ).to_frames()
        can_id, frames = raw_command_frames(raw, node, tid, prio)
        assert [bytes(f.bytes) for f in ref] == frames, raw
        assert all(f.message_id == can_id for f in ref)


def test_fast_broadcast_of_esc_status_and_node_status_equals_node_broadcast():
    import os

    import dronecan

    from bridge.can import open_bus
    from bridge.dronecan.raw_command_fast import broadcast

    name = f"virtual:bc-{os.getpid()}-{random.random()}"
    buses = open_bus(name + "a"), open_bus(name + "b")
    rx = [b.driver() for b in buses]
    nodes = [dronecan.node.Node(b.driver(), node_id=61) for b in buses]
    rng = random.Random(4)
    for k in range(80):
        st = dronecan.uavcan.equipment.esc.Status(esc_index=k % 32, error_count=rng.randrange(1 << 32))
        st.voltage, st.current = rng.uniform(0, 30), rng.uniform(-5, 80)
        st.temperature, st.power_rating_pct = rng.uniform(250, 400), 55
        st.rpm = rng.randint(-1 << 17, 1 << 17)
        ns = dronecan.uavcan.protocol.NodeStatus(uptime_sec=k, health=k % 4, mode=0)
        for msg in (st, ns):
            broadcast(nodes[0], msg)
            nodes[1].broadcast(msg)
            got, want = [], []
            while (f := rx[0].receive(0)) is not None:
                got.append((f.id, bytes(f.data), f.extended))
            while (f := rx[1].receive(0)) is not None:
                want.append((f.id, bytes(f.data), f.extended))
            assert got == want and got


def test_raw_command_fast_decoder_agrees_with_dronecan_on_good_and_bad_transfers():
    import dronecan
    from dronecan import transport

    from bridge.dronecan.raw_command_fast import decode_raw_command_frames

    rng = random.Random(9)
    cases = [[rng.randint(-8192, 8191) for _ in range(rng.randint(0, 20))] for _ in range(200)]
    for k, raw in enumerate(cases):
        frames = transport.Transfer(
            payload=dronecan.uavcan.equipment.esc.RawCommand(cmd=raw),
            source_node_id=1 + k % 127,
            transfer_id=k,
            transfer_priority=20,
        ).to_frames()
        variants = [frames]
        if len(frames) > 1:  # flip one payload bit (CRC), swap two frames (toggle), drop the last (end bit)
            bad = [transport.Frame(f.message_id, bytearray(f.bytes)) for f in frames]
            bad[0].bytes[3] ^= 0x10
            variants += [bad, [frames[1], frames[0], *frames[2:]], frames[:-1]]
        else:  # one byte too many for whole int14s after the payload
            variants.append([transport.Frame(frames[0].message_id, bytearray(b"\x01" + frames[0].bytes))])
        for j, fr in enumerate(variants):
            ref = transport.Transfer()
            try:
                ref.from_frames(fr)
                want = [int(v) for v in ref.payload.cmd]
            except Exception:
                want = None
            try:
                tr = decode_raw_command_frames(fr)
                got = tr.payload.cmd
                assert (tr.source_node_id, tr.transfer_id) == (ref.source_node_id, ref.transfer_id)
            except ValueError:
                got = None
            assert got == want, (raw, j)
            assert (want == raw) == (j == 0), (raw, j)  # the good transfer decodes, the damaged ones do not


def test_command_framer_equals_raw_command_then_raw_command_frames():
    """The publisher's one compiled call (CommandFramer.pack) gives the int14 values of esc_wire.raw_command
    and the frames of raw_command_frames (proven against dronecan above) byte for byte, tail bytes (start,
    end, toggle, transfer id) and CAN ids in its arrays: random commands, the clip edges, exact halves of an
    int14 step (half to even), -0.0, every length 0..20, lists and arrays, transfer ids past 31; bad input
    raises raw_command's ValueError."""
    import numpy as np
    import pytest

    from bridge.dronecan.esc_wire import raw_command
    from bridge.dronecan.raw_command_fast import CommandFramer, raw_command_frames

    rng = random.Random(21)
    framer = CommandFramer()
    edges = [
        0.0,
        -0.0,
        1.0,
        -1.0,
        1.5,
        -7.0,
        1e300,
        -1e300,
        0.5 / 8191,
        -0.5 / 8191,
        2.5 / 8191,
        8190.5 / 8191,
    ]
    cases = [[], edges[:20], [1.0] * 20, [-1.0] * 20]
    cases += [[rng.uniform(-1.3, 1.3) for _ in range(rng.randint(0, 20))] for _ in range(1500)]
    cases += [
        [(rng.randint(-8200, 8200) + 0.5) / 8191 for _ in range(rng.randint(1, 20))] for _ in range(300)
    ]
    for k, cmds in enumerate(cases):
        node, tid, prio = rng.randint(1, 127), k % 40, rng.choice([0, 16, 20, 31])
        raw = raw_command(cmds)
        want_id, want = raw_command_frames(raw, node, tid, prio)
        arg = np.array(cmds) if k % 3 == 1 else np.repeat(cmds, 2)[::2] if k % 3 == 2 else cmds  # strided
        nf = framer.pack(arg, tid, node, prio)
        datas = [bytes(framer.data[i, : framer.lens[i]]) for i in range(nf)]
        assert datas == want, cmds
        assert framer.ids[:nf].tolist() == [want_id] * nf
        assert framer.raw[: len(cmds)].tolist() == raw
    for bad in ([0.0, float("nan")], [float("inf")], [0.0] * 21, [[0.0, 1.0]], ["x"], 3.0):
        with pytest.raises((ValueError, TypeError)) as info:
            framer.pack(bad, 0)
        with pytest.raises(info.type) as plain:
            raw_command(bad)
        assert str(info.value) == str(plain.value)


def _raw_command_stream(rng):
    """Frames (can_id, data, extended, canfd) of interleaved RawCommand transfers from three senders, good
    and damaged (a payload bit flipped, a frame dropped, doubled or swapped, the toggle bit set on a single
    frame, an empty frame, a continuation never started, a 40-frame transfer), among other traffic
    (NodeStatus, a GetNodeInfo request, base ids, a CAN FD RawCommand frame)."""
    import dronecan
    from dronecan import transport

    RC = dronecan.uavcan.equipment.esc.RawCommand
    transfers = []
    for _ in range(120):
        raw = [rng.randint(-8192, 8191) for _ in range(rng.randint(0, 20))]
        fr = [
            (f.message_id, bytearray(f.bytes))
            for f in transport.Transfer(
                payload=RC(cmd=raw),
                source_node_id=rng.choice([1, 42, 127]),
                transfer_id=rng.randrange(32),
                transfer_priority=rng.choice([0, 20, 31]),
            ).to_frames()
        ]
        damage = rng.random()
        if damage < 0.08 and fr[0][1]:
            fr[0][1][rng.randrange(len(fr[0][1]))] ^= 1 << rng.randrange(8)
        elif damage < 0.14 and len(fr) > 1:
            del fr[rng.randrange(len(fr))]
        elif damage < 0.18:
            fr.insert(rng.randrange(len(fr) + 1), fr[rng.randrange(len(fr))])
        elif damage < 0.22 and len(fr) > 2:
            fr[0], fr[1] = fr[1], fr[0]
        elif damage < 0.25 and len(fr) == 1:
            fr[0][1][-1] |= 0x20
        elif damage < 0.27:
            fr.insert(rng.randrange(len(fr) + 1), (fr[0][0], bytearray()))
        elif damage < 0.29:
            fr.insert(0, (fr[0][0], bytearray([1, 2, 3, 0x20 | (fr[0][1][-1] & 0x1F)])))
        transfers.append([(i, d, True, False) for i, d in fr])
    long_id = (20 << 24) | (1030 << 8) | 9
    tails = [(0x80 if f == 0 else 0x40 if f == 39 else 0) | 0x20 * (f & 1) | 3 for f in range(40)]
    transfers.append(
        [(long_id, bytearray([f, 0, 0, 0, 0, 0, 0, t]), True, False) for f, t in enumerate(tails)]
    )
    ns = transport.Transfer(
        payload=dronecan.uavcan.protocol.NodeStatus(uptime_sec=5), source_node_id=12, transfer_id=1
    ).to_frames()
    transfers.append([(f.message_id, bytearray(f.bytes), True, False) for f in ns])
    req = transport.Transfer(
        payload=dronecan.uavcan.protocol.GetNodeInfo.Request(),
        source_node_id=100,
        dest_node_id=10,
        transfer_id=2,
        service_not_message=True,
        request_not_response=True,
    ).to_frames()
    transfers.append([(f.message_id, bytearray(f.bytes), True, False) for f in req])
    transfers.append([(0x123, bytearray(b"\x01\xc0"), False, False)])
    transfers.append([((20 << 24) | (1030 << 8) | 5, bytearray(b"\x00" * 11 + b"\xc1"), True, True)])
    stream = []  # the transfers' frames interleaved, each transfer's in its order
    live = [list(t) for t in transfers]
    while live:
        t = rng.choice(live)
        stream.append(t.pop(0))
        if not t:
            live.remove(t)
    return stream


def test_raw_command_intake_decodes_as_the_transfer_decoder_fed_frame_by_frame():
    """RawCommandIntake.read (one compiled call per read over PackedFrames) gives the RawCommands a
    TransferDecoder fed the same frames one by one decodes, in order, with the same counters and the same
    transfers of the other frames (a RawCommand in CAN FD frames, dronecan's to decode, among them):
    interleaved senders, damaged transfers, transfers split across reads, other traffic
    (tests/bridge/dronecan/test_port.py proves that decoder against dronecan)."""
    from bridge.can.driver import PackedFrames, WireFrame
    from bridge.dronecan.port import MSG, SRV, TransferDecoder
    from bridge.dronecan.raw_command_fast import RawCommandIntake

    wanted = {(MSG, 1030), (SRV, 1), (MSG, 341)}
    for seed in range(12):
        rng = random.Random(seed)
        stream = _raw_command_stream(rng)
        plain = TransferDecoder(wanted=set(wanted), dest_ids={10})
        want_cmds, want_other = [], []
        for can_id, data, ext, fd in stream:
            tr = plain.feed(WireFrame(can_id, bytearray(data), ext, 0.0, 0.0, fd))
            if tr is not None:
                if not tr.service_not_message and tr.data_type_id == 1030 and not getattr(tr, "canfd", False):
                    want_cmds.append(list(tr.payload.cmd))
                else:
                    want_other.append((tr.data_type_id, tr.source_node_id, tr.transfer_id))
        fast = TransferDecoder(wanted=set(wanted), dest_ids={10})
        intake, pk = RawCommandIntake(), PackedFrames(4)
        got_cmds, got_other = [], []
        i = 0
        while i < len(stream):  # reads of 0..70 frames: transfers split across reads, the arrays grown
            chunk = stream[i : i + rng.choice([0, 1, 2, 3, 5, 8, 70])]
            i += len(chunk)
            pk.fill([WireFrame(c, bytearray(d), e, 0.0, 0.0, f) for c, d, e, f in chunk])
            cmds, others = intake.read(pk, fast)
            got_cmds += cmds
            got_other += [(tr.data_type_id, tr.source_node_id, tr.transfer_id) for tr in others]
        assert got_cmds == want_cmds, seed
        assert got_other == want_other, seed
        assert fast.counters == plain.counters, seed
        assert plain.counters["bad_frames"] > 0 and len(want_cmds) > 60 and want_other
