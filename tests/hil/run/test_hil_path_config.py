"""hil.run.hil_path's lockstep setting: the autopilot answers exactly the ticks hil.run.scenario_sim waits
on."""

import dataclasses

from hil.run.hil_path import _control_every
from hil.scenarios.model import load_scenario


def test_control_every_is_imu_ticks_per_control_step():
    sc = load_scenario("bluerov2-square")  # 250 Hz IMU (vehicle file), 50 Hz control
    assert sc.loop_rate_hz == 50.0
    assert _control_every(sc) == 5
    assert _control_every(dataclasses.replace(sc, loop_rate_hz=125.0)) == 2


def test_control_period_off_the_imu_grid_answers_every_tick():
    sc = load_scenario("bluerov2-square")
    assert _control_every(dataclasses.replace(sc, loop_rate_hz=60.0)) == 1  # 16667 us is no multiple of 4000
