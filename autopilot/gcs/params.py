"""Parameter registry: every gain and setting the GCS may read and write, with bounds and persistence.

The loop fills it from `Controller.params()` (autopilot.types.ParamSpec) and its own vehicle settings (e.g.
CTRL_TYPE). Values are floats in the unit of each spec (SI). Names are at most 16 characters (MAVLink
param_id). The store is a JSON file ``{"NAME": value, ..., "_format": 2}`` written atomically (temp file in
the same directory, fsync, rename), so a crash never leaves a half-written file and a restart keeps values.

Pure apart from `load`/`save`.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from autopilot.control.registry import ctrl_type_from_format1
from autopilot.types import ParamError, ParamSpec

# The file's format, kept under this key: 1 (no key) CTRL_TYPE is an index into the sorted controller names of
# that time; 2 CTRL_TYPE is the controller's registry id (autopilot.control.registry). A format-1 file is
# upgraded when read.
FORMAT_KEY = "_format"
FILE_FORMAT = 2


class HasParams(Protocol):
    """What a controller offers (autopilot.control.Controller)."""

    def params(self) -> list[ParamSpec]: ...
    def get_param(self, name: str) -> float: ...
    def set_param(self, name: str, value: float) -> None: ...


@dataclass
class _Entry:
    spec: ParamSpec
    value: float
    getter: Callable[[], float] | None
    setter: Callable[[float], None] | None


class ParamRegistry:
    """Ordered set of named parameters (index = order of registration, stable for PARAM_REQUEST_READ)."""

    MAX_NAME = 16

    def __init__(self, path: str | Path | None = None) -> None:
        self.path = Path(path) if path is not None else None
        self._entries: dict[str, _Entry] = {}
        self._order: list[str] = []
        self._stored: dict[str, float] = {}
        if self.path is not None and self.path.exists():
            self._stored = self._read_file(self.path)

    # --- registration -------------------------------------------------------------------------------
    def add(
        self,
        spec: ParamSpec,
        getter: Callable[[], float] | None = None,
        setter: Callable[[float], None] | None = None,
    ) -> None:
        """Register a parameter. A stored value from the file (if valid) is applied at once.

        `setter` may raise ValueError with a one-line reason to refuse a value.
        """
        name = str(spec.name)
        if not name or len(name) > self.MAX_NAME or not name.isascii():
            raise ValueError(f"parameter name {name!r} must be 1..{self.MAX_NAME} ASCII characters")
        if name in self._entries:
            raise ValueError(f"parameter {name} registered twice")
        value = float(getter()) if getter is not None else float(spec.default)
        self._entries[name] = _Entry(spec, value, getter, setter)
        self._order.append(name)
        if name in self._stored:
            try:
                self.set(name, self._stored[name], persist=False)
            except ParamError:
                pass  # a stored value that is no longer valid: keep the default

    def add_controller(self, controller: HasParams) -> None:
        """Register every parameter of a controller, routed to its get_param / set_param."""
        for spec in controller.params():
            self.add(
                spec,
                getter=lambda n=spec.name: controller.get_param(n),
                setter=lambda v, n=spec.name: controller.set_param(n, v),
            )

    # --- access ---------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._order)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def names(self) -> list[str]:
        return list(self._order)

    def index(self, name: str) -> int:
        return self._order.index(name)

    def name_at(self, index: int) -> str:
        if not 0 <= index < len(self._order):
            raise ParamError(f"no parameter with index {index}")
        return self._order[index]

    def spec(self, name: str) -> ParamSpec:
        return self._entry(name).spec

    def get(self, name: str) -> float:
        e = self._entry(name)
        if e.getter is not None:
            try:
                e.value = float(e.getter())
            except Exception:  # a broken getter must not break the GCS face; keep the last value
                pass
        return e.value

    def set(self, name: str, value: float, persist: bool = True) -> float:
        """Validate and apply a value; returns the value now in force. Raises ParamError (state unchanged)."""
        e = self._entry(name)
        v = e.spec.check(value)
        if e.setter is not None:
            try:
                e.setter(v)
            except ValueError as exc:
                raise ParamError(f"{name}: {exc}") from None
        e.value = v
        if e.getter is not None:
            e.value = self.get(name)
        changed = self._stored.get(name) != e.value
        self._stored[name] = e.value
        if persist and (changed or (self.path is not None and not self.path.exists())):
            self.save()  # an unchanged value is not rewritten (a PARAM_SET flood costs no disk writes)
        return e.value

    def values(self) -> dict[str, float]:
        return {n: self.get(n) for n in self._order}

    def _entry(self, name: str) -> _Entry:
        try:
            return self._entries[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    # --- persistence ------------------------------------------------------------------------------
    def save(self) -> None:
        """Write all values (plus stored values of parameters not registered now) atomically."""
        if self.path is None:
            return
        data = dict(self._stored)
        data.update(self.values())
        data[FORMAT_KEY] = FILE_FORMAT
        write_json_atomic(self.path, data)

    @staticmethod
    def _read_file(path: Path) -> dict[str, float]:
        try:
            raw = json.loads(path.read_text())
        except (OSError, ValueError):
            return {}
        if not isinstance(raw, dict):
            return {}
        fmt = raw.pop(FORMAT_KEY, 1)
        out: dict[str, float] = {}
        for k, v in raw.items():
            if isinstance(k, str) and isinstance(v, int | float) and math.isfinite(float(v)):
                out[k] = float(v)
        if fmt == 1 and "CTRL_TYPE" in out:
            out["CTRL_TYPE"] = ctrl_type_from_format1(out["CTRL_TYPE"])
        return out


def write_json_atomic(path: Path, data: dict, fsync: bool = True) -> None:
    """Write JSON to `path` through a temp file in the same directory and an atomic rename.

    A reader (or the next start after kill -9) sees the old or the new complete file, never a torn one.
    fsync=False skips the flush to the disk: still atomic against a crash of the process (the page cache
    survives it), not against a power cut; for frequently rewritten status files."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=1, sort_keys=True)
            f.write("\n")
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
