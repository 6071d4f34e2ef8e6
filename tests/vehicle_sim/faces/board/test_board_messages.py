"""The board's wire, both ends: vehicle_sim.faces.board.messages builds each message from SI samples, the
autopilot's decoders (autopilot.io.board.decode) read them back, through a real MAVLink 2 pack and parse;
the values come back within the wire's resolution (1 mG, 1 mrad/s, 1 mgauss, float32)."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm

from autopilot.io.board import decode as d
from autopilot.io.board.profiles import profile
from autopilot.io.samples import ImuSample, NavFixSample, PressureSample
from common.frames import euler_to_quat
from vehicle_sim.faces.board import messages as m


def _wire(msg):
    tx, rx = apm.MAVLink(None, 1, 1), apm.MAVLink(None, 255, 0)
    out = rx.parse_buffer(bytes(msg.pack(tx)))
    assert len(out) == 1
    return out[0]


ACC, GYR, MAG = np.array([0.31, -0.2, -9.79]), np.array([0.011, -0.0203, 0.5]), np.array([0.13, 0.01, 0.47])


def test_scaled_imu2_mg_mrad_mgauss():
    msg = _wire(m.scaled_imu_msg(apm.MAVLink_scaled_imu2_message, 12.3456, ACC, GYR, MAG))
    assert d.stamp_ms(msg) == pytest.approx(12.345)
    (s,) = d.scaled_imu(msg, 7.0)
    assert isinstance(s, ImuSample) and s.t == 7.0
    assert s.accel == pytest.approx(ACC, abs=0.5 * 9.80665e-3)
    assert s.gyro == pytest.approx(GYR, abs=0.5e-3)
    assert s.mag == pytest.approx(MAG, abs=0.5e-3)


def test_highres_imu_is_si():
    (s,) = d.highres_imu(_wire(m.highres_imu_msg(3.0, ACC, GYR, MAG, True)), 1.0)
    assert s.accel == pytest.approx(ACC, rel=1e-6) and s.mag == pytest.approx(MAG, rel=1e-6)
    (s,) = d.highres_imu(_wire(m.highres_imu_msg(3.0, ACC, GYR, MAG, False)), 1.0)
    assert s.mag is None


def test_pressure_hpa():
    msg = _wire(m.scaled_pressure_msg(apm.MAVLink_scaled_pressure2_message, 1.0, 125432.5, 11.0))
    (s,) = d.water_pressure(msg, 2.0)
    assert isinstance(s, PressureSample) and s.pressure_pa == pytest.approx(125432.5, rel=1e-6)


def test_attitude_both_forms():
    q = euler_to_quat(0.1, -0.2, 2.5)
    (a,) = d.attitude_euler(_wire(m.attitude_msg(1.0, q, [0.0, 0.0, 0.1])), 1.0)
    (b,) = d.attitude_quaternion(_wire(m.attitude_quaternion_msg(1.0, q, [0.0, 0.0, 0.1])), 1.0)
    for r in (a, b):
        assert abs(float(np.dot(r.q, q))) == pytest.approx(1.0, abs=1e-6)


def test_odometry_body_velocity_and_a_ned_one_rotated():
    q = euler_to_quat(0.0, 0.0, np.pi / 2)  # facing east
    msg = _wire(m.odometry_msg(5.0, [1.0, 2.0, 3.0], q, [0.5, 0.0, 0.0], [0.0, 0.0, 0.0]))
    (fix,) = d.odometry(msg, 4.0)
    assert isinstance(fix, NavFixSample) and fix.pos_ned == pytest.approx([1, 2, 3])
    assert fix.vel_body == pytest.approx([0.5, 0, 0], abs=1e-6)
    msg.child_frame_id = d.MAV_FRAME_LOCAL_NED
    msg.vx, msg.vy = 0.0, 0.5  # moving east in NED = forward in the body
    (fix,) = d.odometry(msg, 4.0)
    assert fix.vel_body == pytest.approx([0.5, 0, 0], abs=1e-6)


def test_dvl_messages_as_the_water_linked_driver_sends_them():
    vpd = _wire(m.vision_position_delta_msg(0.1, [0.05, -0.01, 0.0], 100.0))
    assert vpd.time_usec == 0 and profile("ardusub") and d.stamp_us(vpd) is None
    (rec,) = d.vision_position_delta(vpd, 1.0)
    assert rec.dt_s == pytest.approx(0.1) and rec.dpos_body == pytest.approx([0.05, -0.01, 0.0])
    q = euler_to_quat(0.0, 0.05, 1.0)
    (pos,) = d.global_vision_position(_wire(m.global_vision_position_msg(1001.5, [3.0, 4.0, 5.0], q)), 1.0)
    assert pos.pos_ned == pytest.approx([3, 4, 5]) and abs(float(np.dot(pos.q, q))) == pytest.approx(
        1, abs=1e-6
    )
    (rng,) = d.distance_sensor(_wire(m.distance_sensor_msg(12.346)), 1.0)
    assert rng.distance_m == pytest.approx(12.35) and rng.orientation == d.SENSOR_ROTATION_DOWN
    (spd,) = d.vision_speed(_wire(m.vision_speed_msg(3.0, [0.2, 0.1, 0.0])), 1.0)
    assert spd.vel_body == pytest.approx([0.2, 0.1, 0.0])


def test_raw_imu_only_from_an_ardupilot_board():
    assert d.imu_scale_known("RAW_IMU", 3) and not d.imu_scale_known("RAW_IMU", 12)
    assert d.imu_scale_known("SCALED_IMU2", None)
