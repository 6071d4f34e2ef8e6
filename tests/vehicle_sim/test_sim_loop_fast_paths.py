"""The simulator loop's cheaper per-tick paths give what the plain paths give: EscBank.tick vs poll, the
cached ESC commands, BusDriver.receive_all vs a receive loop, the HIL_SENSOR pressure cache, esc_telemetry's
finite fast path and HIL_STATE_QUATERNION / HIL_ACTUATOR_CONTROLS checks without per-element conversions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from bridge.can import open_bus
from bridge.dronecan.port import RawCommandPublisher
from bridge.mavlink.endpoint import parse_endpoint
from common.geo import DEFAULT_ORIGIN
from tests.vehicle_sim._esc_rigs import ESCS, bus_name, esc_rig
from vehicle_sim.faces.esc_nodes import EscBank
from vehicle_sim.faces.px4_hil import (
    HilServer,
    _i16,
    hil_sensor_args,
    hil_state_quaternion_args,
    validate_controls,
)
from vehicle_sim.sensors.imu import ImuSample
from vehicle_sim.sensors.pressure import PressureSample, PressureSpec
from vehicle_sim.sensors.suite import SensorFrame
from vehicle_sim.sensors.truth import Truth
from vehicle_sim.simulator import PowerModel, esc_telemetry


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
            for i in range(len(ESCS)):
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
    assert rigs[0].bank.counters["timeouts"] == len(ESCS) and rigs[0].bank.counters["status_sent"] > 100
    for r in rigs:
        r.close()


def test_commands_view_is_read_only_and_follows_every_change():
    name = bus_name("view")
    sim_bus, ap_bus = open_bus(name), open_bus(name)
    bank = EscBank(sim_bus, ESCS, timeout_s=0.5, status_rate_hz=20.0)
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


def test_receive_all_returns_what_a_receive_loop_returns():
    name = bus_name("rx")
    tx_bus, rx_bus = open_bus(name), open_bus(name)
    tx, local = tx_bus.driver(), rx_bus.driver()
    a, b = rx_bus.driver(), rx_bus.driver()
    for k in range(40):
        tx.send(0x1000 + k, bytearray([k, k + 1]), extended=True)
        if k % 7 == 0:  # a frame from a driver of the same bus object (queued directly)
            local.send(0x2000 + k, bytearray([k]), extended=True)
    got_a = [(f.id, bytes(f.data)) for f in a.receive_all()]
    got_b = []
    while (f := b.receive(0)) is not None:
        got_b.append((f.id, bytes(f.data)))
    assert got_a == got_b and len(got_a) == 46
    assert a.receive_all() == []
    for x in (tx, local, a, b, tx_bus, rx_bus):
        x.close()


def test_hil_sensor_args_of_the_server_equal_the_plain_function():
    """HilServer computes the pressure fields once per pressure sample; the IMU ticks in between repeat
    them, as hil_sensor_args does from the last sample."""
    srv = HilServer(parse_endpoint("tcp:127.0.0.1:0"), 8, PressureSpec())
    rng = np.random.default_rng(4)
    last = None
    try:
        for k in range(200):
            imu = ImuSample(k * 0.004, rng.normal(0, 3, 3), rng.normal(0, 0.3, 3), rng.normal(0, 0.5, 3),
                            mag_fresh=k % 2 == 0, fresh=k % 50 != 7)  # fmt: skip
            pressure = PressureSample(k * 0.004, 101325.0 + rng.normal(0, 5e4), 10.0) if k % 5 == 3 else None
            if k == 120:
                srv.pressure_spec = PressureSpec(medium="air")  # a new spec: fields again
            frame = SensorFrame(k * 4000, imu, pressure)
            srv.send_frame(frame)  # not connected: nothing goes out, the last pressure is kept
            last = pressure or last
            want = hil_sensor_args(frame.t_us, imu, last, pressure is not None, srv.pressure_spec)
            assert srv._sensor_args(frame) == want, k
    finally:
        srv.close()


def _esc_telemetry_reference(forces, states, commands, pm, f_max_n):
    """The numpy form (nan_to_num and clip on every call)."""
    f = np.nan_to_num(np.abs(np.asarray(forces, dtype=float)))
    fmax = np.full(f.shape, pm.f_max_n) if f_max_n is None else np.maximum(np.asarray(f_max_n, float), 1e-6)
    p = pm.p_max_w * np.minimum(f / fmax, 1.5) ** 1.5
    i = p / pm.v_nominal
    v = max(0.0, pm.v_nominal - pm.r_internal_ohm * float(i.sum()))
    i = p / max(v, 1.0)
    s = np.clip(np.nan_to_num(np.asarray(states, dtype=float)), -1.0, 1.0)
    pct = np.clip(np.abs(np.asarray(commands, dtype=float)) * 100.0, 0.0, 100.0)
    return [
        (
            float(pm.rpm_max * s[k]),
            v,
            float(i[k]),
            pm.water_temp_k + pm.k_per_amp * float(i[k]),
            float(pct[k]),
        )
        for k in range(len(f))
    ]


def test_esc_telemetry_equals_the_numpy_form_also_for_non_finite_inputs():
    pm = PowerModel()
    rng = np.random.default_rng(5)
    for trial in range(500):
        f, s, c = rng.normal(0, 40, 8), rng.normal(0, 0.8, 8), rng.normal(0, 0.7, 8)
        if trial % 3 == 0:
            f[trial % 8] = (np.nan, np.inf, -np.inf)[trial % 9 // 3]
        if trial % 5 == 0:
            s[(trial + 1) % 8] = (np.nan, np.inf, -np.inf)[trial % 3]
        fmax = None if trial % 2 else np.abs(rng.normal(40, 5, 8))
        got = esc_telemetry(f, s, c, pm, fmax)
        assert repr(got) == repr(_esc_telemetry_reference(f, s, c, pm, fmax)), trial
        assert all(math.isfinite(x) for row in got for x in row)


def test_hil_state_quaternion_args_equal_the_numpy_form():
    rng = np.random.default_rng(6)
    g = 9.80665
    for k in range(300):
        q = rng.normal(size=4)
        truth = Truth(k * 0.02, rng.normal(0, 50, 3), q / np.linalg.norm(q), rng.normal(0, 2, 6),
                      rng.normal(0, 20, 3))  # fmt: skip
        args = hil_state_quaternion_args(truth, DEFAULT_ORIGIN, g)
        v, f_mg, w = truth.v_ned, truth.specific_force_body / g * 1000.0, truth.nu[3:6]
        assert args[1] == [float(x) for x in truth.q_wxyz]
        assert args[2:5] == (float(w[0]), float(w[1]), float(w[2]))
        assert args[8:11] == tuple(_i16(v[j] * 100.0) for j in range(3))
        assert args[13:16] == tuple(_i16(f_mg[j]) for j in range(3))


def test_validate_controls_takes_lists_tuples_arrays_and_ints_alike():
    vals = [0.5, -1.0000004, 0.0, 1.0] + [0.0] * 12
    msg = mavlink2.MAVLink_hil_actuator_controls_message(7, vals, 1, 0)
    ref, why = validate_controls(msg, 4)
    assert why == "" and ref.controls.tolist() == [0.5, -1.0, 0.0, 1.0]
    for form in (tuple(vals), np.array(vals), [1, -1, 0, 1] + [0] * 12):
        m = mavlink2.MAVLink_hil_actuator_controls_message(7, [0.0] * 16, 1, 0)
        m.controls = form
        got, why = validate_controls(m, 4)
        assert why == "" and got.controls.dtype == np.float64
        assert got.controls.tolist() == (
            [1.0, -1.0, 0.0, 1.0] if isinstance(form, list) else ref.controls.tolist()
        )
    m.controls = [0.0] * 15 + [float("nan")]
    assert validate_controls(m, 4) == (None, "non-finite")
    m.controls = [0.0, 1.01] + [0.0] * 14
    assert validate_controls(m, 4) == (None, "out-of-range")
    m.controls = [[0.0] * 16]
    assert validate_controls(m, 4) == (None, "non-finite")
