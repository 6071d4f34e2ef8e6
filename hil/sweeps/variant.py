"""The files of one run: the base tables read once (``load_base``) and a run's variant written and parsed
(``materialize``).

A variant is the base scenario and vehicle tables with the run's writes (hil.sweeps.paths). A changed
vehicle or model is written as TOML named by its content's hash (``<sha1>.toml``, written atomically, so
workers sharing a folder never see half a file and equal variants share one file) and the scenario points at
it: ``vehicle`` for the flown vehicle, ``[autopilot] vehicle`` for the autopilot's model. The scenario is
then parsed by its kind's parser, which refuses what is out of range with its one-line message.
"""

from __future__ import annotations

import copy
import hashlib
import os
import tempfile
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w

from hil.scenarios.delivery import KIND as DELIVERY_KIND
from hil.scenarios.delivery import parse_delivery
from hil.scenarios.model import ScenarioError, parse_scenario, resolve_vehicle, scenario_file
from hil.sweeps.paths import PathError, variant_tables
from vehicles.files import VehicleFileError, read
from vehicles.model import parse_vehicle
from vehicles.multicopter import parse_multicopter

KINDS = ("vehicle", DELIVERY_KIND)


class VariantError(ValueError):
    """A run's variant the scenario or vehicle parser refuses: one line."""


@dataclass(frozen=True)
class Base:
    """The base tables of a sweep (picklable: a task carries it to any worker, local or remote)."""

    kind: str
    scenario: dict[str, Any]  # the scenario file's table, its vehicle an absolute path
    vehicle: dict[str, Any]
    model: dict[str, Any] | None  # the scenario's own [autopilot] vehicle, if it has one
    source: str
    base_dir: str

    def tables(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "vehicle": self.vehicle, "model": self.model or self.vehicle}


def load_base(scenario: str) -> Base:
    """The base tables of a bundled scenario name or a scenario file; ScenarioError (one line)."""
    f, source, base_dir = scenario_file(scenario)
    try:
        data = tomllib.loads(f.read_bytes().decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{source}: not valid TOML ({e})") from None
    kind = str(data.get("kind", "vehicle"))
    if kind not in KINDS:
        raise ScenarioError(f"{source}: sweeps run scenarios of kind {' or '.join(KINDS)}, not {kind!r}")
    veh = str(data.get("vehicle", "quad-x" if kind == DELIVERY_KIND else ""))
    try:
        vpath, vdata = read(resolve_vehicle(veh, base_dir))
        data["vehicle"] = str(vpath.resolve())
        mdata = None
        ap = data.get("autopilot", {})
        if isinstance(ap, dict) and "vehicle" in ap:
            mpath, mdata = read(resolve_vehicle(str(ap["vehicle"]), base_dir))
            ap["vehicle"] = str(mpath.resolve())
    except VehicleFileError as e:
        raise ScenarioError(f"{source}: {e}") from None
    return Base(kind, data, vdata, mdata, source, str(base_dir))


def work_dir() -> Path:
    """A worker's folder for variant files (this machine's temp folder: remote workers write their own)."""
    d = Path(tempfile.gettempdir()) / f"hil-sweep-variants-{os.getuid()}"
    d.mkdir(parents=True, exist_ok=True)
    return d


def write_toml(folder: Path, table: dict[str, Any]) -> str:
    """The table as <sha1 of its text>.toml in folder (atomic; kept when it is there); its absolute path."""
    text = tomli_w.dumps(table)
    Path(folder).mkdir(parents=True, exist_ok=True)
    p = Path(folder) / f"{hashlib.sha1(text.encode()).hexdigest()[:16]}.toml"
    if not p.exists():
        tmp = p.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, p)
    return str(p.resolve())


def materialize(base: Base, writes: list[tuple[str, Any, str]], folder: Path | None = None):
    """The parsed scenario of one run (its files in folder, default work_dir()); VariantError (one line)."""
    try:
        t = variant_tables(base.tables() | {"model": base.model}, writes)
    except PathError as e:
        raise VariantError(str(e)) from None
    folder = folder or work_dir()
    scen = t["scenario"]
    parse_veh = parse_multicopter if base.kind == DELIVERY_KIND else parse_vehicle
    try:
        if t["vehicle_changed"]:
            parse_veh(copy.deepcopy(t["vehicle"]), "the sampled vehicle")
            scen["vehicle"] = write_toml(folder, t["vehicle"])
        if t["model_changed"]:
            parse_veh(copy.deepcopy(t["model"]), "the sampled autopilot model")
            scen.setdefault("autopilot", {})["vehicle"] = write_toml(folder, t["model"])
        if base.kind == DELIVERY_KIND:
            sc = parse_delivery(scen, base.source)
        else:
            sc = parse_scenario(scen, base.source, Path(base.base_dir))
    except (ScenarioError, VehicleFileError) as e:
        raise VariantError(str(e)) from None
    sc.text = tomli_w.dumps(scen)
    return sc
