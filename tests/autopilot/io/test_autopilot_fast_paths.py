"""The autopilot's lockstep fast paths give what the slow ones gave: the light HIL decoder
(bridge.mavlink.fast_codec split_lite, MavCodec.decode_lite) against split_fast and pymavlink, the memoised
float16
table of the esc.Status decoder, and DroneCanPort.poll(wire="none" / "once")."""

from __future__ import annotations

import random

import pytest
from dronecan import transport as dronecan_transport
from dronecan.driver.common import CANFrame
from pymavlink.dialects.v20 import common as mavlink2

from bridge.can import VirtualBus
from bridge.dronecan.esc_status_fast import _F16_FLOATS, _f16_float, float_from_f16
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
from bridge.mavlink.codec import MavCodec
from bridge.mavlink.fast_codec import FAST_TYPES, LiteMessage, split_fast, split_lite
from tests.bridge.mavlink.test_mavlink_fast import _fields, _random_args, _stream

TRUTH = frozenset({mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION})


def _view(m) -> tuple:
    return (m.get_type(), _fields(m), m.get_seq(), m.get_srcSystem(), m.get_srcComponent())


@pytest.mark.parametrize("cls", FAST_TYPES, ids=lambda c: c.msgname)
def test_split_lite_gives_split_fast_fields(cls):
    rng = random.Random(cls.id + 1)
    for trial in range(200):
        mav = mavlink2.MAVLink(None, rng.randint(0, 255), rng.randint(0, 255))
        mav.seq = rng.randint(0, 255)
        args = _random_args(cls, rng, (0.0, 0.5, 0.9, 1.0)[trial % 4])
        buf = bytes(cls(*args).pack(mav))
        (want,), used = split_fast(buf)
        got, skipped, used_lite = split_lite(buf)
        assert used_lite == used == len(buf) and skipped == {}
        (m,) = got
        assert isinstance(m, LiteMessage) and m.get_msgId() == cls.id
        assert _view(m) == _view(want), trial
        assert m.to_dict() == want.to_dict()


def test_split_lite_stops_where_split_fast_stops_and_skips_only_valid_frames():
    mav = mavlink2.MAVLink(None, 1, 1)
    a = bytes(mavlink2.MAVLink_named_value_int_message(5, b"LEAK", 1).pack(mav))
    q = bytes(mavlink2.MAVLink_hil_state_quaternion_message(1, [1, 0, 0, 0], *([0] * 14)).pack(mav))
    other = bytes(mavlink2.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav))
    bad_q = bytearray(q)
    bad_q[-1] ^= 0xFF
    for tail in (other, bytes(bad_q), b"\x00junk", q[:-3]):
        data = a + q + a + tail
        msgs, skipped, used = split_lite(data, TRUTH)
        assert [m.get_type() for m in msgs] == ["NAMED_VALUE_INT"] * 2
        assert skipped == {mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: 1}
        assert used == split_fast(data)[1] == 2 * len(a) + len(q)


@pytest.mark.parametrize("chunk", [1, 7, 64, 100_000])
def test_decode_lite_stream_equals_decode_any_chunking(chunk):
    data, _ = _stream(random.Random(chunk + 5))
    ref, lite = MavCodec(), MavCodec()
    want, got, n_skipped = [], [], 0
    for i in range(0, len(data), chunk):
        want.extend(ref.decode(data[i : i + chunk]))
        msgs, skipped = lite.decode_lite(data[i : i + chunk], TRUTH)
        got.extend(msgs)
        n_skipped += sum(skipped.values())
    # the same messages in the same order, truth frames left out where the light path took them whole (a
    # truth frame split across chunks comes through pymavlink, decoded); the same counters
    not_truth = [_view(m) for m in want if m.get_type() != "HIL_STATE_QUATERNION"]
    assert [_view(m) for m in got if m.get_type() != "HIL_STATE_QUATERNION"] == not_truth
    n_truth = sum(m.get_type() == "HIL_STATE_QUATERNION" for m in want)
    assert n_truth > 0 and n_skipped + sum(m.get_type() == "HIL_STATE_QUATERNION" for m in got) == n_truth
    assert (chunk == 100_000) <= (n_skipped >= 1)  # the stream's first truth frame comes before any junk
    assert lite.counters == ref.counters


def test_f16_table_is_float_from_f16_for_every_pattern():
    import math

    for h in range(0x10000):
        a, b = _f16_float(h), float_from_f16(h)
        assert a == b or (math.isnan(a) and math.isnan(b)), h
        assert _F16_FLOATS[h] is not None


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
            assert [bytes(f.bytes) for f in tr._frames] == ref  # the very frames dronecan completed
            completed += 1
        elif tr is not None:
            assert tr.payload.uptime_sec == _node_status_of(ref).uptime_sec
    assert sorted(dec._tm.active_transfers) == half_done and half_done  # the same transfers left half done
    assert completed > 500 and dec.counters["frames"] == len(stream) and dec.counters["bad_frames"] > 0


def _node_status_of(frames: list[bytes]):
    tr = dronecan_transport.Transfer()
    tr.from_frames([dronecan_transport.Frame(NODE_STATUS.default_dtid << 8 | 20, b) for b in frames])
    return tr.payload
