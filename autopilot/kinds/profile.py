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

# MAVLink ids (common.xml): the kinds speak them as numbers, without the wire's dialect
MAV_SEVERITY_WARNING, MAV_SEVERITY_INFO = 4, 6
ACCEPTED, DENIED, UNSUPPORTED = 0, 2, 3  # MAV_RESULT

Statustext = Callable[[int, str], None]  # (MAV_SEVERITY, text) -> STATUSTEXT to the GCS
# a kind's command handler: COMMAND_LONG params (7) -> (MAV_RESULT, notice or None), or None to leave the
# command to the generic handler
KindCommand = Callable[[list], "tuple[int, str | None] | None"]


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
    and its ESC feedback (autopilot.io.esc_feedback.EscFeedback, None without a bus)."""

    vehicle: object
    commander: object
    core: object
    statustext: Statustext
    can_port: object | None
    esc: object | None


class KindProfile(Protocol):
    """See the module docstring. `monitor` is the failsafe monitor whose parameters are on the GCS face and
    whose `decision` the SYS_STATUS bits report."""

    kind: str
    mav_type: int  # MAV_TYPE of the heartbeat
    position_source: str  # "gps" | "navfix": the fix that gives home and AHRS health
    monitor: FailsafeMonitor
    decision: Decision

    def kind_params(self) -> list:
        """(ParamSpec, getter, setter) of this kind, registered after the guidance parameters."""

    def commands(self) -> dict:
        """This kind's commands: MAV_CMD id -> KindCommand (put on the GCS face by autopilot.assemble)."""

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
