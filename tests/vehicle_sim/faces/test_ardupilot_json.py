"""ArduPilot JSON physics interface: codec, pwm mapping, plant physics, and the plain rules (lockstep
tracking, pwm checks and commands, the command mux, the per-datagram server) of
tests/vehicle_sim/json_physics/general_path.py, the reference json_physics's compiled frame is proven
against."""

from __future__ import annotations

import json
import socket
import struct

import numpy as np
import pytest

from tests.vehicle_sim.json_physics.general_path import (
    CommandMux,
    FrameTracker,
    GeneralJsonServer,
    GeneralPhysics,
    PacketError,
    decode_servo,
    pwm_check,
    pwm_commands,
)
from vehicle_sim.faces.ardupilot_json import (
    MAGIC_16,
    MAGIC_32,
    JsonState,
    MotorMap,
    PwmMapping,
    decode_state,
    encode_servo,
    encode_state,
    euler_zyx,
)
from vehicle_sim.json_physics.server import auto_physics_rate, parse_motors
from vehicles.model import load_vehicle


@pytest.fixture(scope="module")
def heavy():
    return load_vehicle("bluerov2-heavy")


# --------------------------------------------------------------------------------------------- codec
@pytest.mark.parametrize("n, magic, length", [(16, MAGIC_16, 40), (32, MAGIC_32, 72)])
def test_servo_roundtrip(n, magic, length):
    pwm = [1000 + 7 * i for i in range(n)]
    data = encode_servo(400, 123456789, pwm)
    assert len(data) == length
    assert struct.unpack_from("<H", data)[0] == magic
    pkt = decode_servo(data)
    assert (pkt.frame_rate, pkt.frame_count, pkt.pwm) == (400, 123456789, tuple(pwm))
    assert pkt.dt_s == pytest.approx(1 / 400)


@pytest.mark.parametrize(
    "data, reason",
    [
        (b"\x1a\x48", "short"),
        (struct.pack("<HHI", 1234, 400, 1) + bytes(32), "magic"),
        (encode_servo(400, 1, [1500] * 16)[:-2], "length"),
        (encode_servo(400, 1, [1500] * 16) + b"\x00", "length"),
        (encode_servo(0, 1, [1500] * 16), "frame_rate"),
    ],
)
def test_bad_servo_packets(data, reason):
    with pytest.raises(PacketError) as e:
        decode_servo(data)
    assert e.value.reason == reason


def _state(**kw) -> JsonState:
    base = dict(
        timestamp=1.25,
        gyro=np.array([0.1, -0.2, 0.3]),
        accel_body=np.array([0.0, 0.0, -9.8]),
        position=np.array([1.0, 2.0, 3.0]),
        velocity=np.array([0.5, 0.0, -0.1]),
        quaternion=np.array([1.0, 0.0, 0.0, 0.0]),
    )
    base.update(kw)
    return JsonState(**base)


def test_state_is_newline_framed_json_with_the_mandatory_fields():
    data = encode_state(_state())
    assert data.startswith(b"\n") and data.endswith(b"\n") and data.count(b"\n") == 2
    obj = json.loads(data)
    assert set(obj) == {"timestamp", "imu", "position", "velocity", "quaternion", "attitude"}
    assert obj["imu"]["gyro"] == [0.1, -0.2, 0.3]
    back = decode_state(data)
    assert back.timestamp == 1.25 and np.allclose(back.position, [1, 2, 3])


def test_attitude_matches_the_plant_euler_angles():
    from common.frames import euler_to_quat, unit_quat_to_euler

    for ang in ([0.1, -0.4, 2.5], [-3.0, 1.2, -0.2], [0.0, 0.0, -3.1]):
        q = euler_to_quat(*ang)
        assert np.allclose(euler_zyx(q), unit_quat_to_euler(q), atol=1e-9)
        assert np.allclose(euler_zyx(q), ang, atol=1e-9)
    obj = json.loads(encode_state(_state(quaternion=euler_to_quat(0.2, 0.1, -1.0))))
    assert np.allclose(obj["attitude"], [0.2, 0.1, -1.0])


def test_state_refuses_nan():
    with pytest.raises(ValueError):
        encode_state(_state(position=np.array([0.0, np.nan, 0.0])))
    with pytest.raises(ValueError):
        encode_state(_state(quaternion=np.array([1.0, 0.0, 0.0])))


# --------------------------------------------------------------------------------------------- lockstep
def test_frame_tracker():
    ft = FrameTracker()
    assert [ft.classify(c) for c in (5, 6, 6, 9, 2, 3)] == ["new", "new", "repeat", "new", "restart", "new"]
    assert ft.lost_frames == 2


# --------------------------------------------------------------------------------------------- pwm
def test_pwm_mapping_scaling_and_no_pulse():
    m = PwmMapping([MotorMap(1, 1, 0, 1), MotorMap(2, 3, 2, -1)], n_thrusters=3)
    pwm = [1900, 0, 1300] + [0] * 13
    assert np.allclose(pwm_commands(m, pwm), [1.0, 0.0, 0.5])  # motor 2 reversed, thruster 1 unmapped
    assert np.allclose(pwm_commands(m, [2100, 1500, 1500] + [0] * 13), [1.0, 0.0, 0.0])  # clipped
    assert m.no_pulse == 0
    assert np.allclose(pwm_commands(m, [0, 1500, 1700] + [0] * 13), [0.0, 0.0, -0.5])
    assert m.no_pulse == 1
    pwm_check(m, [0] * 16)  # 0 = no pulse (outputs not initialised) is allowed
    with pytest.raises(PacketError) as e:
        pwm_check(m, [65535, 1500, 1500] + [0] * 13)
    assert e.value.reason == "pwm"
    pwm_check(m, [1500, 65535, 1500] + [0] * 13)  # unmapped channel: not our business


def test_pwm_mapping_rejects_bad_maps():
    with pytest.raises(ValueError):
        PwmMapping([MotorMap(1, 1, 0, 1), MotorMap(2, 1, 1, 1)], 2)  # servo used twice
    with pytest.raises(ValueError):
        PwmMapping([MotorMap(1, 1, 5, 1)], 2)  # thruster out of range
    with pytest.raises(ValueError):
        PwmMapping([MotorMap(1, 1, 0, 0)], 2)  # direction 0


def test_heavy_mapping_follows_ardusub_vectored_6dof_factors(heavy):
    """Every non-zero AP_Motors6DOF factor (roll, pitch, yaw, throttle, forward, lateral) of motor k has
    the sign of the wrench its thruster makes for a positive output (throttle up = -Z in FRD)."""
    m = PwmMapping.from_vehicle(heavy)
    assert heavy.ardusub["frame"] == "VECTORED_6DOF" and len(m.motors) == 8
    factors = np.asarray(heavy.ardusub["factors"], dtype=float)
    b = heavy.b_matrix
    for mm in m.motors:
        col = b[:, mm.thruster] * mm.direction
        wrench = np.array([col[3], col[4], col[5], -col[2], col[0], col[1]])
        f = factors[mm.motor - 1]
        nz = f != 0
        assert np.all(np.sign(wrench[nz]) == np.sign(f[nz])), (mm, wrench, f)


def test_heavy_vertical_pwm_dives(heavy):
    m = PwmMapping.from_vehicle(heavy)
    c = pwm_commands(m, [1500] * 4 + [1600] * 4 + [0] * 8)
    assert np.allclose(c[:4], 0) and np.allclose(c[4:], 0.25)
    assert (heavy.b_matrix @ np.where(c > 0, 1.0, 0.0))[2] > 0  # +Z body = down


# --------------------------------------------------------------------------------------------- physics
def test_auto_physics_rate():
    assert auto_physics_rate(400) == 1200
    assert auto_physics_rate(1000) == 1000
    assert auto_physics_rate(250) == 1000
    assert auto_physics_rate(2000) == 2000
    with pytest.raises(ValueError):
        auto_physics_rate(0)


def _run(ph: GeneralPhysics, pwm, frames: int, rate: int = 400) -> JsonState:
    for _ in range(frames):
        ph.step(pwm, 1.0 / rate)
    return ph.state()


def test_plant_physics_dives_on_1600_and_resets(heavy):
    ph = GeneralPhysics(heavy, PwmMapping.from_vehicle(heavy))
    ph.warm_up()
    neutral = _run(ph, [1500] * 16, 400)
    assert neutral.timestamp == pytest.approx(1.0, abs=1e-9)
    ph.reset()
    dive = _run(ph, [1500] * 4 + [1600] * 4 + [1500] * 8, 400)
    assert dive.timestamp == pytest.approx(1.0, abs=1e-9)
    assert dive.position[2] > neutral.position[2] + 0.05
    assert dive.velocity[2] > 0.05
    assert np.allclose(dive.gyro, 0, atol=1e-6) and np.allclose(dive.position[:2], 0, atol=1e-6)
    assert dive.accel_body[2] == pytest.approx(-heavy.g, abs=1.0)
    ph.reset()
    s = ph.state()
    assert s.timestamp == 0.0 and np.allclose(s.position, 0) and np.allclose(s.velocity, 0)
    up = _run(ph, [1500] * 4 + [1400] * 4 + [1500] * 8, 400)
    assert up.position[2] < -0.05


def test_command_mux_takes_fresh_can_for_its_thrusters_only():
    mux = CommandMux(4, can_thrusters=(2, 3), timeout_s=0.5)
    pwm = np.array([0.1, 0.2, 0.3, 0.4])
    can = np.array([-0.9, 0.9])
    assert np.allclose(mux.select(pwm, can, 0.0), pwm)  # no RawCommand seen yet
    mux.can_count(1, 1.0)
    assert np.allclose(mux.select(pwm, can, 1.2), [0.1, 0.2, -0.9, 0.9])
    assert mux.source == ["pwm", "pwm", "can", "can"]
    assert np.allclose(mux.select(pwm, can, 1.6), pwm)  # stale: back to pwm
    with pytest.raises(ValueError):
        CommandMux(2, can_thrusters=(2,))


def test_parse_motors():
    assert parse_motors("1-3,6", 8) == [1, 2, 3, 6]
    assert parse_motors("all", 3) == [1, 2, 3]
    assert parse_motors("none", 3) == []
    for bad in ("0-2", "1,1", "x", "9"):
        with pytest.raises(ValueError):
            parse_motors(bad, 8)


# --------------------------------------------------------------------------------------------- server
class FakePhysics:
    def __init__(self) -> None:
        self.t = 0.0
        self.resets = 0
        self.last_pwm = None

    def reset(self) -> None:
        self.t = 0.0
        self.resets += 1

    def step(self, pwm, dt_s: float) -> None:
        self.t += dt_s
        self.last_pwm = tuple(pwm)

    def state(self) -> JsonState:
        return _state(timestamp=self.t)


@pytest.fixture
def served():
    phys = FakePhysics()
    srv = GeneralJsonServer(
        phys, "127.0.0.1", 0, check=lambda pwm: pwm_check(PwmMapping([MotorMap(1, 1, 0, 1)], 1), pwm)
    )
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.bind(("127.0.0.1", 0))
    cli.settimeout(2.0)
    yield phys, srv, cli
    cli.close()
    srv.close()


def _exchange(srv, cli, data: bytes) -> bytes | None:
    cli.sendto(data, srv.address)
    srv.poll(1.0)
    cli.settimeout(0.2)
    try:
        return cli.recv(4096)
    except TimeoutError:
        return None


def test_server_lockstep_resend_restart_and_bad_packets(served):
    phys, srv, cli = served
    r1 = _exchange(srv, cli, encode_servo(400, 10, [1500] * 16))
    r2 = _exchange(srv, cli, encode_servo(400, 11, [1600] * 16))
    assert decode_state(r2).timestamp == pytest.approx(2 / 400)
    assert _exchange(srv, cli, encode_servo(400, 11, [1700] * 16)) == r2  # resend: same state, no step
    assert phys.t == pytest.approx(2 / 400) and phys.last_pwm[0] == 1600
    assert r1 != r2
    for bad in (
        b"\x00" * 3,
        struct.pack("<HHI", 999, 400, 12) + bytes(32),
        encode_servo(400, 12, [65535] * 16),
    ):
        assert _exchange(srv, cli, bad) is None
    assert srv.counters["bad_short"] == 1 and srv.counters["bad_magic"] == 1 and srv.counters["bad_pwm"] == 1
    assert phys.t == pytest.approx(2 / 400)
    r = _exchange(srv, cli, encode_servo(400, 0, [1500] * 16))  # SITL restarted
    assert phys.resets == 1 and decode_state(r).timestamp == pytest.approx(1 / 400)
    assert srv.counters["frames"] == 3 and srv.counters["repeats"] == 1 and srv.counters["restarts"] == 1
    assert srv.bad_packets == 3


def test_server_survives_a_physics_error(served):
    phys, srv, cli = served

    def boom(pwm, dt_s):
        raise ValueError("diverged")

    phys.step = boom
    r = _exchange(srv, cli, encode_servo(400, 1, [1500] * 16))
    assert r is not None and decode_state(r).timestamp == 0.0
    assert srv.counters["physics_errors"] == 1 and phys.resets == 1


def test_server_takes_32_channel_packets(served):
    phys, srv, cli = served
    r = _exchange(srv, cli, encode_servo(1000, 1, [1550] * 32))
    assert r is not None and decode_state(r).timestamp == pytest.approx(1e-3)
    assert len(phys.last_pwm) == 32


def test_plant_physics_odd_frame_rate_keeps_exact_time(heavy):
    ph = GeneralPhysics(heavy, PwmMapping.from_vehicle(heavy))
    s = _run(ph, [1500] * 16, 333, rate=333)  # physics at 4 x 333 Hz: whole substeps
    assert ph.plant.physics_rate_hz == pytest.approx(1332)
    assert s.timestamp == pytest.approx(1.0, abs=1e-9)
