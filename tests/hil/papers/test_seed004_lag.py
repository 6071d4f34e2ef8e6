"""The seed 004 law on slower motors (hil.papers.seed004.motor_lag_sweep, docs/results.md "the motor lag the
law needs"): quad-x's 0.02 s motor is a plant choice; on a 0.03 s motor, told the lag, every release is still
identified within 5 % in the paper's 2 s, and on a 0.08 s motor the vehicle is lost."""

from __future__ import annotations

import math

from hil.papers.seed004 import motor_lag_sweep


def test_motor_lag_rows_hold_at_30_ms_and_lose_the_vehicle_at_80_ms():
    ok, lost = motor_lag_sweep(((0.03, 0.03), (0.08, 0.08)))
    assert "lost" not in ok and all(math.isfinite(c) and c < 2.0 for c in ok["convergence_s"])
    assert ok["rmse"]["z"] < 0.3 and ok["max_tilt_rad"] < 0.1
    assert "non-finite" in lost["lost"]
