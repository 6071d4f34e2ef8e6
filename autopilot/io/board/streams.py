"""StreamMonitor: the achieved rate of each of a board's streams, what to (re-)request, and pre-arm's verdict.

Pure: host monotonic times are passed in. The source (autopilot.io.board.source) tells it each arrival and
asks, every poll, which requests are due; it turns them into SET_MESSAGE_INTERVAL (MAV_CMD 511) commands
and, for an ArduSub that does not take them, REQUEST_DATA_STREAM.

- rate: arrivals in the last `window_s` (2 s: 100 IMU samples at 50 Hz, 2 at 1 Hz) over that window.
- requests: every requested stream (rate_hz > 0) at the start (and again after the board rebooted,
  `restart`), then each one still below its minimum every `rerequest_s` (2 s, so a board that missed a
  command or a lossy link gets another one without flooding it).
- fallback: `fallback_s` (3 s) after the first requests, while a stream with a minimum is still below it
  and the board answered our SET_MESSAGE_INTERVAL with anything but MAV_RESULT_ACCEPTED or not at all (an
  ArduSub older than 4.0 handles REQUEST_DATA_STREAM only), the profile's data stream groups are requested
  too, with the same period.
- problems: one line per stream below its minimum, for pre-arm ("board: SCALED_IMU2 at 3.0 Hz (need >= 25
  Hz)" or "board: no SCALED_PRESSURE2 (requested 20 Hz)").
"""

from __future__ import annotations

from collections import deque

from autopilot.io.board.profiles import BoardProfile

WINDOW_S = 2.0
REREQUEST_S = 2.0
FALLBACK_S = 3.0
MAV_RESULT_ACCEPTED = 0


class StreamMonitor:
    """Per-stream arrivals, rates, requests and pre-arm problems of one board (module docstring)."""

    def __init__(
        self,
        profile: BoardProfile,
        window_s: float = WINDOW_S,
        rerequest_s: float = REREQUEST_S,
        fallback_s: float = FALLBACK_S,
    ) -> None:
        self.profile = profile
        self.window_s, self.rerequest_s, self.fallback_s = window_s, rerequest_s, fallback_s
        self._arrivals: dict[str, deque[float]] = {}
        self.counts: dict[str, int] = {}
        self._requested: dict[str, float] = {}  # stream -> host s of its last SET_MESSAGE_INTERVAL
        self._first_request: float | None = None
        self._groups_at: float | None = None  # host s of the last REQUEST_DATA_STREAM round
        self.interval_ack: int | None = None  # MAV_RESULT of the last SET_MESSAGE_INTERVAL answer
        self.requests_sent = 0
        self.group_requests_sent = 0

    # -- arrivals and rates
    def arrived(self, name: str, host_t: float) -> None:
        q = self._arrivals.get(name)
        if q is None:
            q = self._arrivals[name] = deque()
        q.append(host_t)
        self.counts[name] = self.counts.get(name, 0) + 1
        while q and host_t - q[0] > self.window_s:
            q.popleft()

    def rate(self, name: str, now: float) -> float:
        """Arrivals per s over the last window_s (Hz)."""
        q = self._arrivals.get(name)
        if not q:
            return 0.0
        while q and now - q[0] > self.window_s:
            q.popleft()
        return len(q) / self.window_s

    def rates(self, now: float) -> dict[str, float]:
        """Every stream seen or wanted -> its achieved rate (Hz)."""
        names = [s.name for s in self.profile.streams] + [n for n in self._arrivals if n not in
                                                           self.profile.by_name()]  # fmt: skip
        return {n: self.rate(n, now) for n in names}

    def problems(self, now: float) -> list[str]:
        """Streams below their minimum rate, one line each (empty: all delivering)."""
        out = []
        for s in self.profile.streams:
            if s.min_hz <= 0:
                continue
            r = self.rate(s.name, now)
            if r >= s.min_hz:
                continue
            if not self.counts.get(s.name):
                out.append(f"board: no {s.name} (requested {s.rate_hz:g} Hz)")
            else:
                out.append(f"board: {s.name} at {r:.1f} Hz (need >= {s.min_hz:g} Hz)")
        return out

    # -- requests
    def restart(self) -> None:
        """The board rebooted or the link reconnected: request everything again."""
        self._requested.clear()
        self._first_request = None
        self._groups_at = None
        self.interval_ack = None

    def on_ack(self, result: int) -> None:
        """A COMMAND_ACK of MAV_CMD_SET_MESSAGE_INTERVAL (it does not say which message: the last one
        counts)."""
        self.interval_ack = int(result)

    def due(self, now: float) -> tuple[list, list]:
        """(streams whose SET_MESSAGE_INTERVAL is due, data stream groups (id, Hz) due now)."""
        streams = []
        for s in self.profile.streams:
            if s.rate_hz <= 0:
                continue
            last = self._requested.get(s.name)
            below = s.min_hz > 0 and self.rate(s.name, now) < s.min_hz
            if last is None or (below and now - last >= self.rerequest_s):
                self._requested[s.name] = now
                streams.append(s)
        if streams and self._first_request is None:
            self._first_request = now
        self.requests_sent += len(streams)
        groups: list = []
        if self.profile.data_streams and self._fallback_wanted(now):
            if self._groups_at is None or now - self._groups_at >= self.rerequest_s:
                self._groups_at = now
                groups = list(self.profile.data_streams)
                self.group_requests_sent += len(groups)
        return streams, groups

    def _fallback_wanted(self, now: float) -> bool:
        if self._first_request is None or now - self._first_request < self.fallback_s:
            return False
        if self.interval_ack == MAV_RESULT_ACCEPTED:
            return False
        return any(s.min_hz > 0 and self.rate(s.name, now) < s.min_hz for s in self.profile.streams)
