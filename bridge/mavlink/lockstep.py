"""Lockstep flag bits of the HIL link and the small helpers both sides use (docs/architecture.md).

The simulator owns time. For each lockstep period it sends HIL_SENSOR(time_usec = t) and steps the physics
only after the autopilot answered with HIL_ACTUATOR_CONTROLS(time_usec == t, flags & LOCKSTEP).

- ``LOCKSTEP = 1`` (bit 0): the answer belongs to the lockstep exchange of step ``time_usec``
  (PX4 uses the same bit).
- ``CAN_SENT = 2`` (bit 1, our extension): before answering, the autopilot broadcast exactly one
  esc.RawCommand for this step; the simulator also waits (bounded) until its ESC nodes received it.

Times are integer microseconds (MAVLink ``time_usec``) to keep the step arithmetic exact.
"""

from __future__ import annotations

LOCKSTEP = 1
CAN_SENT = 2

DEFAULT_PERIOD_US = 4000  # the IMU period at 250 Hz


def make_flags(lockstep: bool = True, can_sent: bool = False) -> int:
    """Flags word of a HIL_ACTUATOR_CONTROLS answer."""
    return (LOCKSTEP if lockstep else 0) | (CAN_SENT if can_sent else 0)


def is_lockstep(flags: int) -> bool:
    """True when bit 0 (LOCKSTEP) is set."""
    return bool(int(flags) & LOCKSTEP)


def can_sent(flags: int) -> bool:
    """True when bit 1 (CAN_SENT) is set."""
    return bool(int(flags) & CAN_SENT)


def answers_step(time_usec: int, flags: int, step_time_usec: int) -> bool:
    """True when HIL_ACTUATOR_CONTROLS(time_usec, flags) answers HIL_SENSOR(step_time_usec) in lockstep."""
    return is_lockstep(flags) and int(time_usec) == int(step_time_usec)


def period_us(rate_hz: float) -> int:
    """Lockstep period in whole microseconds for a sensor rate in Hz (rounded; must be >= 1 us)."""
    if not rate_hz > 0.0 or rate_hz == float("inf"):
        raise ValueError(f"rate must be a positive finite number of Hz, got {rate_hz!r}")
    p = round(1e6 / rate_hz)
    if p < 1:
        raise ValueError(f"rate {rate_hz} Hz gives a period below 1 us")
    return int(p)
