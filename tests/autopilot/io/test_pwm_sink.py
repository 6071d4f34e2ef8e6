"""PWM through the board (autopilot.io.pwm_sink, vehicles.model.PwmSpec): pulses with dead-band and reversal,
their inverse on the ESC's side, the RC_CHANNELS_OVERRIDE channel layout and the DO_SET_ACTUATOR sets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.io.pwm_sink import actuator_sets, override_channels
from vehicles.model import PwmSpec


def test_pulses_jump_the_dead_band_and_reverse():
    s = PwmSpec(1)
    assert s.pulse_us(0.0) == 1500 and s.pulse_us(math.nan) == 1500
    assert s.pulse_us(1.0) == 1900 and s.pulse_us(-1.0) == 1100 and s.pulse_us(5.0) == 1900
    assert s.pulse_us(1e-4) == 1525 and s.pulse_us(-1e-4) == 1475  # just past the +-25 us dead-band
    assert s.pulse_us(0.5) == round(1500 + 25 + 0.5 * 375)  # 1712.5: round half to even
    r = PwmSpec(2, reversed=True)
    assert r.pulse_us(0.5) == 3000 - s.pulse_us(0.5)


def test_the_esc_side_inverts_the_pulse_to_within_one_microsecond():
    for spec in (PwmSpec(1), PwmSpec(3, reversed=True), PwmSpec(4, deadband_us=0, range_us=500)):
        c = np.linspace(-1, 1, 81)
        back = np.array([spec.command(spec.pulse_us(x)) for x in c])
        assert back == pytest.approx(c, abs=1.0 / (spec.range_us - spec.deadband_us))
        assert spec.command(spec.neutral_us + spec.deadband_us) == 0.0


def test_override_channels_touch_only_the_thrusters():
    specs = [PwmSpec(1), PwmSpec(2, reversed=True), PwmSpec(9)]
    ch = override_channels(specs, [0.0, 1.0, -1.0])
    assert ch[:3] == [1500, 1100, 65535] and ch[8] == 1100
    assert ch[3:8] == [65535] * 5 and ch[9:] == [0] * 9  # "ignore" on the others (1-8: 65535, 9-18: 0)


def test_actuator_sets_of_six():
    specs = [PwmSpec(k) for k in range(1, 9)]
    sets = actuator_sets(specs, [1.0] * 8)
    assert sorted(sets) == [0, 1]
    assert sets[0] == pytest.approx([1.0] * 6) and sets[1][:2] == pytest.approx([1.0, 1.0])
    assert all(math.isnan(v) for v in sets[1][2:])
