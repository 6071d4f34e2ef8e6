"""Controller registry: build a controller by name for a vehicle description."""

from __future__ import annotations

from collections.abc import Callable

from autopilot.control.base import Controller


def _make_pid(vehicle) -> Controller:
    from autopilot.control.pid import PIDController

    return PIDController(vehicle)


_FACTORIES: dict[str, Callable[..., Controller]] = {"pid": _make_pid}


def register_controller(name: str, factory: Callable[..., Controller]) -> None:
    """Add a controller factory `factory(vehicle) -> Controller` under `name` (lower case)."""
    _FACTORIES[name.lower()] = factory


def available_controllers() -> list[str]:
    return sorted(_FACTORIES)


def make_controller(name: str, vehicle) -> Controller:
    """Controller `name` for `vehicle` (a vehicle_sim.vehicle.VehicleModel). ValueError for unknown names."""
    key = str(name).strip().lower()
    if key not in _FACTORIES:
        raise ValueError(f"unknown controller {name!r}; known: {', '.join(available_controllers())}")
    return _FACTORIES[key](vehicle)
