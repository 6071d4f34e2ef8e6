"""json_physics's compiled frame path against the general one: the same datagrams in, the same bytes out.

Two servers (the general path of general_path.py, GeneralJsonServer over GeneralPhysics, and FastJsonServer
over PlantPhysics) on their own plants get one sequence of datagrams over loopback: random pwm on 16 and 32
channels, no-pulse frames, a resend, frames lost on the way, every kind of bad packet, a SITL restart, a
frame-rate change and a diverged state. Every reply must be byte-identical and every counter, the plant time,
the lost frames, no_pulse and the truth log equal. With ESC banks (each on its own in-process CAN bus, fed the
same RawCommands) the frames each bank puts on its bus must be the same bytes in the same order too.
"""

from __future__ import annotations

import json
import socket
import struct

import numpy as np
import pytest

from bridge.can import open_bus
from bridge.dronecan.port import EscStatusListener, RawCommandPublisher
from tests.vehicle_sim.json_physics.general_path import GeneralPhysics, general_server
from vehicle_sim.faces.ardupilot_json import PwmMapping, encode_servo, encode_state
from vehicle_sim.faces.esc_nodes import EscBank
from vehicle_sim.json_physics.frame import REPLY, REPLY_BYTES, FastJsonServer, make_server
from vehicle_sim.json_physics.server import PlantPhysics
from vehicles.model import load_vehicle


class _Log:
    """A TruthLog stand-in that keeps the rows (the file format is TruthLog's own test)."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []

    def append(self, t, eta, nu, f) -> None:
        self.rows.append(np.concatenate([[t], eta, nu, f]))


def _pair(start_depth: float = 0.5, truth: bool = True):
    veh = load_vehicle("bluerov2-heavy")
    out = []
    for general in (True, False):
        mp = PwmMapping.from_vehicle(veh)
        ph = (GeneralPhysics if general else PlantPhysics)(veh, mp, start_ned=(0.0, 0.0, start_depth))
        if truth:
            ph.truth, ph.truth_every_s = _Log(), 0.01
        srv = general_server(ph) if general else FastJsonServer(ph, "127.0.0.1", 0)
        out.append((ph, srv))
    return out


def _sequence(rng: np.random.Generator) -> list[tuple[bytes, str]]:
    """(datagram, what) in order; what names the case for the failure message."""
    seq: list[tuple[bytes, str]] = []
    count = 0

    def frame(rate=1200, n=16, pwm=None, step=1, what="frame"):
        nonlocal count
        count += step
        p = pwm if pwm is not None else [int(v) for v in rng.integers(1100, 1901, n)]
        seq.append((encode_servo(rate, count, p), what))

    for _ in range(150):
        frame()
    frame(pwm=[0] * 16, what="no pulse")
    frame(pwm=[1500, 0, 1700, 1500, 0, 1500, 1500, 1100] + [0] * 8, what="some no pulse")
    seq.append((seq[-1][0], "resend"))
    frame(step=4, what="three lost")
    seq += [
        (b"\x1a\x48", "short"),
        (struct.pack("<HHI", 1234, 1200, count + 1) + bytes(32), "magic"),
        (encode_servo(1200, count + 1, [1500] * 16)[:-2], "length"),
        (encode_servo(0, count + 1, [1500] * 16), "frame_rate"),
        (encode_servo(1200, count + 1, [1500] * 3 + [65535] + [1500] * 12), "pwm"),
        (encode_servo(1200, count + 1, [1500] * 7 + [400] + [1500] * 8), "pwm low"),
    ]
    for _ in range(40):
        frame(n=32, what="32 channels")
    for _ in range(40):
        frame(rate=1199, what="1199 Hz")
    for _ in range(30):
        frame(rate=400, what="400 Hz")
    count = 0  # SITL restarted: counts from 1 again
    for _ in range(60):
        frame(rate=400, what="after restart")
    for _ in range(30):
        frame(what="1200 Hz again")
    return seq


def _exchange(srv, cli, data: bytes, serve: bool) -> bytes | None:
    """One datagram through poll() (select, then non-blocking reads) or serve(1) (one blocking read: the
    json_physics loop's form, FastJsonServer's inline lockstep case)."""
    cli.sendto(data, srv.address)
    if serve:
        srv.serve(1)
    else:
        srv.poll(1.0)
    try:
        return cli.recv(65536)
    except TimeoutError:
        return None


@pytest.mark.parametrize(
    "serve, truth", [(False, True), (True, False), (True, True)], ids=["poll", "serve", "serve-truth-log"]
)
def test_fast_path_answers_byte_for_byte_like_the_general_path(serve, truth):
    """Without a truth log serve() answers new frames in its inline loop, with one through _handle_code:
    both must be the general path's bytes, counters and plant time."""
    (ph_a, a), (ph_b, b) = _pair(truth=truth)
    seq = _sequence(np.random.default_rng(7))
    clis = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    for c in clis:
        c.bind(("127.0.0.1", 0))
        c.settimeout(0.05)
    try:
        stepped = 0
        for k, (data, what) in enumerate(seq):
            if k == 120:  # a diverged state: both reset and answer the start state
                for ph in (ph_a, ph_b):
                    ph.plant._y[7] = np.nan
            ra, rb = (_exchange(s, c, data, serve) for s, c in zip((a, b), clis, strict=True))
            assert ra == rb, f"datagram {k} ({what}): {ra!r} != {rb!r}"
            stepped += ra is not None and what not in ("resend",)
        assert stepped > 300
        assert a.counters == b.counters
        assert a.counters["physics_errors"] == 1 and a.counters["restarts"] == 1
        assert a.counters["repeats"] == 1 and a.lost_frames == b.lost_frames == 3
        assert a.bad_packets == b.bad_packets == 6
        assert ph_a.mapping.no_pulse == ph_b.mapping.no_pulse == 2
        assert (ph_a.t, ph_a.t_frame, ph_a.resets) == (ph_b.t, ph_b.t_frame, ph_b.resets)
        assert a.frame_rate == b.frame_rate == 1200
        assert a.last_count == b.last_count and b.peer == clis[1].getsockname()
        if truth:
            assert len(ph_a.truth.rows) == len(ph_b.truth.rows) > 10
            np.testing.assert_array_equal(np.array(ph_a.truth.rows), np.array(ph_b.truth.rows))
    finally:
        for s in (a, b):
            s.close()
        for c in clis:
            c.close()


def test_serve_answers_a_burst_with_a_bad_packet_and_a_resend_inside_it():
    """serve(n) over datagrams already queued: the inline loop hands the bad packet and the resend to
    _handle_code and goes on with the next frame, each answered once, in order, as the general path does."""
    (_, a), (_, b) = _pair(truth=False)
    burst = [encode_servo(400, k, [1500] * 4 + [1600] * 4 + [1500] * 8) for k in range(1, 6)]
    burst.insert(2, encode_servo(0, 9, [1500] * 16))  # frame_rate 0: counted, not answered
    burst.insert(4, burst[3])  # a resend of frame 3: the same reply again
    replies = []
    for srv in (a, b):
        cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        cli.bind(("127.0.0.1", 0))
        cli.settimeout(1.0)
        for d in burst:
            cli.sendto(d, srv.address)
        assert srv.serve(len(burst)) == 5
        replies.append([cli.recv(65536) for _ in range(6)])
        cli.close()
    assert replies[0] == replies[1] and replies[1][3] == replies[1][2]
    assert a.counters == b.counters and b.counters["frames"] == 5 and b.counters["replies"] == 6
    assert b.counters["bad_frame_rate"] == 1 and b.counters["repeats"] == 1
    assert b.serve(3) == 0  # nothing queued: back after SO_RCVTIMEO with nothing stepped
    for s in (a, b):
        s.close()


def test_reply_template_is_encode_states_json():
    """REPLY % floats == encode_state for awkward floats (repr's exponent forms, -0.0, tiny, huge)."""
    (ph, _), (_, srv) = _pair()
    rng = np.random.default_rng(3)
    for vals in (
        rng.normal(size=20) * 10.0 ** rng.integers(-12, 12, 20),
        np.array([-0.0, 1e-7, 5e-324, 1e22, 123456789.125, -1.5e-300] + [0.1] * 14),
    ):
        s = ph.state()
        st = type(s)(
            timestamp=vals[0], gyro=vals[1:4], accel_body=vals[4:7], position=vals[7:10],
            velocity=vals[10:13], quaternion=vals[13:17],
        )  # fmt: skip
        ref = encode_state(st)
        obj = json.loads(ref)
        rv = vals.copy()
        rv[17:20] = obj["attitude"]  # encode_state derives the attitude from the quaternion
        assert REPLY_BYTES % tuple(rv.tolist()) == ref == (REPLY % tuple(rv.tolist())).encode()
        assert REPLY.count("%r") == 20 and REPLY_BYTES == REPLY.encode()
    srv.close()


def _can_side(veh, spec: str, general: bool, truth: bool):
    """One side of the CAN comparison: an ESC bank for ArduSub motors 5-8 on its own in-process bus, a
    publisher playing ArduSub's RawCommands and a sniffer that records every frame on that bus."""
    mp = PwmMapping.from_vehicle(veh)
    by_motor = {m.motor: m.thruster for m in mp.motors}
    can_thr = [by_motor[m] for m in (5, 6, 7, 8)]
    ths = veh.thrusters
    # a bank timeout (0.05 s) and a mux freshness (0.03 s) short enough to lapse inside the sequence
    esc = EscBank(spec, [(ths[i].esc_index, ths[i].node_id, ths[i].name) for i in can_thr], timeout_s=0.05)
    cls = GeneralPhysics if general else PlantPhysics
    ph = cls(veh, mp, start_ned=(0.0, 0.0, 0.5), esc=esc, can_thrusters=can_thr, can_timeout_s=0.03)
    if truth:
        ph.truth, ph.truth_every_s = _Log(), 0.01
    srv = general_server(ph) if general else make_server(ph, "127.0.0.1", 0)
    sniff = open_bus(spec)
    return ph, srv, esc, RawCommandPublisher(spec, node_id=10, name="test.ardusub"), sniff, sniff.driver()


def _close_can_sides(sides, clis) -> None:
    """Close what _can_side opened for each side, and the clients' sockets."""
    for _, srv, esc, pub, sniff, _ in sides:
        srv.close()
        esc.close()
        pub.close()
        sniff.close()
    for c in clis:
        c.close()


@pytest.mark.parametrize("serve, truth", [(False, True), (True, True)], ids=["poll", "serve"])
def test_fast_path_with_esc_nodes_matches_the_general_path_on_the_wire_and_the_bus(serve, truth):
    """The CAN case: ArduSub's RawCommands (all eight, a short array without the last two ESCs, gaps that
    let the mux and the bank time out) arrive before some frames; both paths must answer the same JSON
    bytes, put the same esc.Status / NodeStatus frames on their buses in the same order, count the same
    can_frames and keep the same truth log, through restart and divergence."""
    veh = load_vehicle("bluerov2-heavy")
    uid = f"{serve}-{truth}-{id(veh)}"
    sides = [_can_side(veh, f"virtual:jsoncan-{uid}-{g}", g, truth) for g in (True, False)]
    seq = _sequence(np.random.default_rng(11))
    assert seq[270][1] == "after restart" and seq[269][1] == "400 Hz"
    rng = np.random.default_rng(5)
    clis = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    for c in clis:
        c.bind(("127.0.0.1", 0))
        c.settimeout(0.05)
    try:
        bus_frames = 0
        for k, (data, what) in enumerate(seq):
            if k == 120:
                for s in sides:
                    s[0].plant._y[7] = np.nan
            cmd = None
            # gaps at 60-99, 200-259 (sim time > 0.03 s) and right after the restart (at 270: CAN is stale
            # then, whatever came before)
            if k < 60 or 100 <= k < 200 or 260 <= k < 270 or k >= 290:
                n = 6 if 140 <= k < 180 else 8  # a short RawCommand: ESCs 6 and 7 get none (bank timeout)
                cmd = [float(v) for v in rng.uniform(-1.0, 1.0, n)]
            replies, frames = [], []
            for (_, srv, _, pub, _, sd), cli in zip(sides, clis, strict=True):
                if cmd is not None:
                    pub.publish(cmd)
                replies.append(_exchange(srv, cli, data, serve))
                frames.append([(f.id, bytes(f.data)) for f in sd.receive_all()])
            assert replies[0] == replies[1], f"datagram {k} ({what}): {replies[0]!r} != {replies[1]!r}"
            assert frames[0] == frames[1], f"datagram {k} ({what}): the buses differ"
            bus_frames += len(frames[0])
        (pa, a, ea, *_), (pb, b, eb, *_) = sides
        assert a.counters == b.counters and a.counters["physics_errors"] == 1 and a.counters["restarts"] == 1
        assert pa.can_frames == pb.can_frames and 0 < pb.can_frames < b.counters["frames"]
        assert ea.counters == eb.counters and eb.counters["timeouts"] > 0 and eb.counters["status_sent"] > 20
        assert np.array_equal(ea.commands(), eb.commands())
        assert (pa.t, pa.t_frame, pa.resets) == (pb.t, pb.t_frame, pb.resets)
        assert bus_frames > 300  # RawCommands and the nodes' Status / NodeStatus
        if truth:
            assert len(pa.truth.rows) == len(pb.truth.rows) > 10
            np.testing.assert_array_equal(np.array(pa.truth.rows), np.array(pb.truth.rows))
    finally:
        _close_can_sides(sides, clis)


def test_the_nodes_report_the_plants_thrusters_in_their_status():
    """ArduSub drives the verticals over CAN (pwm neutral) and the esc.Status our nodes put
    on the bus carry the plant's figures: rpm of the hosted thrusters follows their command's sign (the two
    pairs turn opposite ways), the voltage sags below the 16 V nominal under load, current flows. The
    nodes of motors 1-4 (pwm only) are not on the bus."""
    veh = load_vehicle("bluerov2-heavy")
    spec = f"virtual:jsontel-{id(veh)}"
    ph, srv, esc, pub, sniff, _ = _can_side(veh, spec, False, False)
    listener = EscStatusListener(spec, node_id=11)
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.bind(("127.0.0.1", 0))
    cli.settimeout(1.0)
    try:
        for k in range(1, 1201):  # 1 s at 1200 Hz
            pub.publish([0.0] * 4 + [0.5, -0.5, 0.5, -0.5])
            assert _exchange(srv, cli, encode_servo(1200, k, [1500] * 16), serve=True) is not None
            listener.port.poll(k / 1200.0)
        got = [listener.get(i) for i in range(8)]
        assert all(g is None for g in got[:4]), got  # motors 1-4 are not on CAN
        assert [g.rpm > 0 for g in got[4:]] == [True, False, True, False], got
        assert all(0 < g.voltage < 16.0 and g.current > 0.5 for g in got[4:]), got
        assert ph.can_frames == 1200 and listener.count >= 4 * 19  # 20 Hz each, the first at its phase
    finally:
        for x in (srv, esc, pub, sniff, cli, listener):
            x.close()


def test_bursts_served_in_one_call_put_the_same_status_on_the_bus_as_the_general_path():
    """serve(n) over bursts of queued datagrams: the fast path hands the bank a stepped frame's telemetry
    only before a poll that sends a Status (EscBank.publishes) and at sync(), the general path after every
    step; every esc.Status must still carry the same figures (the frames on both buses equal, burst by
    burst), through the restart and the divergence inside the sequence."""
    veh = load_vehicle("bluerov2-heavy")
    uid = f"burst-{id(veh)}"
    sides = [_can_side(veh, f"virtual:jsoncan-{uid}-{g}", g, False) for g in (True, False)]
    seq = _sequence(np.random.default_rng(11))
    rng = np.random.default_rng(5)
    clis = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    for c in clis:
        c.bind(("127.0.0.1", 0))
        c.settimeout(0.05)
    burst = 20  # ~one Status per 15 frames at 1200 Hz (4 ESCs at 20 Hz): several per burst
    try:
        status = 0
        for k0 in range(0, len(seq), burst):
            if k0 == 120:
                for s in sides:
                    s[0].plant._y[7] = np.nan
            cmd = [float(v) for v in rng.uniform(-1.0, 1.0, 8)]
            replies, frames = [], []
            for (_, srv, _, pub, _, sd), cli in zip(sides, clis, strict=True):
                pub.publish(cmd)
                for data, _what in seq[k0 : k0 + burst]:
                    cli.sendto(data, srv.address)
                srv.serve(len(seq[k0 : k0 + burst]))
                got = []
                while True:
                    try:
                        got.append(cli.recv(65536))
                    except TimeoutError:
                        break
                replies.append(got)
                frames.append([(f.id, bytes(f.data)) for f in sd.receive_all()])
            assert replies[0] == replies[1], f"burst at {k0}: the replies differ"
            assert frames[0] == frames[1], f"burst at {k0}: the buses differ"
            status += sum(1 for cid, _ in frames[1] if (cid >> 8) & 0xFFFF == 1034)
        (_, a, ea, *_), (_, b, eb, *_) = sides
        assert a.counters == b.counters and a.counters["physics_errors"] == 1 and a.counters["restarts"] == 1
        assert ea.counters == eb.counters and status == 3 * eb.counters["status_sent"]  # 3 frames each
        assert eb.counters["status_sent"] > 30  # ~0.5 sim s of 4 ESCs at 20 Hz: the Status compared
    finally:
        _close_can_sides(sides, clis)
