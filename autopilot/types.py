"""The small value types the autopilot's core and its ground-station face share.

- `Mode`: the vehicle's modes, one set whatever the wire personality (autopilot.gcs.personality maps them to
  HEARTBEAT.custom_mode numbers).
- `ParamSpec`, `ParamError`: one tunable parameter (name, default, range, SI unit) and the one-line error of a
  refused value; `ParamSpec.check` is the only range check (controllers and the GCS's ParamRegistry use it).
- `Reference`: the desired motion the guidance hands the controller.
- `StepOutput`: what one control step of the core produced.
- `CommandResult` and the MAV_RESULT codes: the answer to a vehicle command (COMMAND_ACK), which a vehicle
  kind's own commands give the GCS face.

Pure data: no I/O, nothing from autopilot.gcs or pymavlink, so the core can import it without the wire.
Frames (DESIGN.md): eta = [x, y, z, phi, theta, psi] NED m / ZYX Euler rad (earth frame); nu and tau in the
body frame FRD.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

MAX_PARAM_NAME = 16  # MAVLink PARAM_VALUE.param_id


class Mode(enum.Enum):
    """Internal vehicle modes (one set, whatever the personality)."""

    MANUAL = "MANUAL"  # pilot thrust straight to the allocator
    STABILIZE = "STABILIZE"  # attitude held, pilot thrust
    ACRO = "ACRO"  # body rates held
    DEPTH_HOLD = "DEPTH_HOLD"  # depth and attitude held
    POSITION_HOLD = "POSITION_HOLD"  # position, depth and heading held, pilot nudges
    HOLD = "HOLD"  # hold the current point (PX4 AUTO.LOITER)
    MISSION = "MISSION"  # follow the uploaded mission
    GUIDED = "GUIDED"  # external setpoints (PX4 OFFBOARD, ArduSub GUIDED)
    RTL = "RTL"  # return to home
    SURFACE = "SURFACE"  # rise to the surface (PX4 AUTO.LAND on an underwater vehicle)
    CIRCLE = "CIRCLE"  # circle a point (ArduSub CIRCLE)
    TAKEOFF = "TAKEOFF"  # multicopter: climb to the take-off altitude, then HOLD (PX4 AUTO.TAKEOFF)
    LAND = "LAND"  # multicopter: descend, detect the touchdown, disarm (PX4 AUTO.LAND)


class ParamError(ValueError):
    """A refused parameter read or write; the message is a one-line reason for the operator."""


@dataclass(frozen=True)
class ParamSpec:
    """One tunable parameter as it travels over MAVLink (name <= 16 ASCII chars): its default, its range
    [minimum, maximum] (unbounded by default) and its SI unit. The default must lie in the range."""

    name: str
    default: float
    minimum: float = -math.inf
    maximum: float = math.inf
    unit: str = ""
    doc: str = ""

    def __post_init__(self) -> None:
        if not self.name or len(self.name) > MAX_PARAM_NAME or not self.name.isascii():
            raise ValueError(f"param name {self.name!r} must be 1..{MAX_PARAM_NAME} ASCII chars")
        if not (self.minimum <= self.default <= self.maximum):
            rng = f"{self.minimum}..{self.maximum}"
            raise ValueError(f"param {self.name}: default {self.default} outside {rng}")

    def check(self, value: float) -> float:
        """value as a float, or ParamError (a ValueError) with a one-line reason: not a number, not finite, or
        out of [minimum, maximum]."""
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamError(f"{self.name}: value {value!r} is not a number") from None
        if not math.isfinite(v):
            raise ParamError(f"{self.name}: value must be finite")
        lo, hi = float(self.minimum), float(self.maximum)
        if not lo <= v <= hi:
            unit = f" {self.unit}" if self.unit else ""
            raise ParamError(f"{self.name}: {v:g} out of range [{lo:g}, {hi:g}]{unit}")
        return v


def _vec6(a, what: str) -> np.ndarray:
    v = np.asarray(a, dtype=float).reshape(-1)
    if v.shape != (6,):
        raise ValueError(f"{what} must have 6 elements, got shape {np.shape(a)}")
    return v


@dataclass
class Reference:
    """Desired motion in the earth frame: eta_r (6, NED m / ZYX rad), its first and second time derivatives
    (m/s, rad/s; m/s^2, rad/s^2). Derivatives default to zero (a set-point)."""

    eta_r: np.ndarray
    eta_r_dot: np.ndarray = field(default_factory=lambda: np.zeros(6))
    eta_r_ddot: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def __post_init__(self) -> None:
        self.eta_r = _vec6(self.eta_r, "eta_r")
        self.eta_r_dot = _vec6(self.eta_r_dot, "eta_r_dot")
        self.eta_r_ddot = _vec6(self.eta_r_ddot, "eta_r_ddot")

    @classmethod
    def of_rows(cls, rows: np.ndarray) -> Reference:
        """The Reference whose eta_r, eta_r_dot, eta_r_ddot are the rows of ``rows``, a fresh (3, 6) float64
        array that a compiled guidance kernel wrote (the shapes the checks of __init__ ensure hold by
        construction, so they are left out: the guidance makes one every control step)."""
        ref = object.__new__(cls)
        ref.eta_r, ref.eta_r_dot, ref.eta_r_ddot = rows[0], rows[1], rows[2]
        return ref


@dataclass
class StepOutput:
    """What one control step produced (for the wire, the GCS and the logs)."""

    t: float
    commands: np.ndarray  # normalised thruster commands [-1, 1]
    tau: np.ndarray  # commanded generalised force (6, body), before saturation scaling
    scale: float  # saturation scale applied to the allocation (1 = none)
    eta: np.ndarray  # measured eta used
    nu: np.ndarray  # measured nu used
    ref: Reference | None
    reached: list[int] = field(default_factory=list)
    finished: bool = False
    controller_ran: bool = False
    warnings: list[str] = field(default_factory=list)  # the controller's new warnings (for STATUSTEXT)
    actions: list = field(default_factory=list)  # mission action items due now (DO_GRIPPER, DO_SET_SERVO)
    notices: list[str] = field(default_factory=list)  # the loop's own warnings (offboard loss; STATUSTEXT)


# MAV_RESULT (MAVLink common.xml), the result codes of COMMAND_ACK; tests/autopilot/test_types.py checks them
# against pymavlink's dialect.
ACCEPTED, DENIED, UNSUPPORTED, FAILED = 0, 2, 3, 4


@dataclass
class CommandResult:
    """The answer to one vehicle command: a MAV_RESULT code, the messages sent after the ACK and an optional
    one-line notice for STATUSTEXT."""

    result: int
    messages: list = field(default_factory=list)
    notice: str | None = None
