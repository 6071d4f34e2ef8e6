"""Timing instrumentation of the simulator loop (pure bookkeeping, no I/O, no clock of its own).

Real-time mode (issue 3 benchmark): the loop reports

- step lateness: wall time a step started after its deadline (s, >= 0 normally; a missed deadline is a
  step that started more than one period late);
- sensor-to-command latency: HIL_SENSOR(time_usec = t) sent at wall time s_t; the autopilot's RawCommand
  computed from it arrives at wall time r; the autopilot says which sensor it used by sending, right after
  the RawCommand, HIL_ACTUATOR_CONTROLS(time_usec = t, flags CAN_SENT, no LOCKSTEP). Latency = r - s_t.
  Without CAN (flag clear) the HIL_ACTUATOR_CONTROLS arrival itself is the command arrival.

All times are seconds of one monotonic clock the caller passes in. Summaries are in milliseconds.
"""

from __future__ import annotations

import math
from collections import OrderedDict, deque
from collections.abc import Iterable

import numpy as np


def summarize_ms(
    values_s: Iterable[float], percentiles: tuple[float, ...] = (50.0, 99.0)
) -> dict[str, float]:
    """{n, p50, p99, max, mean} of durations given in seconds, reported in milliseconds.

    Non-finite entries are dropped. An empty input gives n = 0 and NaN figures (never raises).
    """
    a = np.asarray([v for v in values_s if math.isfinite(v)], dtype=float) * 1e3
    out: dict[str, float] = {"n": int(a.size)}
    if a.size == 0:
        out.update({f"p{p:g}": math.nan for p in percentiles} | {"max": math.nan, "mean": math.nan})
        return out
    for p in percentiles:
        out[f"p{p:g}"] = float(np.percentile(a, p))
    out["max"] = float(a.max())
    out["mean"] = float(a.mean())
    return out


class LatencyTracker:
    """Pairs HIL_SENSOR send times with the arrival of the command computed from them.

    ``sent(t_us, wall)``: a HIL_SENSOR left. ``raw_command(wall)``: the ESC bank counted a new RawCommand.
    ``controls(t_us, can_sent, wall)``: a non-lockstep HIL_ACTUATOR_CONTROLS arrived naming sensor t_us.
    The newest RawCommand arrival not yet paired is taken as that command's arrival (CAN and the HIL link
    are separate channels; the autopilot sends the RawCommand first, so poll the ESC bank before the HIL
    link); older unpaired arrivals are dropped, so a lost message never shifts later pairs. Only the last
    ``keep`` sensor send times are remembered (bounded memory over a long run); unknown times are counted.
    """

    def __init__(self, keep: int = 4096, max_samples: int = 1_000_000) -> None:
        self._sent: OrderedDict[int, float] = OrderedDict()
        self._keep = int(keep)
        self._raw: deque[float] = deque(maxlen=64)
        self.latencies_s: list[float] = []
        self.max_samples = int(max_samples)
        self.unknown_sensor = 0
        self.no_raw_command = 0

    def sent(self, t_us: int, wall: float) -> None:
        self._sent[int(t_us)] = float(wall)
        while len(self._sent) > self._keep:
            self._sent.popitem(last=False)

    def raw_command(self, wall: float, count: int = 1) -> None:
        for _ in range(max(0, int(count))):
            self._raw.append(float(wall))

    def controls(self, t_us: int, can_sent: bool, wall: float) -> float | None:
        """Record one latency sample; returns it (s) or None when it cannot be paired."""
        if can_sent:
            if not self._raw:
                self.no_raw_command += 1
                return None
            arrival = self._raw[-1]
            self._raw.clear()
        else:
            arrival = float(wall)
        s = self._sent.get(int(t_us))
        if s is None:
            self.unknown_sensor += 1
            return None
        lat = arrival - s
        if len(self.latencies_s) < self.max_samples:
            self.latencies_s.append(lat)
        return lat

    def summary(self) -> dict[str, float]:
        out = summarize_ms(self.latencies_s)
        out["unknown_sensor"] = self.unknown_sensor
        out["no_raw_command"] = self.no_raw_command
        return out


class StepTiming:
    """Lateness of real-time steps against their deadlines (s) and the count of missed deadlines.

    A missed deadline is a step that started at least one period after its deadline.
    """

    def __init__(self, period_s: float, max_samples: int = 1_000_000) -> None:
        self.period_s = float(period_s)
        self.lateness_s: list[float] = []
        self.work_s: list[float] = []
        self.missed = 0
        self.max_samples = int(max_samples)

    def step(self, lateness_s: float) -> None:
        if lateness_s >= self.period_s:
            self.missed += 1
        if len(self.lateness_s) < self.max_samples:
            self.lateness_s.append(float(lateness_s))

    def work(self, duration_s: float) -> None:
        """How long one step's own work took (sense, send, physics, telemetry), s."""
        if len(self.work_s) < self.max_samples:
            self.work_s.append(float(duration_s))

    def summary(self) -> dict[str, float]:
        out = summarize_ms(self.lateness_s)
        w = summarize_ms(self.work_s)
        out["work_p99"], out["work_max"] = w["p99"], w["max"]
        out["missed"] = self.missed
        out["period_ms"] = self.period_s * 1e3
        return out


class SpeedCap:
    """Lockstep speed limit: at most ``speed`` simulated s per wall s (what PX4_SIM_SPEED_FACTOR does for
    PX4 SITL). Lockstep alone runs as fast as the autopilot answers; a real-time agent on the other side (a
    GCS, MAVSDK with its 1 Hz HEARTBEAT-based flight mode) then sees a 4 s take-off last half a wall second.

    ``delay(sim_s, wall_s)`` (both s, any origin): how long to sleep before the step at sim time ``sim_s``
    so that sim time since the anchor is at most ``speed`` times wall time since it. The first call anchors.
    A run that falls behind the cap by more than ``slack_s`` wall s (a slow autopilot, a paused process)
    re-anchors there instead of racing to catch up, so the cap never shows as a burst faster than ``speed``.
    """

    def __init__(self, speed: float, slack_s: float = 0.1) -> None:
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be a finite number > 0 (sim s per wall s), got {speed!r}")
        self.speed = float(speed)
        self.slack_s = float(slack_s)
        self._anchor: tuple[float, float] | None = None
        self.slept_s = 0.0  # total delay handed out (s): how much the cap held the run back

    def delay(self, sim_s: float, wall_s: float) -> float:
        if self._anchor is None:
            self._anchor = (sim_s, wall_s)
            return 0.0
        sim0, wall0 = self._anchor
        d = wall0 + (sim_s - sim0) / self.speed - wall_s
        if d < -self.slack_s:
            self._anchor = (sim_s, wall_s)
            return 0.0
        d = max(d, 0.0)
        self.slept_s += d
        return d
