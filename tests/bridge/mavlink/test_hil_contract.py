"""The HIL link contract: the field groups are the autopilot's literals, the lockstep helpers' truth table,
and
what the link does to values is what a pymavlink round trip does (and, for the compiled ones, numpy's
cast)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from bridge.mavlink import hil_contract as hc
from tests.bits import SPECIAL_F32 as SPECIAL
from tests.bits import f32_oracle, same_bytes


def test_field_groups_are_the_hil_sensor_updated_bits():
    assert hc.ACCEL_BITS == 0b111
    assert hc.GYRO_BITS == 0b111000
    assert hc.MAG_BITS == 0b111000000
    assert hc.IMU_BITS == 0b111111
    assert hc.ABS_PRESSURE_BIT == 1 << 9
    assert hc.BARO_BITS == (1 << 9) | (1 << 11) | (1 << 12)


def test_message_sets():
    assert hc.TRUTH in hc.SIM_TO_AUTOPILOT and hc.TRUTH not in hc.SENSOR_MESSAGES
    assert "HIL_ACTUATOR_CONTROLS" in hc.AUTOPILOT_TO_SIM
    assert not hc.SIM_TO_AUTOPILOT & hc.AUTOPILOT_TO_SIM


def test_lockstep_flags():
    assert hc.make_flags() == hc.LOCKSTEP
    assert hc.make_flags(True, True) == hc.LOCKSTEP | hc.CAN_SENT
    assert hc.make_flags(False, False) == 0
    assert hc.is_lockstep(3) and not hc.is_lockstep(2)
    assert hc.can_sent(2) and not hc.can_sent(1)
    assert hc.answers_step(4000, 1, 4000) and not hc.answers_step(4000, 0, 4000)
    assert not hc.answers_step(4000, 1, 8000)


def test_period_us():
    assert hc.period_us(250.0) == hc.DEFAULT_PERIOD_US
    for bad in (0.0, -1.0, float("inf"), float("nan"), 3e6):
        with pytest.raises(ValueError):
            hc.period_us(bad)


def _roundtrip(msg):
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    enc.WIRE_PROTOCOL_VERSION = "2.0"
    return mav.MAVLink(None).decode(bytearray(msg.pack(enc)))


def test_f32_on_wire_is_numpys_float32_cast():
    rng = np.random.default_rng(2)
    for scale in (1e-42, 1e-8, 1.0, 1e4, 1e38, 1e39):
        a = rng.standard_normal(2000) * scale
        a[:7] = SPECIAL[:7]
        out = np.empty_like(a)
        hc.f32_on_wire(a, out)
        assert same_bytes(out, f32_oracle(a))


def test_imu_on_wire_rounds_each_vector_like_numpys_cast():
    rng = np.random.default_rng(5)
    rows = [rng.standard_normal(9) * s for s in (1e-40, 1e-3, 1.0, 9.81, 1e5, 1e38, 1e39)]
    rows += [
        np.array(SPECIAL[k : k + 9] + [0.5] * (9 - len(SPECIAL[k : k + 9]))) for k in range(len(SPECIAL))
    ]
    for v in rows:
        out = np.full(9, 7.0)
        hc.imu_on_wire(v[0:3].copy(), v[3:6].copy(), v[6:9].copy(), out)
        assert same_bytes(out, f32_oracle(v))


def test_the_wire_values_are_a_pymavlink_round_trip():
    rng = np.random.default_rng(11)
    for _ in range(200):
        acc, gyr, mag = rng.normal(0, 9.81, 3), rng.normal(0, 1, 3), rng.normal(0, 0.5, 3)
        pa = float(rng.uniform(9e4, 4e5))
        got = _roundtrip(
            mav.MAVLink_hil_sensor_message(1, *acc, *gyr, *mag, pa / 100.0, 0, 0, 20.0, 0x1FFF, 0)
        )
        out = np.empty(9)
        hc.imu_on_wire(acc, gyr, mag, out)
        wire = [got.xacc, got.yacc, got.zacc, got.xgyro, got.ygyro, got.zgyro, got.xmag, got.ymag, got.zmag]
        assert out.tolist() == wire
        assert hc.pressure_on_wire(pa) == float(got.abs_pressure) * 100.0  # the autopilot's hPa -> Pa
        lat, lon, alt = float(rng.uniform(-80, 80)), float(rng.uniform(-179, 179)), float(rng.uniform(-50, 5))
        g = _roundtrip(
            mav.MAVLink_hil_gps_message(
                1, 3, round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0), 100, 100, 0, 0, 0, 0, 0, 10
            )
        )
        assert hc.gps_on_wire(lat, lon, alt) == (g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3)  # hil_source's


def test_truth_rate_request_reads_set_message_interval_and_refuses_hostile_fields():
    """PX4 asks for HIL_STATE_QUATERNION at 200 Hz on connecting; a fuzzed COMMAND_LONG with NaN or inf in
    its params (a simulator crash once: round(inf)) asks for nothing."""
    smi, hsq, truth_rate_request = hc.SET_MESSAGE_INTERVAL, hc.HIL_STATE_QUATERNION_ID, hc.truth_rate_request
    assert truth_rate_request(smi, hsq, 5000.0) == 200.0
    assert truth_rate_request(smi, hsq, -1.0) == 0.0
    assert truth_rate_request(smi, hsq, 0.0) is None
    assert truth_rate_request(smi, 30.0, 5000.0) is None
    for bad in (math.inf, -math.inf, math.nan):
        assert truth_rate_request(smi, bad, 5000.0) is None
        assert truth_rate_request(smi, hsq, bad) is None
