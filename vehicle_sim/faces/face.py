"""SensorFace: what the simulator's loop (vehicle_sim.simulator) asks of the face the autopilot reads its
sensors from: vehicle_sim.faces.px4_hil.HilServer (the PX4 simulator API) and vehicle_sim.faces.board.face.
BoardFace (a flight controller's own MAVLink, ArduSub / PX4 style).

Per tick the loop hands the face a SensorFrame (`send_frame`, `hold` queues a tick's bytes for the next
send that does not hold: one write for several ticks), `flush`es what a run held, and in lockstep waits on
its descriptors (`fds`) for `poll`'s answers; `resend_sensor` repeats a waited tick's HIL_SENSOR for a client
that connected while the loop waited. `leak` is the simulated leak probe the fault board sets.

Optional, asked with getattr by the loop (a face without them has none to give): `notices()` (one-line
notices since the last call), `link_stats()` (a serial link's budget figures), `truth_rate_hz` (the truth
stream's rate a client asked for).
"""

from __future__ import annotations

from typing import Protocol

from vehicle_sim.sensors.suite import SensorFrame
from vehicle_sim.sensors.truth import Truth


class SensorFace(Protocol):
    """The sensor face of the simulator's loop (see the module docstring)."""

    leak: bool  # the simulated leak probe (vehicle_sim.faces.board fault target "leak")

    @property
    def connected(self) -> bool:
        """True while an autopilot is connected (frames sent then reach it)."""

    @property
    def counters(self):
        """The link's counters (vehicle_sim.faces.px4_hil.HilCounters or a subclass), up to date."""

    def poll(self, timeout_s: float = 0.0) -> tuple[list, bool]:
        """What arrived within timeout_s (s): (the validated controls in order, a new client connected?)."""

    def send_frame(self, frame: SensorFrame, truth: Truth | None = None, hold: bool = False) -> bool:
        """Send one tick's messages (held with `hold`); False when no client is connected."""

    def flush(self) -> bool:
        """Send what `hold` queued; False when nothing was sent."""

    def resend_sensor(self, frame: SensorFrame) -> bool:
        """Send `frame`'s HIL_SENSOR again; False when there is none or no client."""

    def fds(self) -> list:
        """The descriptors to wait on for inbound traffic."""

    def close(self) -> None:
        """Release the link."""
