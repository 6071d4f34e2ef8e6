"""What a scenario run hands back (RunResult) and the progress bar both runners draw."""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np


# --------------------------------------------------------------------------------------------- progress
class Progress:
    """A plain-text progress bar on stderr: [#####-----]  50%  t=45.0/90.0 s  210x real time."""

    def __init__(self, total_s: float, label: str = "", stream=None, width: int = 30, enabled: bool = True):
        self.total = max(float(total_s), 1e-9)
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.width = width
        self.enabled = enabled
        self._wall0 = time.monotonic()
        self._last_pct = -1
        # below this t the percentage has not changed (set a little early, never late)
        self._next_t = -math.inf

    def update(self, t_s: float, force: bool = False) -> None:
        if not self.enabled or (t_s < self._next_t and not force):
            return
        pct = int(100 * min(max(t_s / self.total, 0.0), 1.0))
        self._next_t = (pct + 1) * self.total / 100.0 * (1.0 - 1e-9) if t_s >= 0.0 else -math.inf
        if pct == self._last_pct and not force:
            return
        self._last_pct = pct
        wall = time.monotonic() - self._wall0
        rtf = t_s / wall if wall > 0 else 0.0
        n = pct * self.width // 100
        bar = "#" * n + "-" * (self.width - n)
        self.stream.write(f"\r{self.label}[{bar}] {pct:3d}%  t={t_s:6.1f}/{self.total:.1f} s  {rtf:6.0f}x")
        self.stream.flush()

    def done(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


# --------------------------------------------------------------------------------------------- results
@dataclass
class RunResult:
    """Arrays (control rate, scenario time) and facts about the run."""

    arrays: dict[str, np.ndarray]
    events: list[tuple[float, str]] = field(default_factory=list)  # (scenario time s, name)
    path: str = "inprocess"
    wall_s: float = 0.0
    sim_s: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_s / self.wall_s if self.wall_s > 0 else math.inf
