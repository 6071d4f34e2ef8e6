"""The sweep's progress line on stderr: runs done of all, failures, runs per minute and the ETA."""

from __future__ import annotations

import sys
import time


class SweepProgress:
    """[######--------]  40/100 runs  2 not ok  118.3 runs/min  ETA 0:30"""

    def __init__(self, total: int, done: int = 0, label: str = "", enabled: bool = True, stream=None):
        self.total, self.done, self.start_done = total, done, done
        self.bad = 0
        self.label = label
        self.enabled = enabled
        self.stream = sys.stderr if stream is None else stream
        self._t0 = time.monotonic()
        self._last = 0.0

    def rate_per_min(self) -> float:
        dt = time.monotonic() - self._t0
        return 60.0 * (self.done - self.start_done) / dt if dt > 0 else 0.0

    def line(self) -> str:
        rate = self.rate_per_min()
        left = self.total - self.done
        eta = "-" if rate <= 0 else _clock(60.0 * left / rate)
        n = 30 * self.done // max(self.total, 1)
        return (
            f"{self.label}[{'#' * n}{'-' * (30 - n)}] {self.done:4d}/{self.total} runs  {self.bad} not ok  "
            f"{rate:6.1f} runs/min  ETA {eta}"
        )

    def update(self, status: str) -> None:
        self.done += 1
        self.bad += status != "ok"
        now = time.monotonic()
        if self.enabled and now - self._last > 0.25 and self.done < self.total:
            self._last = now
            self.stream.write("\r" + self.line())
            self.stream.flush()

    def finish(self) -> None:
        if self.enabled:
            self.stream.write("\r" + self.line() + "\n")
            self.stream.flush()


def _clock(s: float) -> str:
    s = round(s)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"
