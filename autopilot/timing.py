"""Timing of the autopilot's real-time loop: tick statistics and a slow phase lock to the sensor stream.

Pure (no clock of its own, no I/O): the loop passes monotonic wall times in seconds.

``TickStats`` records, per control tick, its lateness against the scheduled tick time and the interval
since the previous tick; a missed deadline (overrun) is a tick that started one period or more late.

``SensorPhaseLock`` is a first-order phase-locked loop: it nudges the tick grid so each control tick falls
``lag_s`` after the arrival of a HIL_SENSOR, so the command is computed from a fresh sample (low
sensor-to-command latency) while each nudge is bounded by ``max_step_s`` (the tick period stays within
``period +- max_step_s``: low jitter). The phase error is wrapped to the sensor period, since any sample
will do.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np


def percentiles_ms(values_s, ps: tuple[float, ...] = (50.0, 99.0)) -> dict[str, float]:
    """{n, p50, p99, max} in ms of durations given in s (non-finite dropped; empty -> NaN figures)."""
    a = np.asarray([v for v in values_s if math.isfinite(v)], dtype=float) * 1e3
    out: dict[str, float] = {"n": int(a.size)}
    for p in ps:
        out[f"p{p:g}"] = float(np.percentile(a, p)) if a.size else math.nan
    out["max"] = float(a.max()) if a.size else math.nan
    return out


#: how many overrun spans (due, started) TickStats keeps for the benchmark's steal-time attribution
MAX_OVERRUN_SPANS = 1000


class TickStats:
    """Lateness (s) of each tick against its scheduled time and tick-to-tick interval deviation (s).

    Memory is bounded: at most ``max_samples`` samples are kept (enough for 10 min at 1 kHz); ``recent``
    keeps the last ``window`` latenesses for a live status line. The first ``skip`` ticks (start-up:
    connection, first GCS exchange) are counted in ``ticks`` but not in the statistics nor in overruns.
    """

    def __init__(self, period_s: float, max_samples: int = 600_000, window: int = 500, skip: int = 0) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        self.period_s = float(period_s)
        self.max_samples = int(max_samples)
        self.lateness_s: list[float] = []
        self.interval_dev_s: list[float] = []
        self.control_s: list[float] = []
        self.service_s: list[float] = []
        self.recent: deque[float] = deque(maxlen=window)
        self.ticks = 0
        self.overruns = 0
        self.overrun_spans: list[tuple[float, float]] = []  # (due, started) monotonic s, the first MAX_SPANS
        self.skip = int(skip)
        self._last: float | None = None

    def tick(self, now: float, scheduled: float) -> float:
        """Record a tick that started at ``now`` and was due at ``scheduled``; returns the lateness (s)."""
        late = now - scheduled
        self.ticks += 1
        if self.ticks <= self.skip:
            return late
        if late >= self.period_s:
            self.overruns += 1
            if len(self.overrun_spans) < MAX_OVERRUN_SPANS:
                self.overrun_spans.append((scheduled, now))
        if len(self.lateness_s) < self.max_samples:
            self.lateness_s.append(late)
            if self._last is not None:
                self.interval_dev_s.append(abs((now - self._last) - self.period_s))
        self.recent.append(late)
        self._last = now
        return late

    def work(self, control_s: float | None = None, service_s: float | None = None) -> None:
        """Durations (s) of one control step (tick start -> command sent) or one GCS/CAN servicing."""
        if self.ticks <= self.skip:
            return
        if control_s is not None and len(self.control_s) < self.max_samples:
            self.control_s.append(control_s)
        if service_s is not None and len(self.service_s) < self.max_samples:
            self.service_s.append(service_s)

    def summary(self) -> dict:
        return {
            "ticks": self.ticks,
            "skipped_ticks": min(self.ticks, self.skip),
            "overruns": self.overruns,
            "period_ms": self.period_s * 1e3,
            "lateness_ms": percentiles_ms(self.lateness_s),
            "interval_dev_ms": percentiles_ms(self.interval_dev_s),
            "control_ms": percentiles_ms(self.control_s),
            "service_ms": percentiles_ms(self.service_s),
            "overrun_spans": [list(sp) for sp in self.overrun_spans],
        }

    def recent_p99_ms(self) -> float:
        return percentiles_ms(self.recent)["p99"]


class SensorPhaseLock:
    """First-order PLL between the control tick grid and HIL_SENSOR arrivals (see module docstring).

    lag_s: wanted delay from a sensor arrival to the tick (time to parse it and run the estimator).
    gain: fraction of the phase error corrected per tick. max_step_s: bound of one correction.
    A sample older than ``stale_s`` (no sensor stream) gives no correction.
    """

    def __init__(
        self,
        lag_s: float = 0.0004,
        gain: float = 0.1,
        max_step_s: float = 0.0001,
        stale_s: float = 0.1,
    ) -> None:
        self.lag_s, self.gain, self.max_step_s, self.stale_s = lag_s, gain, max_step_s, stale_s
        self.sensor_period_s: float | None = None
        self.last_arrival: float | None = None
        self._last_t_us: int | None = None
        self.last_error_s = math.nan

    def on_sensor(self, t_us: int, wall: float) -> None:
        """A HIL_SENSOR with time_usec ``t_us`` arrived at ``wall``; the sensor period comes from t_us."""
        if self._last_t_us is not None and t_us > self._last_t_us:
            dt = (t_us - self._last_t_us) * 1e-6
            if self.sensor_period_s is None or dt < self.sensor_period_s:
                self.sensor_period_s = dt  # the IMU period: the smallest spacing of sensor times
        self._last_t_us = int(t_us)
        self.last_arrival = float(wall)

    def phase_error(self, tick_wall: float) -> float | None:
        """Tick time minus (last arrival + lag), wrapped to [-T/2, T/2) of the sensor period T (s)."""
        if self.last_arrival is None or self.sensor_period_s is None:
            return None
        age = tick_wall - self.last_arrival
        if not (0.0 <= age <= self.stale_s):
            return None
        T = self.sensor_period_s
        return (age - self.lag_s + T / 2) % T - T / 2

    def correction(self, tick_wall: float) -> float:
        """Seconds to add to the next scheduled tick (negative = earlier), bounded by max_step_s."""
        e = self.phase_error(tick_wall)
        if e is None:
            return 0.0
        self.last_error_s = e
        return -max(-self.max_step_s, min(self.max_step_s, self.gain * e))
