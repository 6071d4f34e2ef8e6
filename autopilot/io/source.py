"""SensorSource: what the autopilot's loop asks of whatever gives it sensor samples.

The loop (autopilot.app) waits on the source's descriptors, then takes `poll(now)`: the samples that
arrived, in time order (autopilot.io.samples). A `SensorFrame` closes each sensor instant: the loop's clock
moves to its time, and in lockstep the loop answers it (through its answer sink, autopilot.io.sink) before
the source sends the next one. A source that is not a socket (the in-process scenario runner) returns no
descriptors and yields one frame per call.

Implementations: autopilot.io.hil_source.HilSource (the simulator's HIL link, PX4 simulator API).
"""

from __future__ import annotations

from typing import Protocol


class SensorSource(Protocol):
    """A supplier of timestamped sensor samples (see the module docstring)."""

    endpoint: object  # where it reads from, for the console
    peer: str  # what is there, for the console: "the simulator", "the flight controller"

    @property
    def connected(self) -> bool:
        """True while samples can arrive (a link up; always True for an in-process source)."""

    def connect(self, timeout_s: float) -> None:
        """Open the source, retrying for up to timeout_s (s); RuntimeError when it cannot."""

    def fds(self) -> list[int]:
        """The file descriptors to wait on in select() (none: the loop polls without waiting)."""

    def poll(self, now: float) -> list:
        """The samples that arrived by `now` (monotonic s), in time order, a SensorFrame after its samples."""

    def counters(self) -> dict:
        """Health figures for status lines and stats: messages, bad_bytes, reconnects (ints)."""

    def close(self) -> None:
        """Release what the source holds."""
