"""The vehicle file's PWM tables (vehicles.model: [pwm] defaults, a thruster's pwm = {...}): defaults,
overrides, and one-line errors for bad values."""

from __future__ import annotations

import copy

import pytest

from vehicles.files import VehicleFileError, read
from vehicles.model import PwmSpec, parse_vehicle


@pytest.fixture(scope="module")
def heavy():
    return read("bluerov2-heavy")[1]


def test_defaults_are_channel_index_plus_one(heavy):
    v = parse_vehicle(copy.deepcopy(heavy))
    assert [t.pwm.channel for t in v.thrusters] == list(range(1, 9))
    assert v.thrusters[0].pwm == PwmSpec(1, False, 1500, 400, 25)


def test_file_defaults_and_a_thruster_override(heavy):
    d = copy.deepcopy(heavy)
    d["pwm"] = {"deadband_us": 40, "range_us": 500}
    d["thrusters"][2]["pwm"] = {"channel": 11, "reversed": True}
    v = parse_vehicle(d)
    assert v.thrusters[0].pwm == PwmSpec(1, False, 1500, 500, 40)
    assert v.thrusters[2].pwm == PwmSpec(11, True, 1500, 500, 40)


@pytest.mark.parametrize(
    "edit,words",
    [
        (lambda d: d["thrusters"][0].update(pwm={"channel": 19}), "channel must be an integer in 1..18"),
        (lambda d: d["thrusters"][0].update(pwm={"channel": 2}), "pwm channels must be unique"),
        (lambda d: d["thrusters"][0].update(pwm={"reversed": "yes"}), "pwm.reversed must be true or false"),
        (lambda d: d["thrusters"][0].update(pwm={"colour": 1}), "unknown keys ['colour']"),
        (lambda d: d.update(pwm={"deadband_us": 400}), "deadband_us must be an integer in 0..399"),
        (lambda d: d.update(pwm={"channel": 1}), "[pwm] must be a table of defaults"),
    ],
)
def test_bad_tables_are_one_line_errors(heavy, edit, words):
    d = copy.deepcopy(heavy)
    edit(d)
    with pytest.raises(VehicleFileError) as e:
        parse_vehicle(d)
    assert words in str(e.value) and "\n" not in str(e.value)
