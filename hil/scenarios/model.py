"""Scenario files: the data model of a deterministic run and its loader with one-line errors.

A scenario is a TOML file (bundled ones live in hil/scenarios/NAME.toml):

    name = "bluerov2-square"
    description = "4 m square at 2 m depth"
    vehicle = "bluerov2-heavy"          # bundled vehicle name or .toml path (vehicles.model)
    duration_s = 90.0                   # simulated s after the start (t = 0 at the start)
    warmup_s = 2.0                      # s held at the initial state before t = 0 (estimator settles)
    seed = 0                            # sensor noise seed (vehicle_sim.sensors.suite.SensorSuite)

    [controller]
    name = "pid"                        # autopilot.control.registry name
    h = 0.02                            # optional: the controller's own sample time, s
    gains = { PID_KP_Z = 30.0 }         # optional: named parameters (Controller.set_param)

    [autopilot]
    loop_rate_hz = 50.0                 # control loop rate (IMU rate comes from the vehicle file)
    water_density = 1025.0              # kg/m^3 for depth from pressure (WATER_RHO); default: the vehicle's
    vehicle = "model.toml"              # optional: the vehicle file the autopilot builds its model from (a
                                        # model error: hil.sweeps); default: the simulated vehicle

    [initial]
    eta = [0, 0, 0, 0, 0, 0]            # NED m, ZYX rad
    nu = [0, 0, 0, 0, 0, 0]             # body FRD m/s, rad/s

    # either a mission ...
    [mission]
    frame = "ned"                       # "ned": [north, east, depth] m; "geo": [lat deg, lon deg, depth m]
    speed_m_s = 0.25
    acceptance_radius_m = 0.3
    hold_s = 0.0                        # hold at each waypoint, s; or a list, one hold per waypoint
    waypoints = [[4, 0, 2], [4, 4, 2]]

    # ... or a reference path (on the HIL path it goes to the autopilot as OFFBOARD set-points over MAVLink)
    [reference]
    type = "steps"                      # steps | ramps | sine
    eta0 = [0, 0, 0, 0, 0, 0]           # steps / ramps: the first set-point (default: the initial eta)
    steps = [{ at_s = 5.0, eta = [0, 0, 1, 0, 0, 0] }]
    # ramps: the same list with over_s (s): the set-point moves linearly from the previous one to eta
    # during [at_s, at_s + over_s] (seed 002: depth 0 -> 0.8 m in 40 s); only the DOFs that change move
    # ramps = [{ at_s = 0.0, over_s = 40.0, eta = [0, 0, 0.8, 0, 0, 0] }]
    # sine: eta_r(t) = offset + rate t + amplitude sin(2 pi t / period_s + phase_rad), per DOF
    # yaw_along_path = true: psi_r follows the horizontal direction of motion
    # sine_path (seed 003): north x(t) with a speed ramp (x = v t^2 / (2 ramp_s) for t < ramp_s, then
    # v (t - ramp_s / 2)), east = amplitude_m sin(2 pi periods x / length_m), depth_m constant, heading
    # tangent to the path:
    # type = "sine_path"; length_m = 111; amplitude_m = 3.65; periods = 2; speed_m_s = 1; ramp_s = 10
    # depth_m = 2

    [[events]]                          # vehicle_sim.physics.events tables; times are relative to the start
    type = "payload"
    ...

    [metrics]
    dofs = ["x", "y", "z", "psi"]       # which DOFs get per-DOF figures (default all six)
    settle_band = [0.05, 0.05, 0.05, 0.05, 0.05, 0.05]   # m / rad, for settling and recovery time
    after_s = 0.0                       # ignore the first after_s seconds in RMSE/max/ITAE

Times: every time in a scenario (events' at_time_s, reference steps, metrics) is seconds after the start.
Errors: ScenarioError carries one line naming the file, the key and the fix (and the known names).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from autopilot.control.registry import available_controllers, make_controller
from vehicle_sim.physics.events import EventError, event_from_dict
from vehicles.files import VehicleFileError
from vehicles.files import available as available_vehicles
from vehicles.model import load_vehicle

DOF_NAMES = ("x", "y", "z", "phi", "theta", "psi")
TOP_KEYS = {
    "kind", "name", "description", "vehicle", "duration_s", "warmup_s", "seed", "controller", "autopilot",
    "initial", "mission", "reference", "events", "metrics",
}  # fmt: skip


class ScenarioError(ValueError):
    """A bad or unknown scenario: one line with what is wrong and how to fix it."""


# --------------------------------------------------------------------------------------------- model
@dataclass
class ControllerSpec:
    name: str = "pid"
    h: float | None = None  # s; None = the controller's default
    gains: dict[str, float] = field(default_factory=dict)


@dataclass
class MissionSpec:
    """Waypoints in NED (m, depth positive down) or geodetic (deg, deg, depth m)."""

    waypoints: np.ndarray  # (n, 3)
    frame: str = "ned"
    speed_m_s: float = 0.25
    acceptance_radius_m: float = 0.3
    hold_s: float | tuple[float, ...] = 0.0  # every waypoint's hold (s), or one per waypoint

    def holds(self) -> list[float]:
        """The hold (s) at each waypoint: a waypoint without one is passed without stopping (guidance)."""
        if isinstance(self.hold_s, tuple):
            return list(self.hold_s)
        return [float(self.hold_s)] * len(self.waypoints)

    def waypoints_ned(self, origin) -> np.ndarray:
        """(n, 3) NED metres from the geodetic origin (common.geo.GeoOrigin)."""
        if self.frame == "ned":
            return self.waypoints.copy()
        out = []
        for lat, lon, depth in self.waypoints:
            n, e, _ = origin.to_ned(float(lat), float(lon), 0.0)
            out.append((n, e, depth))
        return np.array(out, dtype=float)


@dataclass
class ReferenceSpec:
    type: str  # steps | ramps | sine
    eta0: np.ndarray | None = None
    steps: list[tuple[float, np.ndarray]] = field(default_factory=list)
    ramps: list[tuple[float, float, np.ndarray]] = field(default_factory=list)  # (at_s, over_s, eta)
    offset: np.ndarray = field(default_factory=lambda: np.zeros(6))
    rate: np.ndarray = field(default_factory=lambda: np.zeros(6))
    amplitude: np.ndarray = field(default_factory=lambda: np.zeros(6))
    period_s: np.ndarray = field(default_factory=lambda: np.ones(6))
    phase_rad: np.ndarray = field(default_factory=lambda: np.zeros(6))
    yaw_along_path: bool = False
    path: dict[str, float] = field(default_factory=dict)  # sine_path: length_m, amplitude_m, periods, ...


@dataclass
class MetricsSpec:
    dofs: list[str] = field(default_factory=lambda: list(DOF_NAMES))
    settle_band: np.ndarray = field(default_factory=lambda: np.array([0.05, 0.05, 0.05, 0.05, 0.05, 0.05]))
    after_s: float = 0.0


@dataclass
class Scenario:
    name: str
    vehicle: str
    duration_s: float
    controller: ControllerSpec = field(default_factory=ControllerSpec)
    description: str = ""
    warmup_s: float = 2.0
    seed: int = 0
    loop_rate_hz: float = 50.0
    water_density: float | None = None  # kg/m^3 the autopilot assumes; None = the vehicle file's rho
    autopilot_vehicle: str | None = None  # the vehicle file of the autopilot's model; None = `vehicle`
    eta0: np.ndarray = field(default_factory=lambda: np.zeros(6))
    nu0: np.ndarray = field(default_factory=lambda: np.zeros(6))
    mission: MissionSpec | None = None
    reference: ReferenceSpec | None = None
    events: list[dict[str, Any]] = field(
        default_factory=list
    )  # raw tables (vehicle_sim.physics.events format)
    metrics: MetricsSpec = field(default_factory=MetricsSpec)
    source: str = "<dict>"
    text: str = ""  # the TOML text as loaded (copied into run folders)
    kind: ClassVar[str] = "vehicle"  # the scenario file's `kind` (hil.scenarios.KINDS)

    def listing(self) -> tuple[str, str, str]:
        """(vehicle, controller, what it flies) for `hil scenario list`."""
        what = "mission" if self.mission is not None else f"reference ({self.reference.type})"
        veh = Path(self.vehicle).stem if self.vehicle.endswith(".toml") else self.vehicle
        return veh, self.controller.name, what

    def events_shifted(self, shift_s: float) -> list[dict[str, Any]]:
        """Event tables with at_time_s (a fault: at_s) moved by shift_s (scenario time -> simulator time)."""
        out = []
        for ev in self.events:
            ev = dict(ev)
            if "at_s" in ev:  # fault events (vehicle_sim.physics.events): at_s instead of a trigger table
                ev["at_s"] = float(ev["at_s"]) + shift_s
                out.append(ev)
                continue
            trig = dict(ev.get("trigger", {}))
            if "at_time_s" in trig:
                trig["at_time_s"] = float(trig["at_time_s"]) + shift_s
            ev["trigger"] = trig
            out.append(ev)
        return out


# --------------------------------------------------------------------------------------------- parsing
def _where(src: str, key: str) -> str:
    return f"{src}: {key}"


def _num(d: dict, key: str, src: str, default: float | None = None, positive=False, nonneg=False) -> float:
    if key not in d:
        if default is None:
            raise ScenarioError(f"{_where(src, key)} is missing (a number)")
        return float(default)
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ScenarioError(f"{_where(src, key)} must be a finite number, got {v!r}")
    if positive and v <= 0:
        raise ScenarioError(f"{_where(src, key)} must be > 0, got {v!r}")
    if nonneg and v < 0:
        raise ScenarioError(f"{_where(src, key)} must be >= 0, got {v!r}")
    return float(v)


def _vec(v: Any, n: int, what: str, allow_scalar: bool = False) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ScenarioError(f"{what} must be {n} numbers, got {v!r}") from None
    if allow_scalar and a.size == 1:
        a = np.full(n, float(a[0]))
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ScenarioError(f"{what} must be {n} finite numbers, got {v!r}")
    return a


def _table(d: dict, key: str, src: str, allowed: set[str]) -> dict:
    t = d.get(key, {})
    if not isinstance(t, dict):
        raise ScenarioError(f"{_where(src, key)} must be a table ([{key}])")
    extra = set(t) - allowed
    if extra:
        raise ScenarioError(f"{_where(src, key)}: unknown keys {sorted(extra)}; allowed {sorted(allowed)}")
    return t


def _parse_controller(d: dict, src: str) -> ControllerSpec:
    t = _table(d, "controller", src, {"name", "h", "gains"})
    name = str(t.get("name", "pid")).strip().lower()
    known = available_controllers()
    if name not in known:
        raise ScenarioError(f"{src}: unknown controller {name!r}; known: {', '.join(known)}")
    h = _num(t, "h", f"{src}: controller", positive=True) if "h" in t else None
    gains = t.get("gains", {})
    if not isinstance(gains, dict):
        raise ScenarioError(f"{src}: controller.gains must be a table of NAME = number")
    out = {}
    for k in gains:
        out[str(k)] = _num(gains, k, f"{src}: controller.gains")
    return ControllerSpec(name, h, out)


def _parse_mission(d: dict, src: str) -> MissionSpec:
    keys = {"frame", "speed_m_s", "acceptance_radius_m", "hold_s", "waypoints"}
    t = _table(d, "mission", src, keys)
    where = f"{src}: mission"
    frame = str(t.get("frame", "ned"))
    if frame not in ("ned", "geo"):
        raise ScenarioError(f"{where}.frame must be 'ned' or 'geo', got {frame!r}")
    wps = t.get("waypoints")
    if not isinstance(wps, list) or not wps:
        raise ScenarioError(f"{where}.waypoints must be a non-empty list of [north, east, depth]")
    arr = np.array([_vec(w, 3, f"{where}.waypoints[{i}]") for i, w in enumerate(wps)])
    speed = _num(t, "speed_m_s", where, 0.25, positive=True)
    if speed > 5.0:
        raise ScenarioError(f"{where}.speed_m_s must be in (0, 5] m/s, got {speed}")
    return MissionSpec(
        arr,
        frame,
        speed,
        _num(t, "acceptance_radius_m", where, 0.3, positive=True),
        _holds(t, where, len(arr)),
    )


def _holds(t: dict, where: str, n: int) -> float | tuple[float, ...]:
    """mission.hold_s: one number for every waypoint, or a list of n numbers >= 0 (one per waypoint)."""
    v = t.get("hold_s", 0.0)
    if not isinstance(v, list):
        return _num(t, "hold_s", where, 0.0, nonneg=True)
    if len(v) != n:
        raise ScenarioError(f"{where}.hold_s has {len(v)} holds for {n} waypoints: give one per waypoint")
    return tuple(_num({"hold_s": x}, "hold_s", f"{where}[{i}]", nonneg=True) for i, x in enumerate(v))


def _parse_reference(d: dict, src: str, eta0: np.ndarray) -> ReferenceSpec:
    path_keys = {"length_m", "amplitude_m", "periods", "speed_m_s", "ramp_s", "depth_m"}
    keys = path_keys | {"type", "eta0", "steps", "ramps", "offset", "rate", "amplitude", "period_s"}
    keys |= {"phase_rad", "yaw_along_path"}
    t = _table(d, "reference", src, keys)
    where = f"{src}: reference"
    typ = t.get("type")
    if typ not in ("steps", "ramps", "sine", "sine_path"):
        raise ScenarioError(f"{where}.type must be 'steps', 'ramps', 'sine' or 'sine_path', got {typ!r}")
    spec = ReferenceSpec(str(typ), yaw_along_path=bool(t.get("yaw_along_path", False)))
    if typ == "steps":
        spec.eta0 = _vec(t["eta0"], 6, f"{where}.eta0") if "eta0" in t else eta0.copy()
        steps = t.get("steps", [])
        if not isinstance(steps, list):
            raise ScenarioError(f"{where}.steps must be a list of {{ at_s = S, eta = [6 numbers] }}")
        last = -math.inf
        for i, s in enumerate(steps):
            if not isinstance(s, dict) or set(s) != {"at_s", "eta"}:
                raise ScenarioError(f"{where}.steps[{i}] must be {{ at_s = S, eta = [6 numbers] }}")
            at = _num(s, "at_s", f"{where}.steps[{i}]", nonneg=True)
            if at < last:
                raise ScenarioError(f"{where}.steps[{i}].at_s must not go back in time ({at} < {last})")
            last = at
            spec.steps.append((at, _vec(s["eta"], 6, f"{where}.steps[{i}].eta")))
    elif typ == "sine_path":
        defaults = {"length_m": 111.0, "amplitude_m": 3.65, "periods": 2.0, "speed_m_s": 1.0, "ramp_s": 10.0}
        for k in path_keys:
            spec.path[k] = _num(t, k, where, defaults.get(k, float(eta0[2])), nonneg=True)
        if spec.path["length_m"] <= 0 or spec.path["speed_m_s"] <= 0:
            raise ScenarioError(f"{where}: length_m and speed_m_s must be > 0")
    elif typ == "ramps":
        spec.eta0 = _vec(t["eta0"], 6, f"{where}.eta0") if "eta0" in t else eta0.copy()
        ramps = t.get("ramps", [])
        if not isinstance(ramps, list):
            raise ScenarioError(f"{where}.ramps must be a list of {{ at_s = S, over_s = S, eta = [6] }}")
        last = -math.inf
        for i, s in enumerate(ramps):
            if not isinstance(s, dict) or set(s) != {"at_s", "over_s", "eta"}:
                raise ScenarioError(f"{where}.ramps[{i}] must be {{ at_s = S, over_s = S, eta = [6] }}")
            at = _num(s, "at_s", f"{where}.ramps[{i}]", nonneg=True)
            over = _num(s, "over_s", f"{where}.ramps[{i}]", nonneg=True)
            if at < last:
                raise ScenarioError(f"{where}.ramps[{i}].at_s must not start before the previous ramp ends")
            last = at + over
            spec.ramps.append((at, over, _vec(s["eta"], 6, f"{where}.ramps[{i}].eta")))
    else:
        for key in ("offset", "rate", "amplitude", "phase_rad"):
            if key in t:
                setattr(spec, key, _vec(t[key], 6, f"{where}.{key}", allow_scalar=True))
        if "offset" not in t:
            spec.offset = eta0.copy()
        if "period_s" in t:
            spec.period_s = _vec(t["period_s"], 6, f"{where}.period_s", allow_scalar=True)
            if np.any(spec.period_s <= 0):
                raise ScenarioError(f"{where}.period_s must be > 0")
    return spec


def _parse_events(d: dict, src: str, vehicle=None) -> list[dict[str, Any]]:
    """The [[events]] tables, each checked by vehicle_sim.physics.events. With the vehicle: the events that
    change it (payload, buoyancy) are applied once at load time, timed ones in time order and the others
    after them in file order, so a release of more mass than the vehicle carries (or a payload that would
    break its mass matrix) is refused here, with the event's one-line reason, not when the event fires."""
    evs = d.get("events", [])
    if not isinstance(evs, list):
        raise ScenarioError(f"{src}: events must be an array of tables ([[events]])")
    built = []
    for ev in evs:
        try:
            built.append(event_from_dict(ev))
        except EventError as e:
            raise ScenarioError(f"{src}: {e}") from None
    if vehicle is not None:
        timed = sorted(
            (e for e in built if e.trigger.at_time_s is not None), key=lambda e: e.trigger.at_time_s
        )
        order = timed + [e for e in built if e.trigger.at_time_s is None]
        v = vehicle
        for e in order:
            try:
                v = e.apply_vehicle(v) or v
            except EventError as err:
                raise ScenarioError(f"{src}: events: {err} (refused at load time)") from None
    return [dict(ev) for ev in evs]


def _parse_metrics(d: dict, src: str) -> MetricsSpec:
    t = _table(d, "metrics", src, {"dofs", "settle_band", "after_s"})
    where = f"{src}: metrics"
    m = MetricsSpec()
    if "dofs" in t:
        dofs = [str(x) for x in t["dofs"]] if isinstance(t["dofs"], list) else None
        if not dofs or any(x not in DOF_NAMES for x in dofs):
            raise ScenarioError(f"{where}.dofs must be a list of {', '.join(DOF_NAMES)}")
        m.dofs = dofs
    if "settle_band" in t:
        m.settle_band = _vec(t["settle_band"], 6, f"{where}.settle_band", allow_scalar=True)
        if np.any(m.settle_band <= 0):
            raise ScenarioError(f"{where}.settle_band must be > 0")
    m.after_s = _num(t, "after_s", where, 0.0, nonneg=True)
    return m


def resolve_vehicle(vehicle: str, base_dir: Path | None) -> str:
    """A vehicle given as a relative .toml path is taken relative to the scenario file's folder (bundled
    scenarios: hil/scenarios, whose vehicles/ folder holds scenario-specific vehicle variants); the result is
    an absolute path so the simulator process finds the same file. Names are returned unchanged."""
    p = Path(vehicle)
    if (p.suffix == ".toml" or "/" in vehicle) and not p.is_absolute() and base_dir is not None:
        cand = Path(base_dir) / p
        if cand.is_file():
            return str(cand.resolve())
    return vehicle


def parse_scenario(data: dict[str, Any], source: str = "<dict>", base_dir: Path | None = None) -> Scenario:
    """Scenario from a parsed TOML table. Raises ScenarioError (one line) on any problem. base_dir: the
    folder relative vehicle paths are resolved against (the scenario file's folder)."""

    src = source
    if not isinstance(data, dict):
        raise ScenarioError(f"{src}: a scenario must be a TOML table")
    extra = set(data) - TOP_KEYS
    if extra:
        raise ScenarioError(f"{src}: unknown keys {sorted(extra)}; allowed {sorted(TOP_KEYS)}")
    vehicle = data.get("vehicle")
    if not isinstance(vehicle, str) or not vehicle:
        raise ScenarioError(f"{src}: vehicle is missing; known: {', '.join(available_vehicles())}")
    vehicle = resolve_vehicle(vehicle, base_dir)
    try:
        load_vehicle(vehicle)
    except VehicleFileError as e:
        if vehicle in available_vehicles() or vehicle.endswith(".toml"):
            raise ScenarioError(f"{src}: vehicle {vehicle!r}: {e}") from None
        raise ScenarioError(
            f"{src}: unknown vehicle {vehicle!r}; known: {', '.join(available_vehicles())}"
        ) from None
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"{src}: seed must be an integer >= 0, got {seed!r}")
    init = _table(data, "initial", src, {"eta", "nu"})
    eta0 = _vec(init["eta"], 6, f"{src}: initial.eta") if "eta" in init else np.zeros(6)
    nu0 = _vec(init["nu"], 6, f"{src}: initial.nu") if "nu" in init else np.zeros(6)
    ap = _table(data, "autopilot", src, {"loop_rate_hz", "water_density", "vehicle"})
    sc = Scenario(
        name=str(data.get("name", Path(source).stem)),
        description=str(data.get("description", "")),
        vehicle=vehicle,
        duration_s=_num(data, "duration_s", src, positive=True),
        warmup_s=_num(data, "warmup_s", src, 2.0, nonneg=True),
        seed=seed,
        loop_rate_hz=_num(ap, "loop_rate_hz", f"{src}: autopilot", 50.0, positive=True),
        water_density=_num(ap, "water_density", f"{src}: autopilot", positive=True)
        if "water_density" in ap
        else None,
        controller=_parse_controller(data, src),
        eta0=eta0,
        nu0=nu0,
        events=_parse_events(data, src, load_vehicle(vehicle)),
        metrics=_parse_metrics(data, src),
        source=source,
    )
    if "vehicle" in ap:
        sc.autopilot_vehicle = _model_vehicle(str(ap["vehicle"]), base_dir, src)
    if ("mission" in data) == ("reference" in data):
        raise ScenarioError(f"{src}: give exactly one of [mission] or [reference]")
    if "mission" in data:
        sc.mission = _parse_mission(data, src)
    else:
        sc.reference = _parse_reference(data, src, eta0)
    _check_gains(sc)
    return sc


def _model_vehicle(vehicle: str, base_dir: Path | None, src: str) -> str:
    """[autopilot] vehicle: the file the autopilot's model is built from, resolved like `vehicle`."""
    vehicle = resolve_vehicle(vehicle, base_dir)
    try:
        load_vehicle(vehicle)
    except VehicleFileError as e:
        raise ScenarioError(f"{src}: autopilot.vehicle {vehicle!r}: {e}") from None
    return vehicle


def _check_gains(sc: Scenario) -> None:
    """Unknown or out-of-range gain names fail at load time, not mid-run."""

    ctrl = make_controller(sc.controller.name, load_vehicle(sc.autopilot_vehicle or sc.vehicle))
    known = [p.name for p in ctrl.params()]
    for k, v in sc.controller.gains.items():
        if k not in known:
            raise ScenarioError(
                f"{sc.source}: controller {sc.controller.name} has no gain {k!r}; known: {', '.join(known)}"
            )
        try:
            ctrl.set_param(k, v)
        except ValueError as e:
            raise ScenarioError(f"{sc.source}: controller.gains: {e}") from None


# --------------------------------------------------------------------------------------------- lookup
def bundled_dir():
    return resources.files("hil") / "scenarios"


def scenario_kind(raw: bytes) -> str:
    """The `kind` of a scenario file's text: "vehicle" (this module's format, the default) or another runner's
    (e.g. "multicopter-delivery", hil.scenarios.delivery)."""
    try:
        kind = tomllib.loads(raw.decode("utf-8")).get("kind", "vehicle")
    except (tomllib.TOMLDecodeError, UnicodeDecodeError):
        return "vehicle"  # load_scenario says what is wrong
    return str(kind)


def available_scenarios(kind: str = "vehicle") -> list[str]:
    """Names of the bundled scenarios (hil/scenarios/*.toml) of one kind (default: this module's format)."""
    d = bundled_dir()
    try:
        files = [p for p in d.iterdir() if p.name.endswith(".toml")]
    except (FileNotFoundError, NotADirectoryError):
        return []
    return sorted(p.name[:-5] for p in files if scenario_kind(p.read_bytes()) == kind)


def scenario_file(name_or_path: str | Path) -> tuple[Path, str, Path]:
    """The file a bundled name or a path means: (file, source name for messages, folder relative paths in it
    start from). A .toml suffix, a slash or an existing path is a path; anything else a bundled name.
    ScenarioError (one line) when there is no such file."""
    text = str(name_or_path)
    p = Path(text)
    if p.suffix == ".toml" or p.exists() or "/" in text:
        if not p.is_file():
            raise ScenarioError(f"scenario file {text} not found")
        return p, str(p), p.resolve().parent
    f = bundled_dir() / f"{text}.toml"
    if not f.is_file():
        known = available_scenarios()
        raise ScenarioError(
            f"unknown scenario {text!r}; known: {', '.join(known) or '(none)'} (or give a .toml path)"
        )
    return Path(str(f)), f"{text}.toml", Path(str(bundled_dir()))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A bundled scenario by name, or a TOML file by path. ScenarioError (one line) when unknown or bad."""
    f, source, base_dir = scenario_file(name_or_path)
    raw = f.read_bytes()
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{source}: not valid TOML ({e})") from None
    if data.get("kind", "vehicle") != "vehicle":
        raise ScenarioError(
            f"{source}: a {data.get('kind')!r} scenario, not a vehicle scenario; "
            "run it with `hil scenario run`"
        )
    sc = parse_scenario(data, source, base_dir)
    sc.text = raw.decode("utf-8")
    return sc
