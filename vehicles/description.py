"""The vehicle description the autopilot flies: a vehicle file of kind "underwater" (vehicles.model) or
"multicopter" (vehicles.multicopter). Pure data; the simulator's dynamics are never imported."""

from __future__ import annotations

import tomllib
from pathlib import Path

from vehicles.model import VEHICLE_DIR, load_vehicle


def vehicle_kind(name_or_path: str) -> str:
    """'underwater' or 'multicopter' (the file's `kind`); 'underwater' when the file cannot be read (the
    loader then says what is wrong)."""
    p = Path(name_or_path)
    if not (p.suffix == ".toml" or "/" in str(name_or_path)):
        p = VEHICLE_DIR / f"{name_or_path}.toml"
    try:
        with p.open("rb") as fh:
            return str(tomllib.load(fh).get("kind", "underwater"))
    except (OSError, tomllib.TOMLDecodeError):
        return "underwater"


def load_description(name_or_path: str):
    """VehicleModel or MulticopterModel for a vehicle name or .toml path (VehicleFileError, one line)."""
    if vehicle_kind(name_or_path) == "multicopter":
        from vehicles.multicopter import load_multicopter

        return load_multicopter(name_or_path)
    return load_vehicle(name_or_path)


def default_controller(kind: str) -> str:
    """The baseline controller of a vehicle kind."""
    return "quad_pid" if kind == "multicopter" else "pid"


def default_rate_hz(kind: str) -> float:
    """Control loop rate (Hz): 50 underwater, 250 for a multicopter (its controllers' h = 4 ms)."""
    return 250.0 if kind == "multicopter" else 50.0
