"""DvlFusion (autopilot.io.board.dvl): position estimates with the freshest velocity, dead reckoning of
deltas and speeds when no position comes, confidence and attitude gates, altitude."""

from __future__ import annotations

import numpy as np
import pytest

from autopilot.io.board.decode import DvlDelta, DvlPosition, DvlSpeed, Range
from autopilot.io.board.dvl import DvlFusion
from common.frames import euler_to_quat

EAST = euler_to_quat(0.0, 0.0, np.pi / 2)


def test_a_position_estimate_carries_the_freshest_velocity():
    f = DvlFusion()
    assert (
        f.feed(DvlDelta(1.0, 0.1, np.array([0.02, 0.0, 0.0]), 100.0)) == []
    )  # no attitude yet: not reckoned
    (fix,) = f.feed(DvlPosition(1.05, np.array([1.0, 2.0, 3.0]), EAST))
    assert fix.vel_body == pytest.approx([0.2, 0, 0]) and fix.pos_ned == pytest.approx([1, 2, 3])
    assert fix.quat == pytest.approx(list(EAST))
    # a float64 array of its own (the estimator's one-call path takes no list; the record's q may be reused)
    assert isinstance(fix.quat, np.ndarray) and fix.quat.dtype == np.float64 and fix.quat is not EAST
    (fix,) = f.feed(DvlPosition(2.0, np.array([1.0, 2.0, 3.0]), None))
    assert fix.vel_body is None and fix.quat is None  # the velocity is 1 s old


def test_deltas_are_dead_reckoned_with_the_board_attitude_and_the_pressure_depth():
    f = DvlFusion(depth_of=lambda: 4.2)
    f.set_attitude(EAST)
    fixes = []
    for k in range(10):  # 1 m forward = east, in 10 steps
        fixes += f.feed(DvlDelta(0.1 * k, 0.1, np.array([0.1, 0.0, 0.05]), 100.0))
    assert len(fixes) == 10
    assert fixes[-1].pos_ned == pytest.approx([0.0, 1.0, 4.2], abs=1e-9)  # depth from the pressure sensor
    assert fixes[-1].vel_body == pytest.approx([1.0, 0.0, 0.5])


def test_low_confidence_is_dropped_and_speeds_integrate_over_their_spacing():
    f = DvlFusion()
    f.set_attitude(np.array([1.0, 0, 0, 0]))
    assert f.feed(DvlDelta(0.0, 0.1, np.array([0.1, 0, 0]), 0.0)) == [] and f.rejected == 1
    assert f.feed(DvlSpeed(1.0, np.array([0.5, 0.0, 0.0]))) == []  # the first only starts the integration
    (fix,) = f.feed(DvlSpeed(1.2, np.array([0.5, 0.0, 0.0])))
    assert fix.pos_ned == pytest.approx([0.1, 0, 0])
    assert f.feed(DvlSpeed(5.0, np.array([0.5, 0.0, 0.0]))) == []  # after a gap: restart, no jump


def test_altitude_from_a_down_looking_range_only():
    f = DvlFusion()
    f.feed(Range(0.0, 7.5, 0))  # forward-looking
    assert f.altitude_m is None
    f.feed(Range(0.0, 7.5, 25))
    assert f.altitude_m == 7.5
