"""vehicle_sim.faults.board (FaultBoard, spec parser), fault events, the control-port handler, the ESC bank's
faults, the LEAK message and the truth log's fault records. Sim time only: deterministic."""

from __future__ import annotations

import json
import math
import os
import random
import socket

import dronecan
import numpy as np
import pytest

from bridge.can import open_bus
from bridge.dronecan.port import EscStatusListener, NodeMonitor, RawCommandPublisher
from bridge.mavlink.codec import MavCodec
from vehicle_sim.faces.esc_nodes import EscBank
from vehicle_sim.faces.px4_hil import BARO_BITS, IMU_BITS, MAG_BITS, hil_sensor_msg, leak_msg
from vehicle_sim.faults.board import (
    SPIKE_PROBABILITY,
    TARGET_BITS,
    FaultBoard,
    FaultSpec,
    FaultSpecError,
    parse_fault_spec,
)
from vehicle_sim.faults.control_port import ControlPort, handle_request
from vehicle_sim.physics.events import EventError, EventRunner, FaultEvent, event_from_dict
from vehicle_sim.records.truth_log import TruthLog, load_truth_log
from vehicle_sim.sensors.pressure import PressureSpec
from vehicle_sim.sensors.suite import SensorSuite
from vehicle_sim.sensors.truth import Truth

NS = dronecan.uavcan.protocol.NodeStatus()


def truth(t: float, depth: float = 5.0) -> Truth:
    return Truth(
        t, np.array([1.0, 2.0, depth]), np.array([1.0, 0, 0, 0]), np.zeros(6), np.array([0, 0, -9.8])
    )


def run_frames(board: FaultBoard, seconds: float, seed: int = 3, faults_at=()):
    """Sample a SensorSuite every IMU tick for `seconds`, through `board`; faults_at: (t_s, spec) to apply."""
    suite = SensorSuite(seed=seed)
    todo = sorted(faults_at, key=lambda x: x[0])
    out = []
    period = suite.base_period_us
    for k in range(round(seconds * 1e6 / period)):
        t_us = k * period
        t = t_us * 1e-6
        while todo and todo[0][0] <= t + 1e-9:
            board.apply(todo.pop(0)[1], t)
        board.update(t)
        out.append(board.filter_frame(suite.sample(t_us, truth(t))))
    return out


# --------------------------------------------------------------------------------------------- parsing
@pytest.mark.parametrize(
    ("spec", "field"),
    [
        ({"target": "warp", "mode": "dropout"}, "target"),
        ({"target": "pressure", "mode": "melt"}, "mode"),
        ({"target": "esc", "mode": "silent"}, "index"),
        ({"target": "esc", "mode": "silent", "index": -1}, "index"),
        ({"target": "esc", "mode": "silent", "index": True}, "index"),
        ({"target": "imu", "mode": "bias", "index": 1}, "index"),
        ({"target": "imu", "mode": "bias", "duration_s": -1}, "duration_s"),
        ({"target": "imu", "mode": "bias", "duration_s": math.nan}, "duration_s"),
        ({"target": "imu", "mode": "bias", "magnitude": "big"}, "magnitude"),
        ({"target": "imu", "mode": "freeze", "magnitude": 1.0}, "magnitude"),
        ({"target": "imu", "mode": "freeze", "colour": 1}, "unknown keys"),
        ({"target": "all", "mode": "dropout"}, "all"),
        ({"type": "kick", "target": "imu", "mode": "freeze"}, "type"),
        ([1, 2], "JSON object"),
    ],
)
def test_bad_specs_name_the_field_in_one_line(spec, field):
    with pytest.raises(FaultSpecError) as e:
        parse_fault_spec(spec)
    assert field in str(e.value) and "\n" not in str(e.value)


def test_spec_defaults_and_labels():
    s = parse_fault_spec({"target": "esc", "mode": "silent", "index": 2, "duration_s": 3})
    assert s == FaultSpec("esc", "silent", 2, 3.0, None) and s.label == "esc2:silent"
    assert parse_fault_spec({"target": "pressure", "mode": "bias"}).size == 5000.0
    assert parse_fault_spec({"target": "pressure", "mode": "bias", "magnitude": -20}).size == -20.0
    assert parse_fault_spec({"target": "leak", "mode": "off"}).clears
    assert parse_fault_spec(s.to_dict()) == s


# --------------------------------------------------------------------------------------------- board
def test_window_start_end_and_log():
    b = FaultBoard(4)
    b.apply(FaultSpec("pressure", "freeze", duration_s=2.0), 1.0)
    b.update(2.99)
    assert b.labels() == ["pressure:freeze"] and b.mask == TARGET_BITS["pressure"]
    b.update(3.0)
    assert b.labels() == [] and b.mask == 0
    assert b.log == [(1.0, "pressure:freeze", "start"), (3.0, "pressure:freeze", "end")]


def test_until_cleared_replace_and_clear_all():
    b = FaultBoard(4)
    b.apply(FaultSpec("imu", "bias"), 0.0)
    b.apply(FaultSpec("imu", "spike"), 1.0)  # replaces the bias
    b.apply(FaultSpec("esc", "silent", 1), 1.0)
    b.apply(FaultSpec("leak", "on"), 1.0)
    b.update(1e6)
    assert b.labels() == ["esc1:silent", "imu:spike", "leak:on"] and b.leak
    b.apply(FaultSpec("leak", "off"), 2.0)
    assert not b.leak
    b.apply(FaultSpec("all", "clear"), 3.0)
    assert b.labels() == []
    with pytest.raises(FaultSpecError, match="index 4 out of range"):
        b.apply(FaultSpec("thruster", "dead", 4), 3.0)


def test_scheduled_faults_start_on_time():
    b = FaultBoard(2)
    b.schedule(FaultSpec("can", "bus_off", duration_s=1.0), 2.0)
    b.update(1.996)
    assert not b.bus_off
    b.update(2.0)
    assert b.bus_off
    b.update(3.0)
    assert not b.bus_off


SPIKE = FaultSpec("pressure", "spike", magnitude=3e4)


def test_pressure_dropout_freeze_bias_and_spike():
    base = run_frames(FaultBoard(1), 2.0)
    spec = FaultSpec("pressure", "dropout", duration_s=0.5)
    drop = run_frames(FaultBoard(1), 2.0, faults_at=[(0.5, spec)])
    p = [(f.t_us, f.pressure) for f in drop if f.t_us % 20000 == 0]
    inside = [s for t, s in p if 0.5e6 <= t < 1.0e6]
    outside = [s for t, s in p if not 0.5e6 <= t < 1.0e6]
    assert inside and all(s is None for s in inside) and all(s is not None for s in outside)
    fr = run_frames(FaultBoard(1), 2.0, faults_at=[(0.5, FaultSpec("pressure", "freeze", duration_s=0.5))])
    vals = [f.pressure.abs_pressure_pa for f in fr if f.pressure is not None and 0.5e6 <= f.t_us < 1.0e6]
    before = [f.pressure.abs_pressure_pa for f in fr if f.pressure is not None and f.t_us < 0.5e6][-1]
    assert len(vals) == 25 and set(vals) == {before}
    assert len({f.pressure.abs_pressure_pa for f in base if f.pressure is not None and f.t_us >= 0.5e6}) > 3
    bias = run_frames(
        FaultBoard(1), 2.0, faults_at=[(0.5, FaultSpec("pressure", "bias", duration_s=0.5, magnitude=1234.0))]
    )
    for f0, f1 in zip(base, bias):
        if f0.pressure is not None:
            d = f1.pressure.abs_pressure_pa - f0.pressure.abs_pressure_pa
            assert d == pytest.approx(1234.0 if 0.5e6 <= f0.t_us < 1.0e6 else 0.0)
    sp = run_frames(FaultBoard(1, seed=9), 20.0, faults_at=[(0.0, SPIKE)])
    base20 = run_frames(FaultBoard(1), 20.0)
    d = np.array([
        f1.pressure.abs_pressure_pa - f0.pressure.abs_pressure_pa
        for f0, f1 in zip(base20, sp)
        if f0.pressure is not None
    ])  # fmt: skip
    assert set(np.round(np.unique(d))) == {-3e4, 0.0, 3e4}
    assert abs(np.mean(d != 0) - SPIKE_PROBABILITY) < 0.03  # 1000 samples
    again = run_frames(FaultBoard(1, seed=9), 20.0, faults_at=[(0.0, SPIKE)])
    assert [f.pressure for f in again] == [f.pressure for f in sp]  # seeded: repeatable


def test_imu_dropout_keeps_the_message_without_imu_bits_and_bias_moves_gyro_z():
    fr = run_frames(FaultBoard(1), 0.2, faults_at=[(0.1, FaultSpec("imu", "dropout"))])
    assert all(f.imu is not None for f in fr)  # HIL_SENSOR still goes out every tick (lockstep clock)
    for f in fr:
        msg = hil_sensor_msg(f.t_us, f.imu, None, False, PressureSpec())
        if f.t_us >= 100_000:
            assert msg.fields_updated & (IMU_BITS | MAG_BITS) == 0 and msg.xacc == 0.0
        else:
            assert msg.fields_updated & IMU_BITS == IMU_BITS
    base = run_frames(FaultBoard(1), 0.2)
    bias = run_frames(FaultBoard(1), 0.2, faults_at=[(0.0, FaultSpec("imu", "bias", magnitude=0.3))])
    np.testing.assert_allclose(bias[5].imu.gyro - base[5].imu.gyro, [0, 0, 0.3])
    np.testing.assert_allclose(bias[5].imu.accel - base[5].imu.accel, [0.3, 0, 0])


def test_nav_freeze_repeats_the_last_fix_with_new_times():
    fr = run_frames(FaultBoard(1), 1.0, faults_at=[(0.5, FaultSpec("nav", "freeze"))])
    fixes = [f.navfix for f in fr if f.navfix is not None]
    frozen = [x for x in fixes if x.t_s >= 0.5]
    last = [x for x in fixes if x.t_s < 0.5][-1]
    assert len(frozen) == 5 and all(np.array_equal(x.position_ned, last.position_ned) for x in frozen)
    assert [x.t_s for x in frozen] == pytest.approx([0.5, 0.6, 0.7, 0.8, 0.9])
    drop = run_frames(FaultBoard(1), 1.0, faults_at=[(0.5, FaultSpec("nav", "dropout", duration_s=0.25))])
    assert [round(f.t_us * 1e-6, 3) for f in drop if f.navfix is not None] == [
        0,
        0.1,
        0.2,
        0.3,
        0.4,
        0.8,
        0.9,
    ]


def test_thrust_dead_stuck_silent_and_bus_off_timeout():
    b = FaultBoard(3)
    b.update(0.0)
    np.testing.assert_allclose(b.thrust(np.array([0.5, 0.6, 0.7])), [0.5, 0.6, 0.7])
    b.apply(FaultSpec("thruster", "stuck", 1), 0.0)
    b.apply(FaultSpec("thruster", "dead", 0), 0.0)
    np.testing.assert_allclose(b.thrust(np.array([-0.5, -0.6, -0.7])), [0.0, 0.6, -0.7])
    b.apply(FaultSpec("esc", "silent", 2), 0.0)
    np.testing.assert_allclose(b.thrust(np.array([0.1, 0.1, 0.1])), [0.0, 0.6, 0.0])
    b.apply(FaultSpec("all", "clear"), 0.0)
    b.apply(FaultSpec("can", "bus_off"), 1.0)
    b.update(1.4)
    np.testing.assert_allclose(b.thrust(np.array([0.3, 0.3, 0.3])), 0.3)  # ESCs still on their last command
    b.update(1.5)
    np.testing.assert_allclose(b.thrust(np.array([0.3, 0.3, 0.3])), 0.0)  # ESC timeout


# --------------------------------------------------------------------------------------------- events
def test_fault_event_parses_and_fires_on_the_board():
    ev = event_from_dict({"type": "fault", "target": "esc", "mode": "error", "index": 1, "at_s": 2.0})
    assert isinstance(ev, FaultEvent) and ev.trigger.at_time_s == 2.0 and ev.name == "fault esc1:error"

    class P:  # the EventRunner only needs t, x and set_environment here
        t = 0.0
        x = np.zeros(13)
        vehicle = None

        def set_environment(self, **kw):
            pass

    board = FaultBoard(4)
    runner = EventRunner([ev], faults=board)
    p = P()
    for t in (0.0, 1.0, 2.0):
        p.t = t
        runner.update(p)
    assert board.esc_mode(1) == "error" and board.log == [(2.0, "esc1:error", "start")]
    bad = EventRunner([event_from_dict({"type": "fault", "target": "thruster", "mode": "dead", "index": 9,
                                         "at_s": 0})], faults=board)  # fmt: skip
    p.t = 3.0
    bad.update(p)  # an index beyond the vehicle: counted, never raised into the loop
    assert bad.unapplied_faults == 1 and "out of range" in bad.fault_errors[0]


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ({"type": "fault", "target": "esc", "mode": "silent", "index": 0}, "at_s"),
        ({"type": "fault", "target": "imu", "mode": "freeze", "at_s": -1}, "at_s"),
        ({"type": "fault", "target": "imu", "mode": "freeze", "at_s": "soon"}, "at_s"),
        ({"type": "fault", "target": "imu", "mode": "freez", "at_s": 1}, "mode"),
        (
            {"type": "fault", "target": "imu", "mode": "freeze", "at_s": 1, "trigger": {"at_time_s": 1}},
            "not both",
        ),
        ({"type": "fault", "target": "imu", "mode": "freeze", "at_s": 1, "mass_kg": 1}, "unknown keys"),
    ],
)
def test_bad_fault_events_are_one_line_event_errors(table, field):
    with pytest.raises(EventError) as e:
        event_from_dict(table)
    assert field in str(e.value) and "\n" not in str(e.value)


# --------------------------------------------------------------------------------------------- control port
def test_control_requests_and_junk():
    b = FaultBoard(2)
    ok = handle_request(b'{"target": "nav", "mode": "dropout", "duration_s": 1}', b, 4.0)
    assert ok == {"ok": True, "t_s": 4.0, "active": ["nav:dropout"]}
    for junk in (b"\xff\xfe", b"{", b"[]", b'"x"', b"null", b'{"target": "nav"}', b"x" * 5000):
        ack = handle_request(junk, b, 4.0)
        assert ack["ok"] is False and ack["error"] and "\n" not in ack["error"]
    assert b.labels() == ["nav:dropout"]  # junk changed nothing
    assert handle_request(b'{"type": "status"}', b, 4.5)["active"] == ["nav:dropout"]


def test_control_port_over_a_real_socket():
    b = FaultBoard(2)
    port = ControlPort(0)
    changes = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as c:
        c.settimeout(5.0)
        assert port.poll(b, 0.0) == 0  # nothing waiting: returns at once
        for _ in range(40):  # a flood: at most MAX_PER_POLL per poll
            c.sendto(b"junk", ("127.0.0.1", port.port))
        c.sendto(json.dumps({"target": "leak", "mode": "on"}).encode(), ("127.0.0.1", port.port))
        handled = 0
        for _ in range(200):
            handled += port.poll(b, 1.0, lambda: changes.append(1))
            if handled == 41:
                break
        replies = [json.loads(c.recvfrom(65535)[0]) for _ in range(41)]
    port.close()
    assert handled == 41 and b.leak and changes == [1]
    assert sum(r["ok"] for r in replies) == 1 and replies[-1]["active"] == ["leak:on"]


# --------------------------------------------------------------------------------------------- ESC bank
@pytest.fixture
def rig():
    name = f"escf-{os.getpid()}-{random.randrange(1 << 30)}"
    sim_bus, ap_bus = open_bus(f"virtual:{name}"), open_bus(f"virtual:{name}")
    bank = EscBank(sim_bus, [(0, 20, "esc0"), (1, 21, "esc1")], timeout_s=0.5, status_rate_hz=20.0)
    pub = RawCommandPublisher(ap_bus, node_id=100)
    mon = NodeMonitor(pub.port, query_info=False)
    esc = EscStatusListener(pub.port)
    yield bank, pub, mon, esc
    for x in (bank, pub):
        x.close()
    sim_bus.close()
    ap_bus.close()


def run_bank(bank, pub, t0: float, t1: float, cmd=(0.5, 0.5)) -> None:
    t = t0
    while t < t1 - 1e-9:
        pub.publish(list(cmd))
        bank.poll(t)
        pub.poll(t)
        t += 0.02


def test_esc_silent_sends_nothing_and_ignores_commands(rig):
    bank, pub, mon, esc = rig
    run_bank(bank, pub, 0.0, 2.0)
    assert {20, 21} <= set(mon.nodes)
    bank.set_fault(1, "silent")
    n1 = esc.count
    seen = mon.nodes[21].last_seen
    run_bank(bank, pub, 2.0, 5.0)
    assert mon.nodes[21].last_seen == seen and mon.nodes[20].last_seen >= 4.0
    assert esc.get(1).t < 2.0 and esc.count - n1 >= 55  # only ESC 0's 20 Hz for 3 s
    np.testing.assert_allclose(bank.commands(), [4096 / 8191, 0.0])
    bank.set_fault(1, None)
    run_bank(bank, pub, 5.0, 7.0)
    assert mon.nodes[21].last_seen >= 6.0 and bank.commands()[1] > 0.4


def test_esc_error_raises_error_count_and_health_error(rig):
    bank, pub, mon, esc = rig
    run_bank(bank, pub, 0.0, 1.0)
    assert esc.get(0).error_count == 0
    bank.set_fault(0, "error")
    run_bank(bank, pub, 1.0, 3.0)
    assert esc.get(0).error_count >= 35 and mon.nodes[20].health == NS.HEALTH_ERROR
    assert mon.nodes[21].health == NS.HEALTH_OK and bank.commands()[0] > 0.4  # still running


def test_bus_off_no_frames_either_way(rig):
    bank, pub, _mon, esc = rig
    run_bank(bank, pub, 0.0, 1.0)
    bank.bus_off = True
    n_status, n_raw = esc.count, bank.raw_command_count
    run_bank(bank, pub, 1.0, 2.0)
    assert esc.count == n_status and bank.raw_command_count == n_raw
    assert bank.counters["bus_off_dropped"] >= 50
    np.testing.assert_allclose(bank.commands(), 0.0)  # timed out
    bank.bus_off = False
    run_bank(bank, pub, 2.0, 3.0)
    assert esc.count > n_status + 30 and bank.raw_command_count > n_raw


# ------------------------------------------------------------------------------------------- leak, truth log
def test_leak_message_decodes():
    codec = MavCodec(1, 51)
    (m,) = list(MavCodec(2, 1).decode(codec.encode(leak_msg(2_500_000, True))))
    assert m.get_type() == "NAMED_VALUE_INT" and m.name == "LEAK" and m.value == 1 and m.time_boot_ms == 2500
    assert BARO_BITS  # imported for the HIL_SENSOR tests above


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_truth_log_keeps_the_fault_mask_and_records(tmp_path, suffix):
    log = TruthLog(tmp_path / f"t{suffix}")
    for k in range(4):
        log.append(k * 0.1, np.zeros(6), np.zeros(6), np.zeros(3), faults_mask=2 if k in (1, 2) else 0)
    log.fault_event(0.1, "pressure:freeze", "start")
    log.fault_event(0.3, "pressure:freeze", "end")
    log.close()
    a = load_truth_log(tmp_path / f"t{suffix}")
    assert list(a["faults"]) == [0, 2, 2, 0] and a["thruster_forces"].shape == (4, 3)
    if suffix == ".npz":
        with np.load(tmp_path / "t.npz") as z:
            assert list(z["fault_label"]) == ["pressure:freeze"] * 2 and list(z["fault_t"]) == [0.1, 0.3]
    else:
        assert (tmp_path / "t.faults.csv").read_text().splitlines()[1] == "0.1,pressure:freeze,start"
