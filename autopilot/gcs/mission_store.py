"""The uploaded mission, kept on disk so a restarted autopilot has it again (as PX4's dataman and ArduPilot's
EEPROM do).

A JSON file ``{"version": 1, "items": [{MISSION_ITEM_INT fields in wire units}, ...]}`` next to the parameter
file, written atomically (temp file, fsync, rename: after kill -9 or a power cut it holds the old or the new
mission, never a torn one) and only when the mission changed. A restart loads the mission but never the armed
state or the mode: the vehicle comes back disarmed, its mission not started.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

from autopilot.gcs.params import write_json_atomic
from autopilot.guidance.mission_items import MissionItem

VERSION = 1
_FIELDS = [f.name for f in dataclasses.fields(MissionItem)]
_INT_FIELDS = {"seq", "frame", "command", "current", "autocontinue", "x", "y", "mission_type"}


class MissionStoreError(ValueError):
    """The mission file is unreadable or invalid (one line: which file and why)."""


def mission_path(param_file: str | Path) -> Path:
    """Where the mission of a parameter file lives: ``<param_file>.mission.json``."""
    pf = Path(param_file)
    return pf.with_name(pf.name + ".mission.json")


def item_to_dict(item: MissionItem) -> dict:
    return dataclasses.asdict(item)


def item_from_dict(d: object) -> MissionItem:
    """A MissionItem from its stored dict; MissionStoreError when a field is missing or of the wrong kind."""
    if not isinstance(d, dict):
        raise MissionStoreError(f"item {d!r} is not an object")
    kw = {}
    for name in _FIELDS:
        if name not in d:
            raise MissionStoreError(f"item without field {name!r}")
        v = d[name]
        if name in _INT_FIELDS:
            if not isinstance(v, int) or isinstance(v, bool):
                raise MissionStoreError(f"item field {name} must be an integer, got {v!r}")
        elif not isinstance(v, int | float) or isinstance(v, bool):
            raise MissionStoreError(f"item field {name} must be a number, got {v!r}")
        kw[name] = v if name in _INT_FIELDS else float(v)
    return MissionItem(**kw)


class MissionStore:
    """Load and save one mission file (see module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._saved: list[MissionItem] | None = None

    def load(self) -> list[MissionItem]:
        """The stored mission ([] when there is no file). MissionStoreError (one line) when it is broken."""
        try:
            raw = json.loads(self.path.read_text())
        except FileNotFoundError:
            self._saved = []
            return []
        except (OSError, ValueError) as exc:
            raise MissionStoreError(f"mission file {self.path}: unreadable ({exc})") from None
        if (
            not isinstance(raw, dict)
            or raw.get("version") != VERSION
            or not isinstance(raw.get("items"), list)
        ):
            raise MissionStoreError(f"mission file {self.path}: not a version {VERSION} mission")
        try:
            items = [item_from_dict(d) for d in raw["items"]]
        except MissionStoreError as exc:
            raise MissionStoreError(f"mission file {self.path}: {exc}") from None
        if [it.seq for it in items] != list(range(len(items))):
            raise MissionStoreError(f"mission file {self.path}: items out of sequence")
        self._saved = list(items)
        return items

    def save(self, items: list[MissionItem]) -> bool:
        """Write `items` atomically unless they are what the file already holds; True when written.
        Raises OSError when the file cannot be written (the caller reports it)."""
        items = list(items)
        if self._saved is not None and _same(items, self._saved):
            return False
        write_json_atomic(self.path, {"version": VERSION, "items": [item_to_dict(i) for i in items]})
        self._saved = items
        return True


def _same(a: list[MissionItem], b: list[MissionItem]) -> bool:
    """Equal missions, NaN fields (MAVSDK's 'unset' yaw) counting as equal to NaN."""

    def key(it: MissionItem) -> tuple:
        return tuple("nan" if isinstance(v, float) and math.isnan(v) else v for v in dataclasses.astuple(it))

    return len(a) == len(b) and all(key(x) == key(y) for x, y in zip(a, b))
