"""vehicle_sim.faces.esc_nodes.EscBank and bridge.dronecan.port on the in-process bus (sim time,
deterministic): tick vs poll, the commands view, status frames against dronecan's Node.broadcast."""

from __future__ import annotations

import os
import random

import dronecan
import numpy as np
import pytest
from dronecan import transport

from bridge.can import open_bus
from bridge.dronecan.esc_wire import command_from_raw, raw_command
from bridge.dronecan.port import (
    EscStatusListener,
    NodeMonitor,
    RawCommandPublisher,
)
from tests.vehicle_sim._esc_rigs import ESCS as RIG_ESCS
from tests.vehicle_sim._esc_rigs import bus_name, esc_rig
from vehicle_sim.faces.esc_nodes import EscBank

NS = dronecan.uavcan.protocol.NodeStatus()
ESCS = [(0, 10, "org.hilstack.esc0"), (1, 11, "org.hilstack.esc1"), (3, 13, "org.hilstack.esc3")]


@pytest.fixture
def rig():
    name = f"esc-{os.getpid()}-{random.randrange(1 << 30)}"
    sim_bus, ap_bus = open_bus(f"virtual:{name}"), open_bus(f"virtual:{name}")
    bank = EscBank(sim_bus, ESCS, timeout_s=0.5, status_rate_hz=20.0)
    pub = RawCommandPublisher(ap_bus, node_id=100)
    yield bank, pub, ap_bus
    bank.close()
    pub.close()
    sim_bus.close()
    ap_bus.close()


def test_raw_command_scaling():
    assert raw_command([0.0, 1.0, -1.0, 0.5, 2.0, -3.0]) == [0, 8191, -8191, 4096, 8191, -8191]
    assert command_from_raw(-8192) == -1.0 and command_from_raw(8191) == 1.0
    with pytest.raises(ValueError):
        raw_command([0.0, float("nan")])
    with pytest.raises(ValueError):
        raw_command([0.0] * 21)


def test_commands_follow_raw_command_by_esc_index(rig):
    bank, pub, _ = rig
    bank.poll(0.0)
    assert np.all(bank.commands() == 0.0)
    pub.publish([0.5, -0.25, 0.9, 1.0])
    bank.poll(0.01)
    np.testing.assert_allclose(bank.commands(), [4096 / 8191, -2048 / 8191, 1.0])
    assert bank.raw_command_count == 1 and bank.counters["raw_commands"] == 1
    assert bank.counters["absent_esc"] == 1  # index 2 has no ESC here


def test_silence_zeroes_command_after_timeout(rig):
    bank, pub, _ = rig
    bank.poll(0.0)
    pub.publish([0.8, 0.8, 0.8, 0.8])
    bank.poll(0.1)
    for t in (0.3, 0.55, 0.6):  # 0.5 s after the command arrived at t = 0.1
        bank.poll(t)
        assert np.all(bank.commands() > 0.7), t
    bank.poll(0.61)
    assert np.all(bank.commands() == 0.0)
    assert bank.counters["timeouts"] == 3
    pub.publish([0.2, 0.2, 0.2, 0.2])  # commands resume after a timeout
    bank.poll(0.7)
    assert np.all(bank.commands() > 0.1)


def test_short_array_times_out_only_uncovered_esc(rig):
    bank, pub, _ = rig
    bank.poll(0.0)
    pub.publish([0.5, 0.5, 0.5, 0.5])
    bank.poll(0.0)
    for k in range(1, 40):  # 2-long arrays keep ESC 0 and 1 alive; ESC 3 is not covered
        pub.publish([0.4, 0.4])
        bank.poll(0.02 * k)
    c = bank.commands()
    assert c[0] > 0.3 and c[1] > 0.3 and c[2] == 0.0
    assert bank.counters["absent_esc"] >= 39


def test_status_rate_and_telemetry(rig):
    bank, _pub, ap_bus = rig
    listener = EscStatusListener(ap_bus)
    for k, rpm in enumerate((1000, -2000, 3000)):
        bank.set_telemetry(k, rpm=rpm, voltage=15.5, current=2.0 + k, temperature_k=310.0, power_pct=40)
    for k in range(101):  # 1 s of sim time at 100 Hz
        bank.poll(0.01 * k)
        listener.poll(0.01 * k)
    assert set(listener.latest) == {0, 1, 3}
    s3 = listener.get(3)
    assert s3.rpm == 3000 and s3.node_id == 13 and s3.power_rating_pct == 40
    assert (
        abs(s3.voltage - 15.5) < 0.02 and abs(s3.temperature_k - 310.0) < 0.5 and abs(s3.current - 4.0) < 0.01
    )
    assert listener.get(1).rpm == -2000
    assert 3 * 20 <= listener.count <= 3 * 22  # 20 Hz per ESC over 1 s (incl. both ends)
    listener.close()


def test_node_monitor_and_get_node_info(rig):
    bank, pub, _ap_bus = rig
    mon = NodeMonitor(pub.port)  # shares the autopilot node (id 100), which asks GetNodeInfo
    for k in range(60):
        t = 0.05 * k
        bank.poll(t)
        pub.poll(t)  # polling the shared port also sends the monitor's GetNodeInfo requests
    assert {10, 11, 13} <= set(mon.nodes)
    e = mon.nodes[13]
    assert e.mode == NS.MODE_OPERATIONAL and e.health == NS.HEALTH_OK and e.uptime_s >= 2
    assert mon.names()[10] == "org.hilstack.esc0" and mon.nodes[13].name == "org.hilstack.esc3"
    assert len(e.unique_id) == 16 and e.unique_id != mon.nodes[10].unique_id
    assert bank.counters["info_requests"] >= 3
    # an ESC error shows as WARNING health
    bank.set_telemetry(0, 0, 16, 0, 300, 0, error=True)
    for k in range(60, 90):
        bank.poll(0.05 * k)
        mon.poll(0.05 * k)
    assert mon.nodes[10].health == NS.HEALTH_WARNING


def test_bad_input_is_counted_not_fatal(rig):
    bank, pub, ap_bus = rig
    d = ap_bus.driver()
    bank.poll(0.0)
    pub.publish([0.3, 0.3, 0.3, 0.3])
    bank.poll(0.01)
    before = bank.commands().copy()
    d.send(0x123, b"\x01\x02", extended=False)  # base-format id: not DroneCAN
    d.send((20 << 24) | (0x7ABC << 8) | 42, b"\xc0", extended=True)  # message type id unknown to dronecan
    raw_id = (20 << 24) | (1030 << 8) | 42
    d.send(raw_id, b"", extended=True)  # empty frame
    d.send(raw_id, b"\x01\x02\x03\x04\x05\x06\x07\x80", extended=True)  # start, no end, then junk
    d.send(raw_id, b"\x01\x02\x03\x04\x05\x06\x07\x41", extended=True)  # end with a bad CRC / toggle
    # a multi-frame RawCommand with a broken transfer CRC
    frames = transport.Transfer(
        payload=dronecan.uavcan.equipment.esc.RawCommand(cmd=[9] * 8),
        source_node_id=43,
        transfer_id=3,
        transfer_priority=20,
    ).to_frames()
    frames[0].bytes[0] ^= 0xFF
    for f in frames:
        d.send(f.message_id, f.bytes, extended=True)
    d.send(
        ((20 << 24) | (1 << 16) | (1 << 15) | (99 << 8) | 0x80 | 42), b"\xc0", extended=True
    )  # GetNodeInfo
    bank.poll(0.02)  # to node 99
    c = bank.counters
    assert c["unknown_id"] == 2 and c["bad_frames"] == 3 and c["ignored"] == 1
    np.testing.assert_array_equal(bank.commands(), before)
    assert bank.raw_command_count == 1
    pub.publish([-0.5, -0.5, -0.5, -0.5])  # still works afterwards
    bank.poll(0.03)
    assert np.all(bank.commands() < -0.4)


def test_wait_raw_commands(rig):
    bank, pub, _ = rig
    bank.poll(0.0)
    assert not bank.wait_raw_commands(1, timeout_s=0.02)
    pub.publish([0.1])
    assert bank.wait_raw_commands(1, timeout_s=1.0)
    assert bank.raw_command_count == 1


def test_set_telemetry_and_ctor_validation(rig):
    bank, _, _ = rig
    with pytest.raises(IndexError):
        bank.set_telemetry(3, 0, 0, 0, 300, 0)
    with pytest.raises(ValueError):
        bank.set_telemetry(0, float("nan"), 0, 0, 300, 0)
    name = f"v-{random.randrange(1 << 30)}"
    for escs, kw in [
        ([], {}),
        ([(0, 0, "a")], {}),
        ([(0, 5, "a"), (0, 6, "b")], {}),
        ([(25, 5, "a")], {}),
        ([(0, 5, "a")], {"status_rate_hz": 5.0}),
        ([(0, 5, "a")], {"timeout_s": 0.0}),
    ]:
        with pytest.raises(ValueError):
            EscBank(f"virtual:{name}", escs, **kw)


def test_clock_restart_keeps_publishing(rig):
    bank, _, ap_bus = rig
    listener = EscStatusListener(ap_bus)
    for k in range(20):
        bank.poll(100.0 + 0.05 * k)
    listener.poll(0.0)
    n = listener.count
    for k in range(20):  # sim restarted at t = 0
        bank.poll(0.05 * k)
    listener.poll(1.0)
    assert listener.count >= n + 3 * 15
    listener.close()


def test_esc_bank_status_frames_equal_dronecan_node_broadcast():
    """What the bank puts on the bus for esc.Status and NodeStatus is what dronecan's Node.broadcast of the
    same messages puts there (ids, transfer-id sequence, bytes), faults and clamped values included."""
    import os

    import dronecan

    from bridge.can import open_bus
    from bridge.dronecan.port import fill_node_status
    from vehicle_sim.faces.esc_nodes import EscBank

    name = f"virtual:escfast-{os.getpid()}-{random.random()}"
    bus_bank, bus_ref = open_bus(name + "a"), open_bus(name + "b")
    rx_bank, rx_ref = bus_bank.driver(), bus_ref.driver()
    bank = EscBank(bus_bank, [(0, 21, "e0"), (3, 22, "e3")], status_rate_hz=50.0, stagger=False)
    ref_nodes = [dronecan.node.Node(bus_ref.driver(), node_id=n) for n in (21, 22)]
    rng = np.random.default_rng(6)
    t0 = 0.0
    for k in range(120):  # past the transfer id wrap; NodeStatus once per s
        now = t0 + 0.02 * k
        if k == 60:
            bank.set_fault(1, "error")
        for i in range(2):
            bank.set_telemetry(i, *rng.uniform([-2e5, 0, -10, 250, -5], [2e5, 30, 90, 400, 140]))
        states = [bank.esc_state(i) for i in range(2)]
        due = [(s["next_status"] is None or now >= s["next_status"]) for s in states]
        ns_due = [(s["next_node_status"] is None or now >= s["next_node_status"]) for s in states]
        bank.poll(now)
        for i, (e, node) in enumerate(zip(bank._escs, ref_nodes)):
            if not due[i]:
                continue
            s = bank.esc_state(i)  # the error count as sent (an "error" ESC's rises with each Status)
            st = dronecan.uavcan.equipment.esc.Status(esc_index=e.index, error_count=s["error_count"])
            st.voltage, st.current, st.temperature = s["voltage"], s["current"], s["temperature_k"]
            st.rpm, st.power_rating_pct = s["rpm"], s["power_pct"]
            node.broadcast(st)
            if ns_due[i]:
                health = bank._health(i)
                node.broadcast(fill_node_status(dronecan.uavcan.protocol.NodeStatus(), now - t0, health, 0))
        got, want = [], []
        while (f := rx_bank.receive(0)) is not None:
            got.append((f.id, bytes(f.data), f.extended))
        while (f := rx_ref.receive(0)) is not None:
            want.append((f.id, bytes(f.data), f.extended))
        assert got == want and (got or not any(due)), k
    assert bank.counters["status_sent"] > 200 and bank.counters["node_status_sent"] >= 4
    bank.close()


def test_tick_between_waited_steps_sends_and_times_out_like_poll():
    """Bank A polls every tick; bank B only ticks between the waited ticks (every 5th, when the commands
    come). Both put the same frames on their bus at the same ticks and time their commands out together."""
    rigs = [esc_rig(tag) for tag in ("a", "b")]
    rng = np.random.default_rng(3)
    for k in range(600):  # 2.4 s at 4 ms: commands for 1 s, then none (timeout after 0.5 s)
        now = k * 0.004
        cmds = rng.uniform(-1, 1, 4).tolist()
        seen = []
        for which, r in enumerate(rigs):
            bank, pub, listener = r.bank, r.pub, r.listener
            if k % 5 == 0 and k < 250:
                pub.publish(cmds)
            for i in range(len(RIG_ESCS)):
                bank.set_telemetry(i, 1000.0 * cmds[i], 16.0, 3.0 + i, 300.0, 40.0)
            if which == 0 or k % 5 == 0:
                bank.poll(now)
            else:
                bank.tick(now)
            frames = []
            while (f := listener.receive(0)) is not None:
                if f.id & 0x7F != 100:  # not the publisher's own RawCommand
                    frames.append((f.id, bytes(f.data)))
            seen.append((frames, bank.commands().tolist(), bank.counters["timeouts"]))
        assert seen[0] == seen[1], k
    assert rigs[0].bank.counters["timeouts"] == len(RIG_ESCS) and rigs[0].bank.counters["status_sent"] > 100
    for r in rigs:
        r.close()


def test_commands_view_is_read_only_and_follows_every_change():
    name = bus_name("view")
    sim_bus, ap_bus = open_bus(name), open_bus(name)
    bank = EscBank(sim_bus, RIG_ESCS, timeout_s=0.5, status_rate_hz=20.0)
    pub = RawCommandPublisher(ap_bus, node_id=100)
    v0 = bank.commands_view()
    assert v0.tolist() == [0.0, 0.0, 0.0] and not v0.flags.writeable
    assert bank.commands_view() is v0  # nothing changed: the same array
    pub.publish([0.5, -0.25, 0.0, 1.0])
    bank.poll(0.0)
    np.testing.assert_array_equal(bank.commands_view(), bank.commands())
    assert bank.commands_view()[2] == pytest.approx(1.0)
    bank.set_fault(1, "silent")
    assert bank.commands_view()[1] == 0.0
    bank.poll(0.6)  # the others time out
    assert bank.commands_view().tolist() == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError):
        bank.commands_view()[0] = 1.0
    for x in (bank, pub, sim_bus, ap_bus):
        x.close()


def test_publishes_says_whether_a_poll_sends_status():
    """EscBank.publishes(now) is True exactly for the polls that put an esc.Status or NodeStatus on the bus:
    the first one, the due ones on each ESC's staggered schedule, a restarted clock; False while bus-off
    and once closed; asking changes nothing (the frames of a bank asked before every poll are the same)."""
    rigs = [esc_rig(tag) for tag in ("asked", "plain")]
    rng = np.random.default_rng(8)
    times = [0.004 * k for k in range(300)] + [0.3 + 0.004 * k for k in range(50)]  # a restart at 1.2 s
    said = []
    for k, now in enumerate(times):
        seen = []
        rpm = rng.integers(0, 3000, len(RIG_ESCS)).tolist()
        for which, r in enumerate(rigs):
            for i in range(len(RIG_ESCS)):
                r.bank.set_telemetry(i, float(rpm[i]), 16.0, 3.0, 300.0, 40.0)
            r.bank.bus_off = 100 <= k < 120
            if which == 0:
                said.append(r.bank.publishes(now))
            r.bank.poll(now)
            frames = []
            while (f := r.listener.receive(0)) is not None:
                if f.id & 0x7F != 100:
                    frames.append((f.id, bytes(f.data)))
            seen.append(frames)
        assert seen[0] == seen[1], k
        assert said[-1] == bool(seen[0]), (k, now)
    assert sum(said) > 50 and said[0] and said[300] and not any(said[100:120])
    for r in rigs:
        r.close()
    assert not rigs[0].bank.publishes(10.0)


class _PlainPublisher:
    """The bank's publish rules written plainly (the Python form bank_publish replaced), framing through
    dronecan's Node.broadcast on a reference bus: the oracle of the compiled schedule and frames."""

    def __init__(self, bus, escs, rate_hz: float, stagger: bool) -> None:
        self.nodes = [dronecan.node.Node(bus.driver(), node_id=nid) for _, nid, _ in escs]
        self.index = [i for i, _, _ in escs]
        self.period, self.stagger = 1.0 / rate_hz, stagger
        n = len(escs)
        self.tel = [(0, 0.0, 0.0, 293.15, 0) for _ in range(n)]  # rpm, V, A, K, pct
        self.errors, self.fault = [0] * n, [None] * n
        self.next_s, self.next_ns = [None] * n, [None] * n
        self.t0 = self.now = None
        self.sent = self.node_sent = 0

    def set_telemetry(self, i, rpm, v, a, k, pct) -> None:
        rpm = int(max(-131072, min(131071, round(rpm))))
        self.tel[i] = (rpm, v, a, max(0.0, k), int(max(0, min(127, round(pct)))))

    def poll(self, now: float) -> None:
        if self.t0 is None:
            self.t0 = now
        elif now < self.now:
            self.t0 = now
            self.next_s = [None] * len(self.nodes)
            self.next_ns = [None] * len(self.nodes)
        self.now = now
        n = len(self.nodes)
        for k, node in enumerate(self.nodes):
            if self.next_s[k] is None:
                phase = k / n if self.stagger else 0.0
                self.next_s[k], self.next_ns[k] = now + self.period * phase, now + 1.0 * phase
            if self.fault[k] == "silent":
                while self.next_s[k] <= now:
                    self.next_s[k] += self.period
                while self.next_ns[k] <= now:
                    self.next_ns[k] += 1.0
                continue
            if now >= self.next_s[k]:
                if self.fault[k] == "error":
                    self.errors[k] = min(self.errors[k] + 1, 0xFFFFFFFF)
                rpm, v, a, kel, pct = self.tel[k]
                st = dronecan.uavcan.equipment.esc.Status(esc_index=self.index[k], error_count=self.errors[k])
                st.voltage, st.current, st.temperature, st.rpm, st.power_rating_pct = v, a, kel, rpm, pct
                node.broadcast(st)
                self.sent += 1
                self.next_s[k] += self.period
                if self.next_s[k] <= now:
                    self.next_s[k] = now + self.period
            if now >= self.next_ns[k]:
                health = 2 if self.fault[k] == "error" else (1 if self.errors[k] else 0)
                up = max(0, min(int(now - self.t0), 0xFFFFFFFF))
                ns = dronecan.uavcan.protocol.NodeStatus(uptime_sec=up, health=health, mode=0)
                node.broadcast(ns)
                self.node_sent += 1
                self.next_ns[k] += 1.0
                if self.next_ns[k] <= now:
                    self.next_ns[k] = now + 1.0


@pytest.mark.parametrize(
    "n, rate_hz, stagger, fast",
    [(8, 10.0, True, True), (3, 50.0, False, True), (5, 20.0, True, True), (4, 20.0, True, False)],
    ids=["8x10", "3x50", "5x20", "dronecan-framed"],
)
def test_compiled_publish_matches_the_plain_rules_and_dronecans_frames(n, rate_hz, stagger, fast):
    """The bank's publish (schedules, faults, error counts, uptime, transfer ids, frames: one compiled call)
    against the plain rules framed by dronecan: the same frames in the same order at every poll over random
    clocks (steps of 1-60 ms, a jump of 3 s, a restart), faults switched on and off and telemetry beyond
    every field's range. fast False: the bank's dronecan path (nodes it does not frame for) alike."""
    name = bus_name(f"plain{n}")
    bus_bank, bus_ref = open_bus(name + "a"), open_bus(name + "b")
    rx_bank, rx_ref = bus_bank.driver(), bus_ref.driver()
    escs = [(i, 30 + i, f"e{i}") for i in range(n)]
    bank = EscBank(bus_bank, escs, status_rate_hz=rate_hz, stagger=stagger)
    assert bank._fast
    bank._fast = fast
    plain = _PlainPublisher(bus_ref, escs, rate_hz, stagger)
    rng = np.random.default_rng(n)
    now = 5.0
    lo, hi = [-3e5, -1e5, -1e5, -50, -20], [3e5, 1e5, 1e5, 1e5, 200]
    for k in range(900):
        now += float(rng.uniform(0.001, 0.06))
        if k == 400:
            now += 3.0  # a clock jump: no burst of catch-up messages
        if k == 600:
            now = 0.5  # the caller's clock restarted
        if rng.random() < 0.03:
            i, mode = int(rng.integers(n)), [None, "silent", "error"][int(rng.integers(3))]
            bank.set_fault(i, mode)
            plain.fault[i] = mode
        for i in range(n):
            wild = rng.random() < 0.2
            tel = rng.uniform(lo, hi) if wild else rng.uniform(0, [3e3, 16, 30, 350, 100])
            bank.set_telemetry(i, *tel)
            plain.set_telemetry(i, *[float(x) for x in tel])
        bank.poll(now)
        plain.poll(now)
        got = [(f.id, bytes(f.data)) for f in rx_bank.receive_all()]
        want = [(f.id, bytes(f.data)) for f in rx_ref.receive_all()]
        assert got == want, (k, now)
    c = bank.counters
    assert (c["status_sent"], c["node_status_sent"]) == (plain.sent, plain.node_sent)
    assert plain.sent > 300 and plain.node_sent > 20 and max(plain.errors) > 0
    bank.close()
    for b in (bus_bank, bus_ref):
        b.close()


def test_bulk_telemetry_stores_and_frames_what_set_telemetry_does():
    """set_telemetry_rows (one compiled store) against set_telemetry per ESC: the same stored figures and
    the same esc.Status frames on the wire over random telemetry (in range, beyond every field's range,
    exact .5 ties of the rounded fields, -0.0, negative temperatures); a non-finite value raises and
    changes nothing; a Fortran-ordered input is taken as its values."""
    name = bus_name("rows")
    bus_a, bus_b = open_bus(name + "a"), open_bus(name + "b")
    rx_a, rx_b = bus_a.driver(), bus_b.driver()
    escs = [(i, 30 + i, f"e{i}") for i in range(8)]
    per_row = EscBank(bus_a, escs, status_rate_hz=50.0)
    bulk = EscBank(bus_b, escs, status_rate_hz=50.0)
    rng = np.random.default_rng(21)
    lo, hi = [-3e5, -1e5, -1e5, -50, -20], [3e5, 1e5, 1e5, 1e5, 200]
    now = 0.0
    for k in range(400):
        now += 0.01
        wild = k % 4 == 0
        tel = rng.uniform(lo, hi, (8, 5)) if wild else rng.uniform(0, [3e3, 16, 30, 350, 100], (8, 5))
        if k % 7 == 0:  # ties and signed zeros
            tel[:, 0] = rng.integers(-1000, 1000, 8) + 0.5
            tel[:, 4] = rng.integers(-3, 130, 8) + 0.5
            tel[k % 8, 3] = -0.0
            tel[(k + 1) % 8, 0] = -0.0
        for i in range(8):
            per_row.set_telemetry(i, *tel[i].tolist())
        bulk.set_telemetry_rows(tel if k % 3 else np.asfortranarray(tel))
        np.testing.assert_array_equal(bulk._iv, per_row._iv)
        assert bulk._fv.tobytes() == per_row._fv.tobytes(), k
        per_row.poll(now)
        bulk.poll(now)
        got = [(f.id, bytes(f.data)) for f in rx_b.receive_all()]
        assert got == [(f.id, bytes(f.data)) for f in rx_a.receive_all()], k
    assert bulk.counters["status_sent"] > 300
    iv, fv = bulk._iv.copy(), bulk._fv.copy()
    for bad in (np.nan, np.inf, -np.inf):
        tel = np.full((8, 5), 10.0)
        tel[5, 2] = bad
        with pytest.raises(ValueError, match="ESC 5 must be finite"):
            bulk.set_telemetry_rows(tel)
        np.testing.assert_array_equal(bulk._iv, iv)
        assert bulk._fv.tobytes() == fv.tobytes()
    with pytest.raises(ValueError, match="rows must be"):
        bulk.set_telemetry_rows(np.zeros((7, 5)))
    for b in (per_row, bulk, bus_a, bus_b):
        b.close()
