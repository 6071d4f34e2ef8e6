"""Where vehicle files are and how one is read: a bundled name (vehicles/<name>.toml) or a path anywhere.

`read` gives the parsed TOML table with the file's path; every failure is a VehicleFileError whose message is
one line saying what is wrong and how to fix it. The data models (vehicles.model, vehicles.multicopter) build
on it; `vehicles.load` picks the model by the file's `kind`.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

VEHICLE_DIR = Path(__file__).resolve().parent
KINDS = ("underwater", "multicopter")


class VehicleFileError(ValueError):
    """A vehicle file is missing, unparsable or inconsistent. The message is one line: what and how to fix."""


def available() -> list[str]:
    """Names of the bundled vehicle files (vehicles/*.toml)."""
    return sorted(p.stem for p in VEHICLE_DIR.glob("*.toml"))


def resolve(name_or_path: str | Path) -> Path:
    """The file of a bundled name, or the path itself (a .toml name, an existing file or anything with a /).
    VehicleFileError when it is not there."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or "/" in str(name_or_path):
        if not p.is_file():
            raise VehicleFileError(
                f"vehicle file {str(p)!r} not found; give an existing .toml path or a name"
            )
        return p
    cand = VEHICLE_DIR / f"{name_or_path}.toml"
    if not cand.is_file():
        raise VehicleFileError(f"unknown vehicle {str(name_or_path)!r}; known vehicles: {available()}")
    return cand


def read(name_or_path: str | Path) -> tuple[Path, dict[str, Any]]:
    """(path, parsed TOML table) of a vehicle file. VehicleFileError (one line) when missing or not TOML."""
    path = resolve(name_or_path)
    try:
        with path.open("rb") as fh:
            return path, tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        raise VehicleFileError(f"{path}: not valid TOML ({str(e).splitlines()[0]}); fix the syntax") from None
    except OSError as e:
        raise VehicleFileError(f"{path}: cannot read ({e.strerror})") from None


def kind_of(data: dict[str, Any], fname: str) -> str:
    """The `kind` of a parsed vehicle file ('underwater' when absent); VehicleFileError for another value."""
    kind = data.get("kind", "underwater")
    if kind not in KINDS:
        raise VehicleFileError(f"{fname}: kind {kind!r} is not one of {list(KINDS)}; fix `kind`")
    return str(kind)
