"""Dotted paths over the tables a run is built from: pure functions on parsed TOML dicts, no I/O.

A path starts with its root and walks keys and list indices:

    scenario.events[0].mass_kg            the scenario file (hil.scenarios)
    scenario.controller.gains.PID_KP_Z
    vehicle.rigid_body.mass_kg            the vehicle file both the simulator and the autopilot read
    model.hydrodynamics.added_mass[2]     the autopilot's copy only: a model error (the simulator keeps the
                                          vehicle; the scenario's [autopilot] vehicle points at the copy)

``resolve`` checks a path against the base tables (every key and index must exist, except a new gain under
``controller.gains``, which the scenario parser checks against the controller's parameters) and ``apply``
writes a value at it, set, scaled or added (``MODES``).
"""

from __future__ import annotations

import copy
import math
import re
from typing import Any

ROOTS = ("scenario", "vehicle", "model")
MODES = ("set", "scale", "add")
# model-only errors are errors of what the controller believes about the body and the water
MODEL_TABLES = ("rigid_body", "hydrodynamics")
_TOKEN = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


class PathError(ValueError):
    """A path that does not parse or does not exist in its base table: one line naming it."""


def parse_path(text: str) -> tuple[str, tuple[str | int, ...]]:
    """(root, steps) of "root.key[i].key"; PathError when it is not one."""
    s = str(text).strip()
    root, _, rest = s.partition(".")
    if root not in ROOTS or not rest:
        raise PathError(f"path {text!r}: must start with one of {', '.join(r + '.' for r in ROOTS)}")
    steps: list[str | int] = []
    pos = 0
    while pos < len(rest):
        if steps and rest[pos] == ".":
            pos += 1
        m = _TOKEN.match(rest, pos)
        if m is None:
            raise PathError(f"path {text!r}: cannot read it at {rest[pos:]!r} (keys and [index] only)")
        steps.append(m.group(1) if m.group(1) is not None else int(m.group(2)))
        pos = m.end()
    if root == "model" and steps[0] not in MODEL_TABLES:
        raise PathError(f"path {text!r}: a model error goes under model.{' or model.'.join(MODEL_TABLES)}")
    return root, tuple(steps)


def _gain_slot(steps: tuple[str | int, ...], i: int) -> bool:
    return i == len(steps) - 1 and steps[:i] == ("controller", "gains")


def resolve(text: str, tables: dict[str, Any]) -> Any:
    """The base value at a path (None for a gain the scenario does not set yet); PathError naming the first
    step that does not exist."""
    root, steps = parse_path(text)
    node = tables[root]
    for i, step in enumerate(steps):
        if isinstance(step, int):
            if not isinstance(node, list) or step >= len(node):
                n = len(node) if isinstance(node, list) else 0
                raise PathError(f"path {text!r}: no [{step}] (there are {n})")
        elif not isinstance(node, dict) or step not in node:
            if isinstance(node, dict) and (_gain_slot(steps, i) or (steps[:1] == ("controller",) and i == 1)):
                return None  # a gain (or the gains table) the scenario leaves at the controller's default
            known = sorted(node) if isinstance(node, dict) else []
            raise PathError(f"path {text!r}: no key {step!r} here; known: {', '.join(map(str, known))}")
        node = node[step]
    return node


def combine(base: Any, value: Any, mode: str, where: str) -> Any:
    """The value written at a path: `value` (set), base * value (scale) or base + value (add); a list base
    is scaled or shifted element by element (a scalar value) or pairwise (a list of its length)."""
    if mode == "set":
        return value
    if mode not in MODES:
        raise PathError(f"{where}: mode must be one of {', '.join(MODES)}, got {mode!r}")
    if isinstance(base, list):
        vals = value if isinstance(value, list) else [value] * len(base)
        if len(vals) != len(base):
            raise PathError(f"{where}: {len(vals)} values for a list of {len(base)}")
        return [combine(b, v, mode, where) for b, v in zip(base, vals)]
    if isinstance(base, bool) or not isinstance(base, int | float) or not _number(value):
        raise PathError(f"{where}: mode {mode} needs a number (or a list of numbers) there, got {base!r}")
    return base * value if mode == "scale" else base + value


def _number(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)


def apply(tables: dict[str, Any], text: str, value: Any, mode: str = "set") -> None:
    """Write value at the path into tables (in place): set, scaled or added to the base value there."""
    root, steps = parse_path(text)
    node = tables[root]
    for step in steps[:-1]:
        if isinstance(node, dict) and step not in node:
            node[step] = {}  # the [controller] gains table a scenario leaves out
        node = node[step]
    last = steps[-1]
    base = node[last] if (isinstance(node, list) or last in node) else None
    if base is None and mode != "set":
        raise PathError(f"path {text!r}: mode {mode} needs a value in the base file there")
    node[last] = combine(base, value, mode, f"path {text!r}")


def variant_tables(base: dict[str, Any], writes: list[tuple[str, Any, str]]) -> dict[str, Any]:
    """Fresh copies of the base tables (scenario, vehicle, model) with the writes (path, value, mode)
    applied in order; the model starts from the vehicle as changed by the vehicle writes (a model error is
    an error on top of the vehicle flown). Keys "vehicle_changed" / "model_changed" say which files differ."""
    scen = copy.deepcopy(base["scenario"])
    veh = copy.deepcopy(base["vehicle"])
    roots = [parse_path(p)[0] for p, _, _ in writes]
    tables = {"scenario": scen, "vehicle": veh, "model": None}
    for (p, v, mode), root in zip(writes, roots):
        if root != "model":
            apply(tables, p, v, mode)
    if "model" in roots:
        tables["model"] = copy.deepcopy(base["model"] if base.get("model") is not None else veh)
        for (p, v, mode), root in zip(writes, roots):
            if root == "model":
                apply(tables, p, v, mode)
    elif base.get("model") is not None:
        tables["model"] = copy.deepcopy(base["model"])
    tables["vehicle_changed"] = "vehicle" in roots
    tables["model_changed"] = "model" in roots
    return tables
