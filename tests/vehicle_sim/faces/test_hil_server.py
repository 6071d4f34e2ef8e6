"""HIL message builders (against their plain forms), control validation, the MAVLink codec, lockstep flags and
the in-process loop."""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega
from pymavlink.dialects.v20 import common as mavlink2

from bridge.mavlink import hil_contract as ls
from bridge.mavlink.codec import MavCodec
from bridge.mavlink.endpoint import parse_endpoint
from common.frames import euler_to_quat
from common.geo import DEFAULT_ORIGIN
from vehicle_sim.faces.px4_hil import (
    BARO_BITS,
    IMU_BITS,
    MAG_BITS,
    ActuatorControls,
    HilCounters,
    HilServer,
    _i16,
    hil_sensor_args,
    hil_sensor_msg,
    hil_state_quaternion_args,
    hil_state_quaternion_msg,
    odometry_msg,
    validate_controls,
)
from vehicle_sim.sensors.imu import ImuSample
from vehicle_sim.sensors.navfix import NavFix, NavFixSpec
from vehicle_sim.sensors.pressure import G_STANDARD, PressureSample, PressureSpec
from vehicle_sim.sensors.suite import SensorConfig, SensorFrame, SensorSuite
from vehicle_sim.sensors.truth import Truth
from vehicle_sim.simulator import ActuatorMux, PowerModel, SimulatorCore, SimulatorLoop, esc_telemetry


def _validate(msg, n: int):
    """validate_controls of a HIL_ACTUATOR_CONTROLS message's fields."""
    return validate_controls(msg.time_usec, msg.flags, msg.mode, msg.controls, n)


def controls_msg(values, t=0, flags=0):
    c = list(values) + [0.0] * (16 - len(values))
    return mavlink2.MAVLink_hil_actuator_controls_message(t, c, 0, flags)


# ------------------------------------------------------------------------------------------ validation
def test_valid_controls_accepted_and_slightly_over_one_clipped():
    ctl, why = _validate(controls_msg([0.5, -1.0, 1.0 + 1e-9], t=42, flags=1), 3)
    assert why == "" and ctl.time_usec == 42 and ctl.flags == 1
    np.testing.assert_array_equal(ctl.controls, [0.5, -1.0, 1.0])


@pytest.mark.parametrize(
    "values,reason",
    [
        ([float("nan")], "non-finite"),
        ([0.0, float("inf")], "non-finite"),
        ([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -float("inf")], "non-finite"),
        ([1.5], "out-of-range"),
        ([0.0, -1.01], "out-of-range"),
    ],
)
def test_bad_controls_rejected(values, reason):
    ctl, why = _validate(controls_msg(values), 8)
    assert ctl is None and why == reason


# ------------------------------------------------------------------------------------------ messages
def imu_sample(mag_fresh=True):
    return ImuSample(
        0.0, np.array([0.1, 0.2, -9.8]), np.array([0.01, 0.02, 0.03]), np.array([0.1, 0.0, 0.5]), mag_fresh
    )


def test_hil_sensor_fields_updated_only_fresh_fields_and_hpa():
    spec = PressureSpec()
    p = PressureSample(0.0, 111325.0, 14.5)
    m = hil_sensor_msg(4000, imu_sample(mag_fresh=False), p, False, spec)
    assert m.fields_updated == IMU_BITS
    m = hil_sensor_msg(4000, imu_sample(mag_fresh=True), p, False, spec)
    assert m.fields_updated == IMU_BITS | MAG_BITS
    m = hil_sensor_msg(4000, imu_sample(mag_fresh=True), p, True, spec)
    assert m.fields_updated == IMU_BITS | MAG_BITS | BARO_BITS
    assert m.abs_pressure == pytest.approx(1113.25)  # hPa
    assert m.pressure_alt == pytest.approx(-10000.0 / (spec.rho_kg_m3 * spec.g))  # -depth
    assert m.temperature == pytest.approx(14.5)
    assert m.fields_updated & mavlink2.HIL_SENSOR_UPDATED_DIFF_PRESSURE == 0
    m = hil_sensor_msg(8000, imu_sample(), None, False, spec)  # no pressure sample yet
    assert m.fields_updated & BARO_BITS == 0


def test_messages_survive_the_wire_and_odometry_frames_are_right():
    codec = MavCodec()
    fix = NavFix(NavFixSpec(), np.random.default_rng(0)).sample(
        Truth(
            1.5,
            np.array([1.0, 2.0, 3.0]),
            euler_to_quat(0, 0, 0.3),
            np.array([0.2, 0, 0, 0, 0, 0.1]),
            np.array([0.0, 0.0, -G_STANDARD]),
        )
    )
    data = codec.encode(odometry_msg(fix)) + codec.encode(
        hil_sensor_msg(4000, imu_sample(), None, False, PressureSpec())
    )
    rx = MavCodec().decode(data)
    assert [m.get_type() for m in rx] == ["ODOMETRY", "HIL_SENSOR"]
    odo = rx[0]
    assert odo.frame_id == mavlink2.MAV_FRAME_LOCAL_NED and odo.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD
    assert odo.time_usec == 1_500_000
    np.testing.assert_allclose([odo.x, odo.y, odo.z], fix.position_ned, atol=1e-5)
    np.testing.assert_allclose([odo.vx, odo.vy, odo.vz], fix.velocity_body, atol=1e-6)
    diag = [odo.pose_covariance[i] for i in (0, 6, 11, 15, 18, 20)]
    np.testing.assert_allclose(diag[:3], np.array(NavFixSpec().position_noise_std_m) ** 2, rtol=1e-5)
    assert odo.pose_covariance[1] == 0.0


def test_hil_state_quaternion_units():
    truth = Truth(
        2.0,
        np.array([0.0, 0.0, 4.0]),
        euler_to_quat(0, 0, 0),
        np.array([0.5, 0, 0, 0, 0, 0]),
        np.array([0.0, 0.0, -G_STANDARD]),
    )
    from common.geo import DEFAULT_ORIGIN

    m = hil_state_quaternion_msg(truth, DEFAULT_ORIGIN)
    assert m.alt == -4000  # mm, altitude = -depth
    assert m.vx == 50  # cm/s north
    assert m.zacc == -1000  # mG
    assert m.lat == round(DEFAULT_ORIGIN.lat_deg * 1e7)


# ------------------------------------------------------------------------------------------ codec
def test_codec_counts_junk_crc_errors_and_unknown_ids_and_keeps_decoding():
    tx = MavCodec()
    good = tx.encode(controls_msg([0.1]))
    bad_crc = bytearray(tx.encode(controls_msg([0.2])))
    bad_crc[-1] ^= 0xFF
    ap = ardupilotmega.MAVLink(None, 1, 1)
    unknown = bytes(ardupilotmega.MAVLink_ahrs_message(0, 0, 0, 0, 0, 0, 0).pack(ap))  # id 163: not common
    junk = bytes(range(1, 40))
    rx = MavCodec()
    msgs = rx.decode(junk + good + bytes(bad_crc) + unknown + good)
    assert [m.get_type() for m in msgs] == ["HIL_ACTUATOR_CONTROLS", "HIL_ACTUATOR_CONTROLS"]
    assert rx.counters.bad_bytes >= len(junk) + len(bad_crc) - 1
    assert rx.counters.bad_frames >= 2
    assert rx.counters.unknown_messages == 1
    # random garbage never raises
    for seed in range(20):
        rx.decode(np.random.default_rng(seed).bytes(300) + os.urandom(10))


def test_parse_endpoint():
    assert parse_endpoint("tcp:4560").port == 4560
    e = parse_endpoint("udp:14560", host="127.0.0.1")
    assert (e.kind, e.host, e.port) == ("udp", "127.0.0.1", 14560)
    for bad in ("tcp", "serial:1", "tcp:x", "tcp:70000"):
        with pytest.raises(ValueError):
            parse_endpoint(bad)


# ------------------------------------------------------------------------------------------ lockstep flags
def test_lockstep_flags():
    assert ls.LOCKSTEP == 1 and ls.CAN_SENT == 2
    f = ls.make_flags(True, True)
    assert ls.is_lockstep(f) and ls.can_sent(f)
    assert not ls.can_sent(ls.make_flags(True, False))
    assert ls.answers_step(8000, 1, 8000) and not ls.answers_step(4000, 1, 8000)
    assert not ls.answers_step(8000, 0, 8000)
    assert ls.period_us(250.0) == 4000
    with pytest.raises(ValueError):
        ls.period_us(0.0)


# ------------------------------------------------------------------------------------------ core + loop
class FakePlant:
    """1-D stand-in: heave velocity integrates the sum of commands (no numba, deterministic)."""

    def __init__(self, n=2):
        self.n, self.c, self.z, self.w, self.reset_calls = n, np.zeros(n), 0.0, 0.0, 0

    def set_thruster_commands(self, c):
        self.c = np.asarray(c, float)

    def advance(self, dt):
        self.w += float(self.c.sum()) * dt
        self.z += self.w * dt

    def eta(self):
        return np.array([0.0, 0.0, self.z, 0.0, 0.0, 0.0])

    def nu(self):
        return np.array([0.0, 0.0, self.w, 0.0, 0.0, 0.0])

    def specific_force_body(self):
        return np.array([0.0, 0.0, -G_STANDARD])

    def thruster_forces(self):
        return self.c * 10.0

    def thruster_states(self):
        return self.c.copy()

    def reset(self):
        self.reset_calls += 1
        self.z = self.w = 0.0


class FakeHil:
    """Answers each HIL_SENSOR: first a stale lockstep answer, then the right one, controls = f(t)."""

    def __init__(self):
        self.sent, self._queue, self.connected, self.last_controls = [], [], True, None
        self.counters = HilCounters()

    def send_frame(self, frame, truth=None):
        if frame.imu is not None:
            self.sent.append(frame.t_us)
            t = frame.t_us
            c = np.array([0.5, 0.25]) if t < 40_000 else np.array([-1.0, 0.0])
            self._queue += [ActuatorControls(t - 4000, np.zeros(2), 1, 0), ActuatorControls(t, c, 1, 0)]
        return True

    def resend_sensor(self, frame):
        return True

    def poll(self, timeout_s=0.0):
        out, self._queue = self._queue[:1], self._queue[1:]
        return out, False


def test_lockstep_loop_steps_once_per_answer_and_counts_stale_answers():
    plant = FakePlant()
    core = SimulatorCore(plant, SensorSuite(seed=0), 2)
    hil = FakeHil()
    lines = []
    loop = SimulatorLoop(
        core, hil=hil, lockstep=True, actuators="mavlink", out=lines.append, status_every_s=0.02
    )
    loop.run(duration_s=0.1)
    assert core.t_us == 100_000
    # exactly one HIL_SENSOR per period, the first at one period (the first tick is not sent)
    assert hil.sent == list(range(4000, 100_000, 4000))
    assert loop.counters.lockstep_answers == 24
    assert loop.counters.lockstep_misses == 24  # the stale answer before each right one
    # commands followed the answers: 0 for the lead-in tick, +0.75 for 9 steps, then -1.0
    dt = 0.004
    w = 0.75 * dt * 9 - 1.0 * dt * 15
    assert plant.w == pytest.approx(w)
    assert any("lockstep_misses=24" in s for s in lines)


def test_core_rejects_nan_commands_into_zeros_and_wrong_length():
    plant = FakePlant()
    core = SimulatorCore(plant, SensorSuite(seed=0), 2)
    core.set_commands([float("nan"), 2.0])
    np.testing.assert_array_equal(plant.c, [0.0, 1.0])
    with pytest.raises(ValueError):
        core.set_commands([0.0, 0.0, 0.0])


def test_core_with_the_real_plant_at_rest():
    from vehicle_sim.physics.dynamics import Plant
    from vehicles.model import load_vehicle

    veh = load_vehicle("bluerov2-heavy")
    plant = Plant(veh)
    plant.reset(eta0=[0, 0, 2.0, 0, 0, 0])
    cfg = SensorConfig(imu=replace(SensorConfig().imu, accel_bias_rw=0.0))
    core = SimulatorCore(plant, SensorSuite(cfg, seed=1), len(veh.thrusters))
    acc = []
    for _ in range(50):
        frame, truth, _ = core.sense()
        acc.append(frame.imu.accel)
        np.testing.assert_allclose(truth.q_wxyz, plant.quaternion())
        core.set_commands(np.zeros(core.n))
        core.advance()
    assert core.t_us == 50 * 4000 and plant.t == pytest.approx(0.2)
    assert abs(np.mean(acc, axis=0)[2] + veh.g) < 0.05  # -g (slightly heavy vehicle sinks slowly)


def test_actuator_mux_auto_prefers_fresh_can():
    mux = ActuatorMux("auto", 2, timeout_s=0.5)
    mux.mavlink(np.array([0.1, 0.2]), now=0.0)
    np.testing.assert_array_equal(mux.select(np.array([0.9, 0.9]), now=0.1), [0.1, 0.2])  # no CAN yet
    mux.can_count(1, now=0.2)
    np.testing.assert_array_equal(mux.select(np.array([0.9, 0.9]), now=0.3), [0.9, 0.9])
    assert mux.source == "can"
    np.testing.assert_array_equal(mux.select(np.array([0.9, 0.9]), now=0.8), [0.0, 0.0])  # both stale
    with pytest.raises(ValueError):
        ActuatorMux("serial", 2)


def test_esc_telemetry_is_finite_and_monotone_in_force():
    tel = esc_telemetry(
        np.array([0.0, 10.0, 30.0, np.nan]),
        np.array([0.0, 0.5, 1.0, 0.0]),
        np.array([0.0, 0.5, 1.0, 0.0]),
        PowerModel(),
        np.full(4, 30.6),
    )
    rpm, volt, amp, temp, pct = map(np.array, zip(*tel))
    assert np.all(np.isfinite(np.concatenate([rpm, volt, amp, temp, pct])))
    assert amp[0] == 0.0 < amp[1] < amp[2]
    assert volt[0] < 16.0 and rpm[2] == PowerModel().rpm_max and pct[1] == 50.0


def test_send_frame_fast_path_bytes_equal_pymavlink_of_the_builders():
    """HilServer frames its messages with bridge.mavlink.hil_frames (through MavCodec): the bytes of a real
    core's frames equal pymavlink's encoding of the same builders' messages (every sensor type, truth, the
    leak probe)."""
    from common.geo import DEFAULT_ORIGIN
    from vehicle_sim.faces.px4_hil import (
        hil_gps_args,
        hil_gps_msg,
        hil_sensor_args,
        hil_sensor_msg,
        hil_state_quaternion_args,
        hil_state_quaternion_msg,
        leak_args,
        leak_msg,
        odometry_args,
        odometry_msg,
        scaled_pressure_args,
        scaled_pressure_msg,
    )
    from vehicle_sim.physics.dynamics import Plant
    from vehicle_sim.sensors.pressure import PressureSpec
    from vehicles.model import load_vehicle

    veh = load_vehicle("bluerov2-heavy")
    plant = Plant(veh)
    plant.reset(eta0=[1.0, -2.0, 0.0, 0.1, -0.05, 0.7])  # at the surface: GPS fixes too
    core = SimulatorCore(plant, SensorSuite(seed=3), len(veh.thrusters))
    fast, ref = MavCodec(1, 51), MavCodec(1, 51)
    seen, last_p, pspec = set(), None, PressureSpec()
    for k in range(600):
        frame, truth, _ = core.sense()
        pairs = [
            (
                hil_state_quaternion_args(truth, DEFAULT_ORIGIN),
                hil_state_quaternion_msg(truth, DEFAULT_ORIGIN),
            )
        ]
        pairs.append((leak_args(frame.t_us, k % 2 == 0), leak_msg(frame.t_us, k % 2 == 0)))
        if frame.navfix is not None:
            pairs.append((odometry_args(frame.navfix), odometry_msg(frame.navfix)))
        if frame.gps is not None:
            pairs.append((hil_gps_args(frame.gps, DEFAULT_ORIGIN), hil_gps_msg(frame.gps, DEFAULT_ORIGIN)))
        if frame.pressure is not None:
            last_p = frame.pressure
            pairs.append((scaled_pressure_args(frame.pressure), scaled_pressure_msg(frame.pressure)))
        if frame.imu is not None:
            fresh = frame.pressure is not None
            pairs.append(
                (
                    hil_sensor_args(frame.t_us, frame.imu, last_p, fresh, pspec),
                    hil_sensor_msg(frame.t_us, frame.imu, last_p, fresh, pspec),
                )
            )
        for args, msg in pairs:
            assert fast.encode_args(type(msg), args) == ref.encode(msg)
            seen.add(msg.get_type())
        core.set_commands(np.full(core.n, 0.3))
        core.advance()
    assert seen == {
        "HIL_STATE_QUATERNION",
        "NAMED_VALUE_INT",
        "ODOMETRY",
        "HIL_GPS",
        "SCALED_PRESSURE",
        "HIL_SENSOR",
    }


def test_validate_controls_equals_the_numpy_rule_on_random_inputs():
    """The plain-Python checks give what the numpy rule gives: NaN/inf anywhere -> non-finite, the first n
    beyond 1 + tolerance -> out-of-range, else the first n clipped to [-1, 1] as float64."""
    import random

    rng = random.Random(7)
    for _ in range(3000):
        v = [
            rng.choice([rng.uniform(-1.2, 1.2), 1.0 + 5e-7, -1.0 - 5e-7, np.nan, np.inf, 0.0])
            for _ in range(16)
        ]
        got, why = _validate(controls_msg(v), 8)
        raw = np.asarray(v, dtype=float)
        if not np.all(np.isfinite(raw)):
            assert (got, why) == (None, "non-finite")
        elif np.any(np.abs(raw[:8]) > 1.0 + 1e-6):
            assert (got, why) == (None, "out-of-range")
        else:
            assert why == "" and got.controls.dtype == np.float64
            np.testing.assert_array_equal(got.controls, np.clip(raw[:8], -1.0, 1.0))


def test_hil_sensor_of_the_server_equals_pymavlink_of_the_plain_function():
    """HilServer frames HIL_SENSOR in one compiled call, the pressure fields computed once per pressure
    sample; its bytes equal pymavlink's encoding of hil_sensor_args from the last sample (dropouts, the
    magnetometer's own rate, a new pressure spec)."""
    srv = HilServer(parse_endpoint("tcp:127.0.0.1:0"), 8, PressureSpec())
    ref = MavCodec(1, 51)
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
            srv._put_sensor(frame)
            assert srv._buf[: srv._pos].tobytes() == ref.encode(mavlink2.MAVLink_hil_sensor_message(*want))
            srv._pos = srv._held_count = 0
    finally:
        srv.close()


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
    ref, why = _validate(msg, 4)
    assert why == "" and ref.controls.tolist() == [0.5, -1.0, 0.0, 1.0]
    for form in (tuple(vals), np.array(vals), [1, -1, 0, 1] + [0] * 12):
        m = mavlink2.MAVLink_hil_actuator_controls_message(7, [0.0] * 16, 1, 0)
        m.controls = form
        got, why = _validate(m, 4)
        assert why == "" and got.controls.dtype == np.float64
        assert got.controls.tolist() == (
            [1.0, -1.0, 0.0, 1.0] if isinstance(form, list) else ref.controls.tolist()
        )
    m.controls = [0.0] * 15 + [float("nan")]
    assert _validate(m, 4) == (None, "non-finite")
    m.controls = [0.0, 1.01] + [0.0] * 14
    assert _validate(m, 4) == (None, "out-of-range")
    m.controls = [[0.0] * 16]
    assert _validate(m, 4) == (None, "non-finite")
