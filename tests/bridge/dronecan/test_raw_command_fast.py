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
