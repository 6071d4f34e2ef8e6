"""FixedRateScheduler with a fake clock: deadlines on a fixed grid, overruns counted, jitter recorded."""

from __future__ import annotations

import pytest

from autopilot.scheduler import FixedRateScheduler


class FakeClock:
    def __init__(self, t0: float = 100.0, wake_late: float = 0.0) -> None:
        self.t = t0
        self.wake_late = wake_late
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, d: float) -> None:
        assert d > 0
        self.sleeps.append(d)
        self.t += d + self.wake_late

    def work(self, d: float) -> None:
        self.t += d


def test_deadlines_do_not_drift_with_work_and_late_wakeups():
    clk = FakeClock(wake_late=0.0003)
    s = FixedRateScheduler(100.0, clock=clk, sleep=clk.sleep)
    t0 = s.wait_next()
    for k in range(1, 1001):
        clk.work(0.004)  # 4 ms of work in a 10 ms period
        due = s.wait_next()
        assert due == pytest.approx(t0 + k * 0.01, abs=1e-9)
    st = s.stats()
    assert st["overruns"] == 0
    assert st["p50"] == pytest.approx(0.0003, abs=1e-9)
    # after 1000 ticks the clock is still within one late wake-up of the grid: no accumulation
    assert clk.t - (t0 + 1000 * 0.01) == pytest.approx(0.0003, abs=1e-9)


def test_overrun_counted_and_grid_kept():
    clk = FakeClock()
    s = FixedRateScheduler(50.0, clock=clk, sleep=clk.sleep)
    t0 = s.wait_next()
    clk.work(0.005)
    assert s.wait_next() == pytest.approx(t0 + 0.02)
    clk.work(0.065)  # a long step: 3.25 periods
    due = s.wait_next()
    st = s.stats()
    assert st["overruns"] == 1
    assert st["skipped"] == 2
    # back on the original grid, not restarted from "now"
    assert (due - t0) / 0.02 == pytest.approx(round((due - t0) / 0.02), abs=1e-9)
    clk.work(0.001)
    nxt = s.wait_next()
    assert nxt - due == pytest.approx(0.02)
    assert s.stats()["overruns"] == 1


def test_small_lateness_is_jitter_not_overrun():
    clk = FakeClock()
    s = FixedRateScheduler(100.0, clock=clk, sleep=clk.sleep)
    s.wait_next()
    clk.work(0.015)  # 5 ms late: < one period
    s.wait_next()
    st = s.stats()
    assert st["overruns"] == 0
    assert st["max"] == pytest.approx(0.005, abs=1e-9)


@pytest.mark.parametrize("rate", [0.0, -5.0, float("nan"), float("inf")])
def test_bad_rate_rejected(rate):
    with pytest.raises(ValueError, match="rate_hz"):
        FixedRateScheduler(rate)


def test_real_clock_runs():
    """On the real clock the ticks stay on the 2 ms grid; a stall of a loaded machine skips whole periods,
    and each skipped one is counted (so the grid index is 5 plus the skips, never off the grid)."""
    s = FixedRateScheduler(500.0)
    t0 = s.wait_next()
    for _ in range(5):
        t = s.wait_next()
    st = s.stats()
    k = round((t - t0) / 0.002)
    assert t == pytest.approx(t0 + k * 0.002, abs=1e-9)
    assert k == 5 + st["skipped"]
    assert st["ticks"] == 6
