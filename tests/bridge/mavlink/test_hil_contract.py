"""The HIL link contract: the field groups are the autopilot's literals, the lockstep helpers' truth table."""

from __future__ import annotations

import pytest

from bridge.mavlink import hil_contract as hc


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
