"""Vehicles: the data model of a vehicle (vehicles.model: underwater; vehicles.multicopter), their thrust
curves and the bundled vehicle files. Neutral: read by the autopilot and the simulator alike.

`load(name_or_path)` reads any vehicle file (a bundled name or a path anywhere) and returns the model its
`kind` asks for; `model.kind` then tells which ('underwater' or 'multicopter'). `kind(name_or_path)` reads
only the kind. Both raise vehicles.files.VehicleFileError with a one-line message for an unknown name or a bad
file.
"""

from __future__ import annotations

from pathlib import Path

from vehicles.files import kind_of, read
from vehicles.model import VehicleModel, parse_vehicle
from vehicles.multicopter import MulticopterModel, parse_multicopter


def load(name_or_path: str | Path) -> VehicleModel | MulticopterModel:
    """The vehicle of a bundled name or a .toml path: a VehicleModel (kind 'underwater') or a MulticopterModel
    (kind 'multicopter'). VehicleFileError (one line) for an unknown name or a bad file."""
    path, data = read(name_or_path)
    if kind_of(data, str(path)) == "multicopter":
        return parse_multicopter(data, str(path))
    return parse_vehicle(data, str(path))


def kind(name_or_path: str | Path) -> str:
    """'underwater' or 'multicopter': the `kind` of a vehicle file. VehicleFileError (one line) for an unknown
    name or a file that cannot be read."""
    path, data = read(name_or_path)
    return kind_of(data, str(path))
