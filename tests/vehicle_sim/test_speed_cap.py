"""vehicle_sim.records.timing.SpeedCap: the lockstep speed limit (vehicle-sim --speed-factor), on a fake
clock."""

from __future__ import annotations

import math

import pytest

from vehicle_sim.records.timing import SpeedCap


def run(cap: SpeedCap, sim_step_s: float, work_s: float, n: int) -> float:
    """n steps of sim_step_s sim s that take work_s wall s each, sleeping what the cap says; wall s used."""
    wall = 0.0
    for k in range(n):
        wall += cap.delay(k * sim_step_s, wall)
        wall += work_s
    return wall


def test_fast_run_is_held_to_the_cap():
    cap = SpeedCap(2.0)
    wall = run(cap, 0.02, 0.001, 501)  # 10 sim s of steps that alone would go at 20x
    assert wall == pytest.approx(10.0 / 2.0 + 0.001, abs=1e-9)
    assert cap.slept_s == pytest.approx(5.0 - 500 * 0.001, abs=1e-9)


def test_slow_run_is_not_delayed():
    cap = SpeedCap(2.0)
    wall = run(cap, 0.02, 0.05, 100)  # 0.4x on its own: below the cap
    assert cap.slept_s == 0.0 and wall == pytest.approx(100 * 0.05)


def test_a_stall_reanchors_instead_of_racing_to_catch_up():
    cap = SpeedCap(1.0)
    assert cap.delay(0.0, 0.0) == 0.0
    assert cap.delay(1.0, 0.4) == pytest.approx(0.6)
    assert cap.delay(2.0, 5.0) == 0.0  # 4 s behind (a paused process): new anchor here
    assert cap.delay(2.5, 5.1) == pytest.approx(0.4)  # paced from the new anchor, not 3 s of burst
    assert cap.delay(3.0, 5.55) == pytest.approx(0.45)


def test_small_lag_within_slack_is_made_up():
    cap = SpeedCap(1.0, slack_s=0.1)
    cap.delay(0.0, 0.0)
    assert cap.delay(1.0, 1.05) == 0.0  # 50 ms late: keeps the anchor
    assert cap.delay(2.0, 1.9) == pytest.approx(0.1)  # and the next step is timed from it


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_bad_speed_is_refused(bad):
    with pytest.raises(ValueError, match="speed"):
        SpeedCap(bad)
