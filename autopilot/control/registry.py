"""Controller registry: every controller by name, with its stable CTRL_TYPE id and the vehicle kind it fits.

CTRL_TYPE (the GCS parameter that picks the controller, saved in parameter files) holds the controller's id
from the table below. An id never changes and is never reused, so a saved choice keeps its meaning when
controllers are added; a new controller takes the next free id, written out in its entry.

The ids of the first eight controllers are the positions they had in the sorted list of names, which is
what CTRL_TYPE held in parameter files of format 1 (files without a "_format" key): for those names the two
numberings agree, so such a file means the same today. `ctrl_type_from_format1` states that rule for the
parameter registry (autopilot.gcs.params), which upgrades old files when it reads them.

A controller is named by "module:Class" and imported when first built: the laws pull in scipy.signal and
compiled kernels (stsmc alone takes about half a second to import), which a vehicle that flies another
law should not pay for at every start.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass

from autopilot.control.base import Controller

UNDERWATER, MULTICOPTER = "underwater", "multicopter"


@dataclass(frozen=True)
class ControllerEntry:
    """One registered controller: its CTRL_TYPE id, name (lower case), the vehicle kind it fits and how to
    build it: a factory `f(vehicle) -> Controller` or a "module:Class" path imported when first needed."""

    ctrl_type: int
    name: str
    kind: str
    target: str | Callable[..., Controller]
    bandwidth_rad_s: float = 1.0  # closed-loop position bandwidth at the default gains (mission guidance)

    def build(self, vehicle) -> Controller:
        target = self.target
        if isinstance(target, str):
            module, _, attr = target.partition(":")
            target = getattr(importlib.import_module(module), attr)
        return target(vehicle)


_ENTRIES: dict[str, ControllerEntry] = {}


def register_controller(
    name: str,
    target: str | Callable[..., Controller],
    ctrl_type: int,
    kind: str = UNDERWATER,
    bandwidth_rad_s: float = 1.0,
) -> ControllerEntry:
    """Add a controller under `name` (lower case) with the CTRL_TYPE id `ctrl_type` (the next free one: see
    `next_free_ctrl_type`) and the closed-loop position bandwidth of its default gains (rad/s; the mission
    guidance's shortest ramp is 2 / bandwidth, autopilot.guidance.limits). ValueError (one line) when the name
    or the id is taken."""
    key = name.strip().lower()
    if key in _ENTRIES:
        raise ValueError(f"controller {key!r} is registered already (CTRL_TYPE {_ENTRIES[key].ctrl_type})")
    taken = {e.ctrl_type: e.name for e in _ENTRIES.values()}
    if int(ctrl_type) != ctrl_type or ctrl_type < 0 or ctrl_type in taken:
        why = f"taken by {taken[ctrl_type]!r}" if ctrl_type in taken else "not a whole number >= 0"
        raise ValueError(f"CTRL_TYPE id {ctrl_type!r} for controller {key!r}: {why}")
    if kind not in (UNDERWATER, MULTICOPTER):
        raise ValueError(f"controller {key!r}: kind {kind!r} is neither {UNDERWATER} nor {MULTICOPTER}")
    if not (bandwidth_rad_s > 0 and math.isfinite(bandwidth_rad_s)):
        raise ValueError(f"controller {key!r}: bandwidth {bandwidth_rad_s!r} rad/s is not > 0")
    entry = ControllerEntry(int(ctrl_type), key, kind, target, float(bandwidth_rad_s))
    _ENTRIES[key] = entry
    return entry


def unregister_controller(name: str) -> None:
    """Remove a controller (for tests that register a toy one); its id stays unused by the table below."""
    _ENTRIES.pop(name.strip().lower(), None)


# The table. Append only: a new controller gets the next free id, and an id is never given to another.
# Bandwidths (rad/s, from the default gains in each module's docstring): ansf sqrt(K_P,z) = sqrt(0.42) = 0.65
# (its error obeys e'' + K_D e' + K_P e = 0); backstepping Lambda = 0.5 /s on eta_t (its s-loop Kd / M = 1 /s
# is faster); dtac h Kp = 1 (dead-beat at h = 0.2 s) taken as 1 rad/s; l1 the reference model's double pole
# w_m = 0.5 rad/s (L1_WM); pid and pid_dob w_n = 1 rad/s in X, Y, Z; quad_pid and stsmc w_n = 1.5 rad/s.
register_controller("ansf", "autopilot.control.ansf:ANSFController", ctrl_type=0, bandwidth_rad_s=0.65)
register_controller(
    "backstepping", "autopilot.control.backstepping:BacksteppingController", ctrl_type=1, bandwidth_rad_s=0.5
)
register_controller("dtac", "autopilot.control.dtac:DTACController", ctrl_type=2, bandwidth_rad_s=1.0)
register_controller("l1", "autopilot.control.l1:L1Controller", ctrl_type=3, bandwidth_rad_s=0.5)
register_controller("pid", "autopilot.control.pid:PIDController", ctrl_type=4, bandwidth_rad_s=1.0)
register_controller("pid_dob", "autopilot.control.pid_dob:PIDDOBController", ctrl_type=5, bandwidth_rad_s=1.0)
register_controller(
    "quad_pid",
    "autopilot.control.quad_pid:QuadPIDController",
    ctrl_type=6,
    kind=MULTICOPTER,
    bandwidth_rad_s=1.5,
)
register_controller(
    "stsmc", "autopilot.control.stsmc:STSMCController", ctrl_type=7, kind=MULTICOPTER, bandwidth_rad_s=1.5
)

# CTRL_TYPE in a parameter file of format 1: the index into these names, sorted (the set of that format).
FORMAT1_NAMES = ("ansf", "backstepping", "dtac", "l1", "pid", "pid_dob", "quad_pid", "stsmc")


# The baseline law of each vehicle kind: what a vehicle flies when no controller is asked for.
DEFAULT_CONTROLLERS = {UNDERWATER: "pid", MULTICOPTER: "quad_pid"}


def default_controller(kind: str) -> str:
    """The baseline controller of a vehicle kind ('underwater' or 'multicopter')."""
    return DEFAULT_CONTROLLERS[kind]


def available_controllers() -> list[str]:
    """Names of every registered controller, sorted."""
    return sorted(_ENTRIES)


def controller_ids() -> dict[str, int]:
    """name -> CTRL_TYPE id of every registered controller, in id order."""
    return {e.name: e.ctrl_type for e in sorted(_ENTRIES.values(), key=lambda e: e.ctrl_type)}


def next_free_ctrl_type() -> int:
    """The id a newly added controller takes: one above the highest registered."""
    return max((e.ctrl_type for e in _ENTRIES.values()), default=-1) + 1


def controller_bandwidth(name: str) -> float:
    """Closed-loop position bandwidth (rad/s) of controller `name` at its default gains; ValueError for
    unknown names."""
    return _entry(name).bandwidth_rad_s


ALL_DOFS = (0, 1, 2, 3, 4, 5)


def controlled_dofs(controller: Controller) -> tuple[int, ...]:
    """The DOFs (0..5 = X Y Z K M N) a controller acts on: its `dofs` attribute (the seeds' depth/pitch laws,
    ansf and l1, default to (2, 4)), else all six."""
    return tuple(int(d) for d in getattr(controller, "dofs", ALL_DOFS))


def ctrl_type_of(name: str) -> int:
    """CTRL_TYPE id of controller `name`; ValueError (one line) for unknown names."""
    return _entry(name).ctrl_type


def controller_of_ctrl_type(value: float) -> str:
    """Name of the controller whose CTRL_TYPE id is `value`; ValueError (one line, listing the ids) else."""
    for e in _ENTRIES.values():
        if e.ctrl_type == value:
            return e.name
    raise ValueError(f"{value:g} names no controller ({ctrl_type_doc()})")


def ctrl_type_doc() -> str:
    """'id=name' of every controller, in id order (the CTRL_TYPE parameter's documentation)."""
    return ", ".join(f"{i}={n}" for n, i in controller_ids().items())


def ctrl_type_from_format1(value: float) -> float:
    """CTRL_TYPE id for a value saved in a format-1 parameter file (an index into FORMAT1_NAMES); a value
    that was never valid there is handed back unchanged (the registry refuses it as it would any)."""
    i = round(value)
    if i != value or not 0 <= i < len(FORMAT1_NAMES) or FORMAT1_NAMES[i] not in _ENTRIES:
        return value
    return float(ctrl_type_of(FORMAT1_NAMES[i]))


def _entry(name: str) -> ControllerEntry:
    key = str(name).strip().lower()
    if key not in _ENTRIES:
        raise ValueError(f"unknown controller {name!r}; known: {', '.join(available_controllers())}")
    return _ENTRIES[key]


def make_controller(name: str, vehicle) -> Controller:
    """Controller `name` for `vehicle` (a vehicles.model.VehicleModel or MulticopterModel). ValueError (one
    line) for unknown names and for a controller of another vehicle kind."""
    entry = _entry(name)
    kind = getattr(vehicle, "kind", UNDERWATER)
    if entry.kind != kind:
        fits = [e.name for e in sorted(_ENTRIES.values(), key=lambda e: e.name) if e.kind == kind]
        raise ValueError(
            f"controller {name!r} is for {entry.kind} vehicles, not {kind}; use one of: {', '.join(fits)}"
        )
    return entry.build(vehicle)
