"""DISTANCE_SENSOR as autopilot.io.board.decode reads it (common.xml: cm, covariance cm^2 with 0 / UINT8_MAX
unknown, signal_quality 1 = invalid) and what the BoardSource hands the estimator (a RangeSample looking
down only)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from autopilot.io.board.decode import RANGE_SIGMA_UNKNOWN_M, SENSOR_ROTATION_DOWN, distance_sensor


def _msg(
    cm: int, cov: int = 0, quality: int = 0, lo: int = 10, hi: int = 5000, rot: int = SENSOR_ROTATION_DOWN
):
    return SimpleNamespace(current_distance=cm, min_distance=lo, max_distance=hi, covariance=cov,
                           signal_quality=quality, orientation=rot)  # fmt: skip


def test_distance_and_its_sigma():
    (r,) = distance_sensor(_msg(1234, cov=16), 5.0)
    assert (r.t, r.distance_m, r.orientation) == (5.0, pytest.approx(12.34), SENSOR_ROTATION_DOWN)
    assert r.sigma_m == pytest.approx(0.04)  # 16 cm^2 -> 4 cm
    assert distance_sensor(_msg(1234, cov=0), 0.0)[0].sigma_m == RANGE_SIGMA_UNKNOWN_M
    assert distance_sensor(_msg(1234, cov=255), 0.0)[0].sigma_m == RANGE_SIGMA_UNKNOWN_M


def test_no_reading_is_dropped():
    assert distance_sensor(_msg(5), 0.0) == []  # below min_distance: the sensor's "nothing"
    assert distance_sensor(_msg(6000), 0.0) == []  # beyond max_distance (no bottom lock)
    assert distance_sensor(_msg(65535), 0.0) == []
    assert distance_sensor(_msg(0, lo=0), 0.0) == []
    assert distance_sensor(_msg(1234, quality=1), 0.0) == []  # invalid signal
    assert len(distance_sensor(_msg(1234, quality=100), 0.0)) == 1
