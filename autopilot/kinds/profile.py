"""KindProfile: what differs by vehicle kind, as one object the autopilot process is built around.

A profile gives the core class (with its estimator, guidance and allocator hooks), the MAV_TYPE, the fix that
sets home and AHRS health, the pre-arm checks, its parameters and commands on the GCS face, its failsafe step
and what a control step's mission actions and notices become. It is built with explicit parts (the commander,
the core, the GCS statustext function, the CAN port...), never with the app.

Implementations: autopilot.kinds.underwater.UnderwaterProfile, autopilot.kinds.multicopter.profile.
MulticopterProfile; autopilot.kinds.registry.profile_class picks one from the vehicle file's kind.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from autopilot.failsafe.monitor import Decision, FailsafeMonitor
from autopilot.io.esc_feedback import EscFeedback

Statustext = Callable[[int, str], None]  # (MAV_SEVERITY, text) -> STATUSTEXT to the GCS


@dataclass(slots=True)
class LoopFacts:
    """What the loop knows at a control step that the failsafes judge: GCS heartbeat time, last arrival of
    each sensor source (loop s: "imu", "pressure", "nav"), the leak probe, real-time overruns so far, the
    commands of the last step (None before the first)."""

    gcs_last: float | None
    sensor_last: dict
    leak: bool
    overruns: int
    last_commands: np.ndarray | None


@dataclass(slots=True)
class KindParts:
    """The parts a profile is built on: commander, core, GCS statustext, the CAN port (None without a bus)
    and its ESC feedback (None without a bus)."""

    vehicle: object
    commander: object
    core: object
    statustext: Statustext
    can_port: object | None
    esc: EscFeedback | None


class KindProfile(Protocol):
    """See the module docstring. `monitor` is the failsafe monitor whose parameters are on the GCS face and
    whose `decision` the SYS_STATUS bits report."""

    kind: str
    mav_type: int
    position_source: str  # "gps" | "navfix": the fix that gives home and AHRS health
    monitor: FailsafeMonitor
    decision: Decision

    def kind_params(self) -> list:
        """(ParamSpec, getter, setter) of this kind, registered after the guidance parameters."""

    def register_commands(self, handler) -> None:
        """Register this kind's COMMAND_LONG handlers on the GCS command handler."""

    def pre_arm_checks(self, leak: Callable[[], bool]) -> list:
        """(name, check) pairs for Commander.add_pre_arm_check; a check returns None or the reason."""

    def gps_kwargs(self, sample) -> dict:
        """The keywords of the estimator's update_gps for a GpsSample."""

    def failsafe_step(self, t: float, facts: LoopFacts) -> None:
        """Judge the failsafes at loop time t (s) and apply the decision, before the core steps."""

    def after_step(self, step) -> None:
        """A control step's mission actions and the core's notices, to the wire and the GCS."""

    def telemetry(self, tele: dict) -> dict:
        """The controller's figures plus this kind's (NAMED_VALUE_FLOAT)."""

    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE (0: undefined)."""


def announce(statustext: Statustext, t: float, texts: list[tuple[int, str]]) -> None:
    """A failsafe decision's (MAV_SEVERITY, text) pairs as STATUSTEXT and on the console (t: loop s)."""
    for sev, text in texts:
        print(f"autopilot: t={t:.2f}s {text}", flush=True)
        statustext(sev, text)
