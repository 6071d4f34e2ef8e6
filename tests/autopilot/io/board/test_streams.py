"""StreamMonitor (autopilot.io.board.streams): achieved rates, pre-arm's lines, re-requests of slow streams
and the REQUEST_DATA_STREAM fallback of an old ArduSub."""

from __future__ import annotations

import pytest

from autopilot.io.board.profiles import profile
from autopilot.io.board.streams import StreamMonitor


def _feed(mon, name, hz, t0, t1):
    n = round((t1 - t0) * hz)
    for k in range(n):
        mon.arrived(name, t0 + k / hz)


def test_rates_and_what_pre_arm_says():
    mon = StreamMonitor(profile("ardusub"))
    _feed(mon, "SCALED_IMU2", 50.0, 0.0, 4.0)
    _feed(mon, "SCALED_PRESSURE2", 3.0, 0.0, 4.0)
    assert mon.rate("SCALED_IMU2", 4.0) == pytest.approx(50.0, abs=0.6)
    assert mon.problems(4.0) == ["board: SCALED_PRESSURE2 at 3.0 Hz (need >= 10 Hz)"]
    assert mon.problems(10.0) == [
        "board: SCALED_IMU2 at 0.0 Hz (need >= 25 Hz)",
        "board: SCALED_PRESSURE2 at 0.0 Hz (need >= 10 Hz)",
    ]
    assert StreamMonitor(profile("px4")).problems(0.0) == [
        "board: no HIGHRES_IMU (requested 50 Hz)",
        "board: no SCALED_PRESSURE (requested 20 Hz)",
    ]


def test_requests_first_all_then_only_the_slow_ones_every_2_s():
    mon = StreamMonitor(profile("ardusub"))
    first, groups = mon.due(0.0)
    assert {s.name for s in first} == {"SCALED_IMU2", "SCALED_PRESSURE2", "ATTITUDE", "SYSTEM_TIME",
                                       "SCALED_PRESSURE"} and groups == []  # fmt: skip
    assert mon.due(1.0) == ([], [])
    _feed(mon, "SCALED_IMU2", 50.0, 0.0, 2.5)
    again, _ = mon.due(2.5)
    assert [s.name for s in again] == ["SCALED_PRESSURE2"]  # the IMU arrives; ATTITUDE has no minimum
    mon.restart()
    assert len(mon.due(3.0)[0]) == 5


def test_old_ardusub_gets_the_data_stream_groups_after_3_s():
    mon = StreamMonitor(profile("ardusub"))
    mon.due(0.0)
    mon.on_ack(3)  # MAV_RESULT_UNSUPPORTED
    assert mon.due(2.0)[1] == []
    _, groups = mon.due(3.0)
    assert groups == [(1, 50.0), (10, 10.0), (12, 1.0)]
    accepted = StreamMonitor(profile("ardusub"))
    accepted.due(0.0)
    accepted.on_ack(0)
    assert accepted.due(3.0)[1] == []  # it takes SET_MESSAGE_INTERVAL: no groups


def test_profile_options_are_checked():
    assert profile("ardusub", imu="SCALED_IMU3", baro=1).by_name()["SCALED_PRESSURE"].role == "pressure"
    for bad in (lambda: profile("inav"), lambda: profile("ardusub", imu="HIGHRES_IMU"),
                lambda: profile("ardusub", baro=4), lambda: profile("px4", imu="SCALED_IMU2")):  # fmt: skip
        with pytest.raises(ValueError):
            bad()
