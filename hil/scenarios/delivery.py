"""Multicopter delivery scenarios (kind = "multicopter-delivery"): the seed-004 delivery as a scenario file.

    kind = "multicopter-delivery"
    name = "seed004-delivery"
    description = "..."
    vehicle = "quad-x"                  # a multicopter vehicle file (vehicles.multicopter)
    duration_s = 24.0
    [reference]                         # seed 004 section 5: from the ground through the checkpoints
    checkpoints_zup_m = [[0, 0, 5], [1, 0, 5], [1, 1, 5], [0, 1, 5], [0, 0, 5]]   # paper z-up (x, y, z)
    leg_s = 4.0                         # one minimum-jerk leg per checkpoint
    psi_r = 0.0                         # rad
    [wind]                              # vehicle_sim.physics.wind: none | paper | constant | dryden
    model = "paper"
    [[events]]                          # the releases (Table 1; times of shared/seeds/READINGS.md)
    type = "release"
    at_s = 8.0
    payload = "m1"                      # optional: which payload (default: the next attached one)
    [[runs]]                            # one flight per run, same plant and wind; the first is the main one
    label = "adaptive + disturbance observer"
    controller = "stsmc"                # autopilot.control.registry name (stsmc or quad_pid)
    gains = { STS_DIST = 1 }
    notify_release = true               # the mission tells the controller when it releases (default true)
    [metrics]
    tolerance = 0.05                    # relative mass error band
    converge_within_s = 2.0             # "within 5 % within 2 s after each release"
    window_after_s = 2.0                # max error windows start this long after each release

This module is the loader (parse_delivery, load_delivery: a DeliveryScenario, ScenarioError with one line);
hil.run.delivery runs it (`hil scenario run seed004-delivery`: in process, or `--path hil` through the real
stack) and writes its run folder.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from autopilot.control.registry import available_controllers, make_controller
from hil.scenarios.model import ControllerSpec, Scenario, ScenarioError, scenario_file
from vehicle_sim.physics.wind import wind_from_table
from vehicles.files import VehicleFileError
from vehicles.multicopter import load_multicopter

KIND = "multicopter-delivery"
TOP = {
    "kind",
    "name",
    "description",
    "vehicle",
    "duration_s",
    "reference",
    "wind",
    "events",
    "runs",
    "metrics",
}


@dataclass
class RunSpec:
    label: str
    controller: str = "stsmc"
    gains: dict[str, float] = field(default_factory=dict)
    notify_release: bool = True


@dataclass
class DeliveryScenario(Scenario):
    """A Scenario (name, vehicle, duration, description; controller: the main run's; events: the release
    tables) with what a delivery flight adds: the checkpoints and their minimum-jerk legs, the wind, the
    releases in time order, several runs over the same plant and wind, and the mass-estimate metrics."""

    checkpoints: list[tuple[float, float, float]] = field(default_factory=list)  # paper z-up (x, y, z) m
    leg_s: float = 4.0
    psi_r: float = 0.0
    wind: dict[str, Any] | None = None
    releases: list[tuple[float, str | None]] = field(default_factory=list)  # (at s, payload or None)
    runs: list[RunSpec] = field(default_factory=list)
    tolerance: float = 0.05
    converge_within_s: float = 2.0
    window_after_s: float = 2.0
    kind: ClassVar[str] = KIND  # the scenario file's `kind` (hil.scenarios.KINDS)

    def listing(self) -> tuple[str, str, str]:
        """(vehicle, controller, what it flies) for `hil scenario list`."""
        return self.vehicle, self.runs[0].controller if self.runs else "-", "delivery"


def _num(d: dict, key: str, src: str, default: float | None = None, positive: bool = False) -> float:
    v = d.get(key, default)
    if v is None:
        raise ScenarioError(f"{src}: {key} is missing")
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or (positive and v <= 0):
        raise ScenarioError(
            f"{src}: {key} must be a {'positive ' if positive else ''}finite number, got {v!r}"
        )
    return float(v)


def _parse_releases(
    data: dict[str, Any], src: str, vehicle: str, names: list[str]
) -> list[tuple[float, str | None]]:
    """The release events as (at s, payload or None), refused at load time when they name an unknown
    payload, release more payloads than the vehicle carries or one payload twice (each would fail only when
    the event fires)."""
    releases: list[tuple[float, str | None]] = []
    for i, ev in enumerate(data.get("events", [])):
        w = f"{src}: events[{i}]"
        if ev.get("type") != "release":
            raise ScenarioError(f"{w}: type must be 'release', got {ev.get('type')!r}")
        payload = ev.get("payload")
        if payload is not None and payload not in names:
            raise ScenarioError(f"{w}: payload {payload!r} is not in {vehicle}; its payloads: {names}")
        releases.append((_num(ev, "at_s", w), payload))
    if len(releases) > len(names):
        raise ScenarioError(f"{src}: {len(releases)} releases but {vehicle} carries {len(names)} payloads")
    named = [p for _, p in releases if p is not None]
    twice = sorted({p for p in named if named.count(p) > 1})
    if twice:  # a payload released twice would release more mass than the vehicle carries, at fire time
        raise ScenarioError(f"{src}: payload(s) {', '.join(twice)} released more than once; each leaves once")
    return releases


def parse_delivery(data: dict[str, Any], source: str = "<dict>") -> DeliveryScenario:
    """DeliveryScenario from a parsed TOML table; ScenarioError (one line) on any problem."""

    src = source
    extra = set(data) - TOP
    if extra:
        raise ScenarioError(f"{src}: unknown keys {sorted(extra)}; allowed {sorted(TOP)}")
    vehicle = data.get("vehicle", "quad-x")
    try:
        model = load_multicopter(vehicle)
    except VehicleFileError as e:
        raise ScenarioError(f"{src}: vehicle {vehicle!r}: {e}") from None
    ref = data.get("reference", {})
    cps = ref.get("checkpoints_zup_m")
    try:
        checkpoints = [tuple(float(x) for x in cp) for cp in cps]
        assert checkpoints and all(len(cp) == 3 and all(map(math.isfinite, cp)) for cp in checkpoints)
    except (TypeError, ValueError, AssertionError):
        raise ScenarioError(
            f"{src}: reference.checkpoints_zup_m must be a list of [x, y, z] (m, z up), got {cps!r}"
        ) from None
    try:
        wind_from_table(data.get("wind"), f"{src}: [wind]")
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    releases = _parse_releases(data, src, vehicle, [p.name for p in model.payloads])
    runs = []
    for i, r in enumerate(data.get("runs", [{"label": "stsmc"}])):
        w = f"{src}: runs[{i}]"
        ctrl = str(r.get("controller", "stsmc"))
        if ctrl not in available_controllers():
            raise ScenarioError(
                f"{w}: unknown controller {ctrl!r}; known: {', '.join(available_controllers())}"
            )
        gains = r.get("gains", {})
        if not isinstance(gains, dict):
            raise ScenarioError(f"{w}: gains must be a table of NAME = number")
        runs.append(
            RunSpec(str(r.get("label", ctrl)), ctrl, dict(gains), bool(r.get("notify_release", True)))
        )
    met = data.get("metrics", {})
    sc = DeliveryScenario(
        name=str(data.get("name", Path(source).stem)),
        description=str(data.get("description", "")),
        vehicle=vehicle,
        duration_s=_num(data, "duration_s", src, positive=True),
        controller=ControllerSpec(runs[0].controller, gains=dict(runs[0].gains))
        if runs
        else ControllerSpec(),
        events=[dict(ev) for ev in data.get("events", [])],
        checkpoints=checkpoints,
        leg_s=_num(ref, "leg_s", f"{src}: [reference]", 4.0, positive=True),
        psi_r=_num(ref, "psi_r", f"{src}: [reference]", 0.0),
        wind=data.get("wind"),
        releases=sorted(releases, key=lambda r: r[0]),
        runs=runs,
        tolerance=_num(met, "tolerance", f"{src}: [metrics]", 0.05, positive=True),
        converge_within_s=_num(met, "converge_within_s", f"{src}: [metrics]", 2.0, positive=True),
        window_after_s=_num(met, "window_after_s", f"{src}: [metrics]", 2.0, positive=True),
        source=source,
    )
    for spec in sc.runs:  # unknown gains fail at load time, not mid-run
        try:
            run_controller(spec, model)
        except ValueError as e:
            raise ScenarioError(f"{src}: run {spec.label!r}: {e}") from None
    return sc


def load_delivery(name_or_path: str) -> DeliveryScenario:
    """A delivery scenario by bundled name or path (hil.scenarios.model.scenario_file finds it)."""
    p, _, _ = scenario_file(name_or_path)
    raw = p.read_bytes()
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{p.name}: not valid TOML ({e})") from None
    sc = parse_delivery(data, p.name)
    sc.text = raw.decode("utf-8")
    return sc


def run_controller(spec: RunSpec, model):
    """The controller of one run, made for the multicopter model with the run's gains (ValueError: a gain
    the controller does not have)."""
    c = make_controller(spec.controller, model)
    known = {p.name for p in c.params()}
    for k, v in spec.gains.items():
        if k not in known:
            raise ValueError(
                f"controller {spec.controller} has no gain {k!r}; known: {', '.join(sorted(known))}"
            )
        c.set_param(k, float(v))
    return c
