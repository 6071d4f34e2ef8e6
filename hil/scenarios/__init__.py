"""Scenarios: TOML files that say what to fly and what to measure (the bundled ones live in this folder).

One entry: ``load(name_or_path)`` finds the file (a bundled name or a path), reads its ``kind`` ("vehicle"
when absent) and hands it to that kind's loader in KINDS. A new kind is a loader module beside model.py and
delivery.py, one line in KINDS, and its runner in hil.run.scenario_run.RUNNERS.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from hil.scenarios import delivery, model
from hil.scenarios.model import ScenarioError

# kind -> loader(name_or_path). `hil scenario list` shows the kinds in this order.
KINDS: dict[str, Callable[[str], Any]] = {
    delivery.KIND: delivery.load_delivery,
    "vehicle": model.load_scenario,
}


def kind_of(name_or_path: str | Path) -> str:
    """The kind of a bundled name or scenario file ("vehicle" when it has no `kind` or there is no such file:
    that loader then says what is wrong)."""
    try:
        f, _, _ = model.scenario_file(name_or_path)
    except ScenarioError:
        return "vehicle"
    return model.scenario_kind(f.read_bytes())


def load(name_or_path: str | Path):
    """The scenario a bundled name or a TOML path holds, parsed by its kind's loader. ScenarioError (one
    line) when unknown, bad, or of a kind nobody loads."""
    kind = kind_of(name_or_path)
    if kind not in KINDS:
        raise ScenarioError(f"{name_or_path}: unknown scenario kind {kind!r}; known: {', '.join(KINDS)}")
    return KINDS[kind](str(name_or_path))


def available() -> list[str]:
    """Names of the bundled scenarios, kind by kind in KINDS order, by name within a kind."""
    return [name for kind in KINDS for name in model.available_scenarios(kind)]
