"""Scenario events as data: payload pick-up/release, buoyancy change, kick, current, Markov bias, fault.

Each event is a dataclass built from a dict (a TOML table of a scenario file) by ``event_from_dict``:

    [[events]]
    type = "payload"          # payload | buoyancy | kick | current | markov_bias
    name = "pick sample at A'"
    action = "pickup"         # or "release"
    mass_kg = 10.0
    position_m = [0.6, 0.0, 0.25]   # body FRD, where the payload's CG sits (m)
    volume_m3 = 0.004
    added_mass_delta = [6.3, 15.4, 0.115, 0.115, 0.261, 0.276]   # seed 000 (88)
    trigger = { at_position_ned = [10.0, 5.0, 20.0], radius_m = 0.5 }  # or at_time_s / on_command

Physics of each (body FRD about CO, SI):
- payload (seed 000 section 7: +10 kgf at A', -20 kgf at B'): m' = m +- dm; r_g' = (m r_g +- dm r_p) / m';
  I_o' = I_o +- (I_p + dm (|r_p|^2 I - r_p r_p')) (parallel axes); V' = V +- V_p,
  r_b' = (V r_b +- V_p r_p) / V';
  M_A' = M_A +- added_mass_delta.
- buoyancy (seed 002: +0.2 N): V' = V + dB / (rho g); optional position moves the CB as a point volume.
- kick (seed 002): a body wrench (6, N / N m) added for duration_s from the firing time.
- current: sets the NED current (m/s).
- markov_bias (seed 003): starts a vehicle_sim.physics.environment.MarkovBias added to the disturbance wrench.
- fault: a vehicle_sim.faults.board spec started on the runner's FaultBoard (``EventRunner.faults``)::

    [[events]]
    type = "fault"
    target = "pressure"       # imu | pressure | nav | esc | thruster | can | leak
    mode = "freeze"           # see vehicle_sim.faults.board.TARGET_MODES; "clear" ends one
    at_s = 5.0                # when (s; or a trigger table instead)
    duration_s = 3.0          # 0 / omitted = until cleared
    index = 2                 # esc / thruster only: 0-based thruster position
    magnitude = 5000.0        # spike / bias only, SI (Pa here)

EventRunner applies them to a vehicle_sim.physics.dynamics.Plant (I/O-free: it only calls plant methods).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vehicle_sim.faults.board import EVENT_KEYS, FaultSpec, FaultSpecError, parse_fault_spec
from vehicle_sim.physics.environment import MarkovBias
from vehicles.model import VehicleModel


class EventError(ValueError):
    """A bad event table; one-line message."""


def _vec(d: dict, key: str, n: int, where: str, default=None) -> np.ndarray:
    if key not in d:
        if default is None:
            raise EventError(f"{where}: missing {key!r} ({n} numbers)")
        return np.array(default, dtype=float)
    try:
        a = np.array(d[key], dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise EventError(f"{where}: {key} must be {n} numbers, got {d[key]!r}") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise EventError(f"{where}: {key} must be {n} finite numbers, got {d[key]!r}")
    return a


def _num(d: dict, key: str, where: str, default=None, nonneg=False) -> float:
    if key not in d:
        if default is None:
            raise EventError(f"{where}: missing {key!r}")
        return float(default)
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise EventError(f"{where}: {key} must be a finite number, got {v!r}")
    if nonneg and v < 0:
        raise EventError(f"{where}: {key} must be >= 0, got {v!r}")
    return float(v)


@dataclass
class Trigger:
    """Fires when any given condition holds: time >= at_time_s, |p_n - at_position_ned| <= radius_m, or the
    named command was issued."""

    at_time_s: float | None = None
    at_position_ned: np.ndarray | None = None
    radius_m: float = 0.5
    on_command: str | None = None

    def is_met(self, t: float, position_ned: np.ndarray, commands: set[str]) -> bool:
        if self.at_time_s is not None and t >= self.at_time_s - 1e-9:
            return True
        if self.at_position_ned is not None:
            d = (np.asarray(position_ned, dtype=np.float64) - self.at_position_ned).reshape(-1)
            dist = math.sqrt(d.dot(d))  # the arithmetic of np.linalg.norm for a vector, without its checks
            if dist <= self.radius_m:
                return True
        return self.on_command is not None and self.on_command in commands

    @classmethod
    def from_dict(cls, d: Any, where: str) -> Trigger:
        if not isinstance(d, dict):
            raise EventError(
                f"{where}: trigger must be a table (at_time_s, at_position_ned/radius_m, on_command)"
            )
        allowed = {"at_time_s", "at_position_ned", "radius_m", "on_command"}
        extra = set(d) - allowed
        if extra:
            raise EventError(f"{where}: unknown trigger keys {sorted(extra)}; allowed {sorted(allowed)}")
        if not ({"at_time_s", "at_position_ned", "on_command"} & set(d)):
            raise EventError(f"{where}: trigger needs at_time_s, at_position_ned or on_command")
        return cls(
            at_time_s=_num(d, "at_time_s", where) if "at_time_s" in d else None,
            at_position_ned=_vec(d, "at_position_ned", 3, where) if "at_position_ned" in d else None,
            radius_m=_num(d, "radius_m", where, default=0.5, nonneg=True),
            on_command=str(d["on_command"]) if "on_command" in d else None,
        )


@dataclass
class Event:
    name: str
    trigger: Trigger

    def apply_vehicle(self, vehicle: VehicleModel) -> VehicleModel | None:
        """New vehicle description, or None if this event does not change the vehicle."""
        return None


@dataclass
class PayloadChange(Event):
    action: str = "pickup"  # or "release"
    mass_kg: float = 0.0
    position_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    volume_m3: float = 0.0
    inertia_kg_m2: np.ndarray = field(default_factory=lambda: np.zeros(3))  # about the payload's own CG, diag
    added_mass_delta: np.ndarray = field(default_factory=lambda: np.zeros(6))  # diag

    def apply_vehicle(self, vehicle: VehicleModel) -> VehicleModel:
        sgn = 1.0 if self.action == "pickup" else -1.0
        dm = sgn * self.mass_kg
        r = np.asarray(self.position_m, dtype=float)
        m_new = vehicle.mass_kg + dm
        if m_new <= 0:
            raise EventError(f"{self.name}: releasing {self.mass_kg} kg leaves mass {m_new:.3f} kg <= 0")
        r_g = (vehicle.mass_kg * vehicle.r_g + dm * r) / m_new
        i_p = np.diag(self.inertia_kg_m2) + self.mass_kg * (float(r @ r) * np.eye(3) - np.outer(r, r))
        inertia = vehicle.inertia + sgn * i_p
        dv = sgn * self.volume_m3
        v_new = vehicle.volume_m3 + dv
        if v_new < 0:
            raise EventError(f"{self.name}: volume would become negative ({v_new:.6f} m^3)")
        r_b = (vehicle.volume_m3 * vehicle.r_b + dv * r) / v_new if v_new > 0 else vehicle.r_b.copy()
        ma = vehicle.added_mass + sgn * np.diag(self.added_mass_delta)
        new = vehicle.copy(mass_kg=m_new, r_g=r_g, inertia=inertia, volume_m3=v_new, r_b=r_b, added_mass=ma)
        if np.linalg.eigvalsh(new.mass_matrix).min() <= 0 or np.linalg.eigvalsh(inertia).min() <= 0:
            raise EventError(
                f"{self.name}: the mass matrix would lose positive definiteness; check the payload"
            )
        return new


@dataclass
class BuoyancyChange(Event):
    delta_n: float = 0.0  # + = more buoyant (N)
    position_m: np.ndarray | None = None  # body, where the volume is added; None keeps the CB

    def apply_vehicle(self, vehicle: VehicleModel) -> VehicleModel:
        dv = self.delta_n / (vehicle.rho_kg_m3 * vehicle.g)
        v_new = vehicle.volume_m3 + dv
        if v_new < 0:
            raise EventError(f"{self.name}: volume would become negative")
        r_b = vehicle.r_b.copy()
        if self.position_m is not None and v_new > 0:
            r_b = (vehicle.volume_m3 * vehicle.r_b + dv * np.asarray(self.position_m)) / v_new
        return vehicle.copy(volume_m3=v_new, r_b=r_b)


@dataclass
class Kick(Event):
    wrench_body: np.ndarray = field(default_factory=lambda: np.zeros(6))  # N, N m
    duration_s: float = 0.1


@dataclass
class CurrentChange(Event):
    velocity_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class MarkovBiasStart(Event):
    rate_per_s: np.ndarray = field(default_factory=lambda: np.zeros(6))
    amplitude: np.ndarray = field(default_factory=lambda: np.zeros(6))
    b0: np.ndarray = field(default_factory=lambda: np.zeros(6))
    seed: int = 0

    def make_process(self) -> MarkovBias:
        return MarkovBias(self.rate_per_s, self.amplitude, self.b0, self.seed)


@dataclass
class FaultEvent(Event):
    """Starts (or clears) ``spec`` on the EventRunner's FaultBoard when the trigger fires."""

    spec: FaultSpec | None = None


def _fault_event(d: dict[str, Any], name: str, where: str) -> FaultEvent:
    try:
        spec = parse_fault_spec(d, where, allowed=EVENT_KEYS)
    except FaultSpecError as e:
        raise EventError(str(e)) from None
    if "trigger" in d and "at_s" in d:
        raise EventError(f"{where}: give at_s or trigger, not both")
    if "trigger" in d:
        trig = Trigger.from_dict(d["trigger"], where)
    elif "at_s" in d:
        trig = Trigger(at_time_s=_num(d, "at_s", where, nonneg=True))
    else:
        raise EventError(f"{where}: missing 'at_s' (s after the start) or a trigger table")
    return FaultEvent(name, trig, spec)


_TYPES = {"payload", "buoyancy", "kick", "current", "markov_bias", "fault"}


def event_from_dict(d: dict[str, Any]) -> Event:
    """Build one event from a scenario table; raises EventError with one line."""
    if not isinstance(d, dict):
        raise EventError("an event must be a table with 'type' and 'trigger'")
    typ = d.get("type")
    name = str(d.get("name", typ))
    where = f"event {name!r}"
    if typ not in _TYPES:
        raise EventError(f"{where}: unknown type {typ!r}; known: {sorted(_TYPES)}")
    if typ == "fault":
        if "name" not in d:
            name = f"fault {FaultSpec(str(d.get('target')), str(d.get('mode')), d.get('index')).label}"
        return _fault_event(d, name, f"event {name!r}")
    common = {"type", "name", "trigger"}
    keys = {
        "payload": {"action", "mass_kg", "position_m", "volume_m3", "inertia_kg_m2", "added_mass_delta"},
        "buoyancy": {"delta_n", "position_m"},
        "kick": {"wrench_body", "duration_s"},
        "current": {"velocity_ned"},
        "markov_bias": {"rate_per_s", "amplitude", "b0", "seed"},
    }[typ]
    extra = set(d) - common - keys
    if extra:
        raise EventError(f"{where}: unknown keys {sorted(extra)}; allowed {sorted(common | keys)}")
    trig = Trigger.from_dict(d.get("trigger"), where)
    if typ == "payload":
        action = d.get("action", "pickup")
        if action not in ("pickup", "release"):
            raise EventError(f"{where}: action must be 'pickup' or 'release', got {action!r}")
        return PayloadChange(
            name,
            trig,
            action,
            mass_kg=_num(d, "mass_kg", where, nonneg=True),
            position_m=_vec(d, "position_m", 3, where, [0, 0, 0]),
            volume_m3=_num(d, "volume_m3", where, 0.0, nonneg=True),
            inertia_kg_m2=_vec(d, "inertia_kg_m2", 3, where, [0, 0, 0]),
            added_mass_delta=_vec(d, "added_mass_delta", 6, where, [0] * 6),
        )
    if typ == "buoyancy":
        pos = _vec(d, "position_m", 3, where) if "position_m" in d else None
        return BuoyancyChange(name, trig, _num(d, "delta_n", where), pos)
    if typ == "kick":
        return Kick(
            name, trig, _vec(d, "wrench_body", 6, where), _num(d, "duration_s", where, 0.1, nonneg=True)
        )
    if typ == "current":
        return CurrentChange(name, trig, _vec(d, "velocity_ned", 3, where))
    amp = np.asarray(d.get("amplitude", []), dtype=float).reshape(-1)
    rate = np.asarray(d.get("rate_per_s", []), dtype=float).reshape(-1)
    if amp.size not in (1, 6) or rate.size not in (1, 6):
        raise EventError(f"{where}: rate_per_s and amplitude must be 6 numbers (or one)")
    b0 = d.get("b0", [0.0] * 6)
    seed = d.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise EventError(f"{where}: seed must be an integer")
    return MarkovBiasStart(
        name, trig, np.broadcast_to(rate, 6).copy(), np.broadcast_to(amp, 6).copy(),
        np.broadcast_to(np.asarray(b0, float), 6).copy(), seed,
    )  # fmt: skip


def events_from_list(items: list[dict[str, Any]]) -> list[Event]:
    return [event_from_dict(d) for d in items]


class EventRunner:
    """Fires events on a Plant and maintains the disturbance wrench and current they create.

    Call ``update(plant)`` before each ``plant.advance(period)``; it checks triggers at plant.t and the
    plant's NED position, applies vehicle changes (plant.set_vehicle), and sets plant.set_environment(
    current_ned, tau_dist_body = base + active kicks + Markov biases). ``command(name)`` issues a named
    command (e.g. "grab"). A kick is active on [t_fire, t_fire + duration): its impulse is wrench * duration
    to within one update period.
    """

    def __init__(
        self, events: list[Event], base_tau_body: np.ndarray | None = None, faults: Any = None
    ) -> None:
        self.faults = (
            faults  # a vehicle_sim.faults.board.FaultBoard for fault events (None: they are counted only)
        )
        self.unapplied_faults = 0
        self.fault_errors: list[str] = []
        self.pending: list[Event] = list(events)
        self.fired: list[tuple[float, str]] = []
        self._commands: set[str] = set()
        self._kicks: list[tuple[float, Kick]] = []
        self._biases: list[MarkovBias] = []
        self._last_t: float | None = None
        self.base_tau_body = np.zeros(6) if base_tau_body is None else np.asarray(base_tau_body, float)

    def command(self, name: str) -> None:
        self._commands.add(str(name))

    def quiet(self, plant) -> bool:
        """Whether update(plant) would change nothing but its clock: no event pending, no kick, bias or
        command, the plant holding the base wrench (for a caller that steps quiet ticks itself and then says
        ``passed``: hil.run.fused_inprocess)."""
        if self.pending or self._biases or self._kicks or self._commands:
            return False
        held = getattr(plant, "tau_dist_body", None)
        return held is not None and self.base_tau_body.tobytes() == np.asarray(held, np.float64).tobytes()

    def passed(self, t: float) -> None:
        """Quiet updates were made up to the plant time t (s): the clock update(plant) keeps."""
        self._last_t = t

    def update(self, plant) -> list[str]:
        """Fire due events, refresh disturbances; returns the names of the events fired now."""
        t = plant.t
        if not (self.pending or self._biases or self._kicks or self._commands):
            # nothing can fire or change: the wrench is the base one (set again only if the plant's differs)
            self._last_t = t
            held = getattr(plant, "tau_dist_body", None)
            base = self.base_tau_body
            held = None if held is None else np.asarray(held, dtype=np.float64)
            if held is None or base.tobytes() != held.tobytes():
                plant.set_environment(tau_dist_body=base.copy())
            return []
        dt = 0.0 if self._last_t is None else max(0.0, t - self._last_t)
        self._last_t = t
        now: list[str] = []
        if self.pending:
            pos = plant.x[:3]
            still: list[Event] = []
            for ev in self.pending:
                if ev.trigger.is_met(t, pos, self._commands):
                    self._fire(ev, plant, t)
                    now.append(ev.name)
                    self.fired.append((t, ev.name))
                else:
                    still.append(ev)
            self.pending = still
        self._commands.clear()
        base = self.base_tau_body
        if self._biases or self._kicks:
            tau = base.copy()
            for b in self._biases:
                tau += b.step(dt)
            self._kicks = [(t0, k) for t0, k in self._kicks if t < t0 + k.duration_s - 1e-12]
            for _, k in self._kicks:
                tau += k.wrench_body
        else:  # only triggers to watch: the wrench is the base one (handed over as a copy, as above)
            tau = base
        held = getattr(plant, "tau_dist_body", None)
        held = None if held is None else np.asarray(held, dtype=np.float64)
        if held is None or tau.tobytes() != held.tobytes():  # unchanged: no call
            plant.set_environment(tau_dist_body=tau if tau is not base else base.copy())
        return now

    def _fire(self, ev: Event, plant, t: float) -> None:
        new = ev.apply_vehicle(plant.vehicle)
        if new is not None:
            plant.set_vehicle(new)
        if isinstance(ev, Kick):
            self._kicks.append((t, ev))
        elif isinstance(ev, CurrentChange):
            plant.set_environment(current_ned=ev.velocity_ned)
        elif isinstance(ev, MarkovBiasStart):
            self._biases.append(ev.make_process())
        elif isinstance(ev, FaultEvent) and ev.spec is not None:
            try:
                if self.faults is None:
                    raise FaultSpecError(f"{ev.name}: no fault board on this runner")
                self.faults.apply(ev.spec, t)
            except FaultSpecError as e:  # e.g. an index beyond this vehicle's thrusters: never stop the loop
                self.unapplied_faults += 1
                self.fault_errors.append(str(e))
