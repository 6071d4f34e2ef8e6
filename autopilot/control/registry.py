"""Controller registry: build a controller by name for a vehicle description."""

from __future__ import annotations

from collections.abc import Callable

from autopilot.control.base import Controller


def _make_pid(vehicle) -> Controller:
    from autopilot.control.pid import PIDController

    return PIDController(vehicle)


def _make_seed(module: str, cls: str) -> Callable[..., Controller]:
    """Lazy factory (issue 5 controllers): autopilot.control.<module>.<cls>(vehicle)."""

    def make(vehicle) -> Controller:
        import importlib

        return getattr(importlib.import_module(f"autopilot.control.{module}"), cls)(vehicle)

    return make


_FACTORIES: dict[str, Callable[..., Controller]] = {
    "pid": _make_pid,
    "pid_dob": _make_seed("pid_dob", "PIDDOBController"),
    "dtac": _make_seed("dtac", "DTACController"),
    "backstepping": _make_seed("backstepping", "BacksteppingController"),
    "l1": _make_seed("l1", "L1Controller"),
    "ansf": _make_seed("ansf", "ANSFController"),
    "stsmc": _make_seed("stsmc", "STSMCController"),
    "quad_pid": _make_seed("quad_pid", "QuadPIDController"),
}


# Controllers for one kind of vehicle only (vehicle file `kind`); the others fit any underwater vehicle.
_KINDS: dict[str, str] = {"stsmc": "multicopter", "quad_pid": "multicopter"}


def register_controller(name: str, factory: Callable[..., Controller]) -> None:
    """Add a controller factory `factory(vehicle) -> Controller` under `name` (lower case)."""
    _FACTORIES[name.lower()] = factory


def available_controllers() -> list[str]:
    return sorted(_FACTORIES)


def make_controller(name: str, vehicle) -> Controller:
    """Controller `name` for `vehicle` (a vehicles.model.VehicleModel). ValueError for unknown names."""
    key = str(name).strip().lower()
    if key not in _FACTORIES:
        raise ValueError(f"unknown controller {name!r}; known: {', '.join(available_controllers())}")
    kind = getattr(vehicle, "kind", "underwater")
    if _KINDS.get(key, "underwater") != kind:
        fits = [n for n in available_controllers() if _KINDS.get(n, "underwater") == kind]
        raise ValueError(
            f"controller {name!r} is for {_KINDS.get(key, 'underwater')} vehicles, not {kind}; "
            f"use one of: {', '.join(fits)}"
        )
    return _FACTORIES[key](vehicle)
