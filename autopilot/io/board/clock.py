"""BoardClock: a flight controller's (or a DVL driver's) time stamps mapped onto the host's monotonic clock.

A board stamps its messages on its own time base (ArduSub and PX4: time since boot, ms or us; a DVL driver:
its own start or Unix time, or nothing at all). The estimator wants one monotonic sensor time for every
source, so each time base gets a BoardClock that turns a board stamp into host monotonic seconds:

    host_t = board_t + offset

One-way samples (a stamped message and its arrival time) give candidates `arrival - board_t`, each the true
offset plus that message's transport latency (>= 0): the offset is the smallest candidate of the last
`window_s` seconds (the least-delayed message), so queueing on a slow link does not enter, and a board
crystal drifting by 50 ppm moves the offset by only 0.25 ms per 5 s window, which the window follows.
A TIMESYNC round trip (our send time, the board's time, our receive time) gives the offset without the
latency bias (midpoint of the round trip, error <= rtt / 2); while one younger than `window_s` with a round
trip under `sync_rtt_max_s` is known it is used instead.

Rate: a candidate is an upper bound of the offset (latency >= 0), so a smaller target (a less-delayed
message, a TIMESYNC under the one-way figure) is taken at once, but the offset rises towards a larger one
(the window forgot its least-delayed message, or a board slower than the host) by at most `max_drift`
s per host s: 1e-3, 20 times a 50 ppm crystal, so a real board's drift is followed while a board that is
not real time keeps its own pace in the mapped times (ArduSub SITL at 0.6 of real time would otherwise be
mapped onto the host's pace: its 20 ms IMU steps read as 33 ms, and each TIMESYNC moved its times 0.4 s
on). A board slower than real time so falls behind the host clock in the mapped times, by (1 - pace) s
per s; what needs the host clock (freshness, failsafes) uses the arrival instead.

Jumps: a stamp that goes backwards (the board rebooted, a 32-bit ms counter wrapped) or runs ahead of the
host clock by more than `jump_s` (a board time reset forward) restarts the estimate at that sample
(`jumps` counts them). A late message is not a jump: its candidate is larger than the offset and the minimum
ignores it. The mapped times never go backwards (`to_host` holds them at the last value plus 1 us), so the
estimator sees one monotonic time even across a reboot.

Pure: times are passed in (host monotonic s, board s); no clock is read here.
"""

from __future__ import annotations

import math
from collections import deque

WINDOW_S = 5.0  # the minimum of the one-way candidates is taken over this long (see the module docstring)
JUMP_S = 0.5  # a stamp this far ahead of the host clock's progress is a new time base, not latency
SYNC_RTT_MAX_S = 0.05  # a TIMESYNC round trip longer than this (s) is not trusted (queued on the link)
MAX_DRIFT = 1e-3  # s per s: the fastest the offset rises (module docstring: 20 x a 50 ppm crystal)
MONOTONIC_STEP_S = 1e-6  # a stamp that would not move the mapped time forward moves it by this much


class BoardClock:
    """Board stamps (s) -> host monotonic s (see the module docstring)."""

    def __init__(
        self,
        window_s: float = WINDOW_S,
        jump_s: float = JUMP_S,
        sync_rtt_max_s: float = SYNC_RTT_MAX_S,
        max_drift: float = MAX_DRIFT,
    ) -> None:
        self.window_s, self.jump_s, self.sync_rtt_max_s = (
            float(window_s),
            float(jump_s),
            float(sync_rtt_max_s),
        )
        self.max_drift = float(max_drift)
        self._off: float | None = None  # the offset handed out (target, rate-limited upwards)
        self._t_off = -math.inf  # host s of its last update
        self._oneway: deque[tuple[float, float]] = deque()  # (arrival host s, candidate offset s)
        self._sync: tuple[float, float] | None = None  # (host s of the round trip's end, offset s)
        self._last_board: float | None = None
        self._last_host = -math.inf
        self.jumps = 0
        self.samples = 0

    @property
    def offset(self) -> float | None:
        """The current offset (host s - board s), None before the first sample."""
        return self._off

    def _target(self) -> float | None:
        """The offset the samples say: a fresh TIMESYNC's, else the least-delayed one-way candidate."""
        if self._sync is not None and (
            not self._oneway or self._oneway[-1][0] - self._sync[0] <= self.window_s
        ):
            return self._sync[1]
        if not self._oneway:
            return None
        return min(o for _, o in self._oneway)

    def _restart(self) -> None:
        self._oneway.clear()
        self._sync = None
        self._off = None
        self.jumps += 1

    def _update(self, host_s: float) -> None:
        """Move the offset to the target: down at once, up by at most max_drift per host s."""
        target = self._target()
        if target is None:
            return
        if self._off is None or target <= self._off:
            self._off = target
        else:
            self._off += min(target - self._off, self.max_drift * max(host_s - self._t_off, 0.0))
        self._t_off = host_s

    def observe(self, board_s: float, arrival_s: float) -> float:
        """A message stamped `board_s` arrived at host time `arrival_s`: update the offset, return the
        message's time on the host clock."""
        if not (math.isfinite(board_s) and math.isfinite(arrival_s)):
            return self._monotonic(arrival_s)
        cand = arrival_s - board_s
        if self._last_board is not None:
            off = self.offset
            went_back = board_s < self._last_board - 1e-3  # 1 ms: equal stamps of two streams are fine
            ahead = off is not None and cand < off - self.jump_s
            if went_back or ahead:
                self._restart()
        self._last_board = board_s
        self.samples += 1
        q = self._oneway
        q.append((arrival_s, cand))
        while q and arrival_s - q[0][0] > self.window_s:
            q.popleft()
        self._update(arrival_s)
        return self.to_host(board_s)

    def observe_sync(self, board_s: float, sent_s: float, received_s: float) -> bool:
        """A TIMESYNC answer: the board's time `board_s` for our request sent at `sent_s` and answered at
        `received_s` (host s). Returns whether it was used (round trip short enough)."""
        rtt = received_s - sent_s
        if not (math.isfinite(board_s) and 0.0 <= rtt <= self.sync_rtt_max_s):
            return False
        self._sync = (received_s, 0.5 * (sent_s + received_s) - board_s)
        self._update(received_s)
        return True

    def to_host(self, board_s: float) -> float:
        """The host time of a board stamp (monotonic: never before the last one handed out)."""
        off = self.offset
        return self._monotonic(board_s + off if off is not None else math.nan)

    def _monotonic(self, t: float) -> float:
        if not math.isfinite(t):
            return t
        if t <= self._last_host:
            t = self._last_host + MONOTONIC_STEP_S
        self._last_host = t
        return t
