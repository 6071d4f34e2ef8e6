"""Lazy esc.Status decoding (EscStatusListener decode_period_s) and the ESC bank's staggered Status."""

from __future__ import annotations

import os
import random

import pytest

from bridge.can import open_bus
from bridge.dronecan.port import ESC_STATUS, DroneCanPort, EscStatusListener, PendingTransfer
from vehicle_sim.faces.esc_nodes import EscBank

ESCS = [(i, 10 + i, f"org.hilstack.esc{i}") for i in range(8)]


@pytest.fixture
def buses():
    name = f"virtual:lazy-{os.getpid()}-{random.randrange(1 << 30)}"
    a, b = open_bus(name), open_bus(name)
    yield a, b
    a.close()
    b.close()


def _telemetry(bank: EscBank, rpm0: int) -> None:
    for k in range(len(ESCS)):
        bank.set_telemetry(
            k, rpm=rpm0 + 100 * k, voltage=15.0, current=1.0 + k, temperature_k=300, power_pct=10
        )


def test_stagger_spreads_status_over_the_period(buses):
    sim_bus, ap_bus = buses
    bank = EscBank(sim_bus, ESCS, status_rate_hz=20.0)
    listener = EscStatusListener(ap_bus)
    per_poll = []
    for k in range(250):  # 1 s at 250 Hz of sim time
        before = bank.counters["status_sent"]
        bank.poll(0.004 * k)
        per_poll.append(bank.counters["status_sent"] - before)
        listener.poll(0.004 * k)
    # 8 ESCs x 20 Hz over 1 s, but never all 8 in one poll (an unstaggered bank sends 8 in one poll)
    assert 8 * 20 <= sum(per_poll) <= 8 * 21
    assert max(per_poll) <= 2
    assert set(listener.latest) == set(range(8))
    bank.close()
    listener.close()


def test_stagger_is_deterministic_on_the_callers_clock(buses):
    sim_bus, _ = buses
    runs = []
    for _ in range(2):
        bank = EscBank(sim_bus, ESCS, status_rate_hz=20.0)
        sent = []
        for k in range(50):
            before = bank.counters["status_sent"]
            bank.poll(5.0 + 0.004 * k)
            sent.append(bank.counters["status_sent"] - before)
        runs.append(sent)
        bank.close()
    assert runs[0] == runs[1]


def test_lazy_listener_decodes_at_its_period_with_newest_values(buses):
    sim_bus, ap_bus = buses
    bank = EscBank(sim_bus, ESCS, status_rate_hz=20.0)
    port = DroneCanPort(ap_bus, node_id=20, name="org.hilstack.test")
    listener = EscStatusListener(port, decode_period_s=0.2, max_decodes_per_poll=1)
    for k in range(500):  # 2 s at 250 Hz
        t = 0.004 * k
        _telemetry(bank, rpm0=1000 + k)
        bank.poll(t)
        port.poll(t)
    assert 8 * 40 <= listener.count <= 8 * 41  # every Status is counted
    decoded = port.counters["decoded"]
    assert decoded <= 8 * (2.0 / 0.2 + 1)  # ... but each ESC decoded at most at 5 Hz
    assert decoded >= 8 * 5
    assert set(listener.latest) == set(range(8))
    for i in range(8):
        st = listener.get(i)
        assert st.node_id == 10 + i and st.current == pytest.approx(1.0 + i, abs=0.01)
        assert st.rpm > 1000 + 500 - 0.25 * 250 + 100 * i  # decoded within the last ~0.25 s
    bank.close()
    port.close()


def test_lazy_listener_spreads_decodes_one_per_poll(buses):
    sim_bus, ap_bus = buses
    bank = EscBank(sim_bus, ESCS, status_rate_hz=20.0)
    port = DroneCanPort(ap_bus, node_id=20, name="org.hilstack.test")
    listener = EscStatusListener(port, decode_period_s=0.2, max_decodes_per_poll=1)
    worst = 0
    for k in range(300):
        t = 0.004 * k
        bank.poll(t)
        before = port.counters["decoded"]
        port.poll(t)
        worst = max(worst, port.counters["decoded"] - before)
    assert worst == 1 and listener.count > 0
    bank.close()
    port.close()


def test_lazy_bad_crc_is_counted_not_stored(buses):
    from dronecan import transport

    _, ap_bus = buses
    d = ap_bus.driver()
    port = DroneCanPort(ap_bus, name="org.hilstack.test")
    listener = EscStatusListener(port, decode_period_s=0.1)
    tr = transport.Transfer(
        payload=ESC_STATUS(esc_index=2, rpm=500), source_node_id=42, transfer_id=1, transfer_priority=20
    )
    frames = tr.to_frames()
    frames[0].bytes[0] ^= 0xFF  # transfer CRC broken
    for f in frames:
        d.send(f.message_id, f.bytes, extended=True)
    port.poll(0.0)
    port.poll(0.01)
    assert listener.count == 1 and listener.get(2) is None
    assert port.counters["bad_frames"] == 1
    ok = transport.Transfer(
        payload=ESC_STATUS(esc_index=2, rpm=700), source_node_id=42, transfer_id=2, transfer_priority=20
    )
    for f in ok.to_frames():
        d.send(f.message_id, f.bytes, extended=True)
    port.poll(0.2)
    assert listener.get(2).rpm == 700
    d.close()
    port.close()


def test_eager_and_lazy_subscribers_share_a_type(buses):
    from dronecan import transport

    _, ap_bus = buses
    d = ap_bus.driver()
    port = DroneCanPort(ap_bus, name="org.hilstack.test")
    lazy = EscStatusListener(port, decode_period_s=0.5)
    eager = EscStatusListener(port)  # makes the type eager again; the lazy one still works
    tr = transport.Transfer(
        payload=ESC_STATUS(esc_index=1, rpm=-300), source_node_id=11, transfer_id=0, transfer_priority=20
    )
    for f in tr.to_frames():
        d.send(f.message_id, f.bytes, extended=True)
    port.poll(1.0)
    assert eager.get(1).rpm == -300 and lazy.get(1).rpm == -300
    assert lazy.count == eager.count == 1
    d.close()
    port.close()


def test_pending_transfer_decodes_once():
    from dronecan import transport
    from dronecan.driver.common import CANFrame

    from bridge.dronecan.port import MSG, TransferDecoder, dtid

    dec = TransferDecoder(wanted={(MSG, dtid(ESC_STATUS))})
    dec.lazy.add((MSG, dtid(ESC_STATUS)))
    tr = transport.Transfer(
        payload=ESC_STATUS(esc_index=4, rpm=123), source_node_id=7, transfer_id=3, transfer_priority=20
    )
    out = [dec.feed(CANFrame(f.message_id, f.bytes, True)) for f in tr.to_frames()]
    p = out[-1]
    assert isinstance(p, PendingTransfer) and all(o is None for o in out[:-1])
    assert p.source_node_id == 7 and p.data_type_id == 1034 and not p.service_not_message
    assert dec.counters["decoded"] == 0
    first = p.decode()
    assert first.payload.rpm == 123 and p.decode() is first and dec.counters["decoded"] == 1


def test_listener_rejects_bad_settings(buses):
    _, ap_bus = buses
    for kw in ({"decode_period_s": -1.0}, {"decode_period_s": float("nan")}, {"max_decodes_per_poll": 0}):
        with pytest.raises(ValueError):
            EscStatusListener(ap_bus, **kw)


def test_stagger_off_sends_all_in_one_poll(buses):
    sim_bus, _ = buses
    bank = EscBank(sim_bus, ESCS, status_rate_hz=20.0, stagger=False)
    bank.poll(0.0)
    assert bank.counters["status_sent"] == len(ESCS)
    bank.close()


def test_poll_max_frames_reads_the_rest_at_the_next_poll(buses):
    sim_bus, ap_bus = buses
    bank = EscBank(sim_bus, ESCS, status_rate_hz=20.0, stagger=False)
    port = DroneCanPort(ap_bus, name="org.hilstack.test")
    listener = EscStatusListener(port)
    bank.poll(0.0)  # 8 Status (3 frames each) + 8 NodeStatus at once
    assert port.poll(0.0, max_frames=5) == 5
    assert listener.count == 1  # one Status complete in 5 frames, nothing lost
    assert port.poll(0.004) == 8 * 3 + 8 - 5
    assert listener.count == 8 and set(listener.latest) == set(range(8))
    bank.close()
    port.close()


def test_bank_read_takes_commands_and_publishes_nothing(buses):
    from bridge.dronecan.port import RawCommandPublisher

    sim_bus, ap_bus = buses
    bank = EscBank(sim_bus, ESCS, status_rate_hz=20.0)
    pub = RawCommandPublisher(ap_bus, node_id=100)
    bank.poll(0.0)
    sent = bank.counters["status_sent"]
    pub.publish([0.5] * 8)
    for _ in range(3):
        bank.read()  # a lockstep simulator waiting for the answer: Status due now wait for poll()
    assert bank.raw_command_count == 1 and bank.counters["status_sent"] == sent
    bank.poll(1.0)
    assert bank.counters["status_sent"] > sent and bank.commands()[0] == pytest.approx(0.5, abs=1e-3)
    bank.close()
    pub.close()


def test_lazy_listener_restarts_its_schedule_when_the_clock_restarts(buses):
    sim_bus, ap_bus = buses
    bank = EscBank(sim_bus, ESCS, status_rate_hz=20.0)
    port = DroneCanPort(ap_bus, name="org.hilstack.test")
    listener = EscStatusListener(port, decode_period_s=0.05, max_decodes_per_poll=8)
    for k in range(100):  # 4 s of sim time
        bank.poll(100.0 + 0.04 * k)
        port.poll(100.0 + 0.04 * k)
    for k in range(10):  # a new lockstep run: the clock starts again at 0
        _telemetry(bank, rpm0=2000)
        bank.poll(0.04 * k)
        port.poll(0.04 * k)
    # decoded on the new clock (without the reset the next decodes would wait until t = 100 s)
    assert all(listener.get(i).rpm == 2000 + 100 * i for i in range(8))
    assert all(listener.get(i).t < 1.0 for i in range(8))
    bank.close()
    port.close()
