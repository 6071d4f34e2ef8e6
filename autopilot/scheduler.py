"""Fixed-rate loop timing: deadline-based (tick k is due at t0 + k T), so errors never accumulate (no drift).

The clock and sleep are injected (time.monotonic / time.sleep by default) so the scheduler is testable with a
fake clock and usable in lockstep mode. Jitter = actual wake time - scheduled time (s). An overrun is a tick
that started late by at least one period; after an overrun the schedule skips the missed ticks (it does not
try to catch up with a burst) and stays on the original grid t0 + k T.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable

import numpy as np


class FixedRateScheduler:
    """wait_next() sleeps until the next deadline and returns that deadline (clock units, s)."""

    def __init__(
        self,
        rate_hz: float,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        jitter_window: int = 10000,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.period = 1.0 / float(rate_hz)
        self.clock = clock
        self.sleep = sleep
        self.t0: float | None = None
        self.k = 0
        self.ticks = 0
        self.overruns = 0
        self.skipped = 0
        self.jitter: deque[float] = deque(maxlen=int(jitter_window))

    def reset(self) -> None:
        self.t0 = None
        self.k = 0
        self.ticks = self.overruns = self.skipped = 0
        self.jitter.clear()

    def wait_next(self) -> float:
        now = self.clock()
        if self.t0 is None:  # first tick starts now
            self.t0 = now
            self.k = 0
            self.ticks = 1
            self.jitter.append(0.0)
            return now
        self.k += 1
        due = self.t0 + self.k * self.period
        late = now - due
        if late >= self.period:  # overrun: this tick is late by a period or more
            self.overruns += 1
            missed = int(late // self.period)
            self.skipped += missed
            self.k += missed
            due = self.t0 + self.k * self.period
        remaining = due - now
        if remaining > 0:
            self.sleep(remaining)
        woke = self.clock()
        self.jitter.append(max(0.0, woke - due))
        self.ticks += 1
        return due

    def stats(self) -> dict[str, float]:
        """Jitter percentiles over the window (s) and counters."""
        j = np.fromiter(self.jitter, dtype=float) if self.jitter else np.zeros(1)
        return {
            "ticks": float(self.ticks),
            "p50": float(np.percentile(j, 50)),
            "p99": float(np.percentile(j, 99)),
            "max": float(np.max(j)),
            "overruns": float(self.overruns),
            "skipped": float(self.skipped),
        }
