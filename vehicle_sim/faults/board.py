"""Fault injection, simulator side: active faults applied to sensor outputs, thrust, ESCs, CAN, leak probe.

Pure core (no sockets, no clock): times are sim seconds handed in by the caller; spikes come from a seeded
``numpy.random.Generator`` (one stream per sensor target), so a lockstep run with faults is repeatable.

A fault spec is one dict (docs: /work/wt/briefs/interfaces-9.md; the same in scenario ``[[events]]`` tables
and on the live control port)::

    {type = "fault", target = T, mode = M, at_s = t0 (scenario only), duration_s = d (omit/0 = until cleared),
     index = i (0-based thruster/ESC position in the vehicle's [[thrusters]] list, esc/thruster only),
     magnitude = x (spike/bias size, SI units)}

What each fault does at the interfaces:

- ``imu``: dropout (HIL_SENSOR still goes out, it carries the time and the lockstep step, but without the
  accel/gyro/mag ``fields_updated`` bits and with those fields 0), freeze (the last accel/gyro/mag values
  repeated with fresh timestamps), spike (with probability SPIKE_PROBABILITY per sample, +-magnitude on gyro z
  in rad/s and on accel x in m/s^2), bias (+magnitude on gyro z rad/s and accel x m/s^2, body FRD).
- ``pressure``: dropout (no SCALED_PRESSURE and no pressure bits in HIL_SENSOR), freeze (last absolute
  pressure repeated), spike (+-magnitude Pa on some samples), bias (+magnitude Pa).
- ``nav`` (ODOMETRY, and HIL_GPS at the surface): dropout (no message), freeze (last fix repeated, new time),
  spike (+-magnitude m on the north position of some fixes), bias (+magnitude m north).
- ``thruster``: dead (zero command to the plant; its ESC still reports), stuck (holds the command it had when
  the fault began).
- ``esc``: silent (the node sends nothing and ignores commands: its thruster stops), error (keeps running;
  esc.Status error_count rises, NodeStatus health ERROR). Applied by vehicle_sim.faces.esc_nodes.EscBank.
- ``can``: bus_off (no CAN frames in or out; the ESCs time out after ESC_TIMEOUT_S and the thrusters stop).
- ``leak``: on / off (the leak probe; the HIL server sends NAMED_VALUE_INT "LEAK").

``mode = "clear"`` ends the fault of that target (and index) now; ``target = "all", mode = "clear"`` ends all.
A new fault on a target (and index) that already has one replaces it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from vehicle_sim.sensors.imu import ImuSample
from vehicle_sim.sensors.suite import SensorFrame

TARGET_MODES: dict[str, tuple[str, ...]] = {
    "imu": ("dropout", "freeze", "spike", "bias"),
    "pressure": ("dropout", "freeze", "spike", "bias"),
    "nav": ("dropout", "freeze", "spike", "bias"),
    "esc": ("silent", "error"),
    "thruster": ("dead", "stuck"),
    "can": ("bus_off",),
    "leak": ("on", "off"),
}
INDEXED_TARGETS = frozenset({"esc", "thruster"})
SENSOR_TARGETS = ("imu", "pressure", "nav")
# default magnitude when a spike/bias spec gives none (SI: imu rad/s and m/s^2, pressure Pa, nav m)
DEFAULT_MAGNITUDE: dict[tuple[str, str], float] = {
    ("imu", "spike"): 5.0,
    ("imu", "bias"): 0.1,
    ("pressure", "spike"): 20000.0,  # about 2 m of water
    ("pressure", "bias"): 5000.0,  # about 0.5 m of water
    ("nav", "spike"): 10.0,
    ("nav", "bias"): 2.0,
}
SPIKE_PROBABILITY = 0.1  # share of samples that carry a spike while a spike fault is active
ESC_TIMEOUT_S = 0.5  # a real ESC's command timeout (vehicle_sim.faces.esc_nodes default)
TARGET_BITS = {name: 1 << k for k, name in enumerate(TARGET_MODES)}  # truth-log mask: imu 1 ... leak 64
SPEC_KEYS = frozenset({"type", "target", "mode", "index", "duration_s", "magnitude"})
EVENT_KEYS = SPEC_KEYS | {"at_s", "name", "trigger"}


class FaultSpecError(ValueError):
    """A bad fault spec; the one-line message names the field."""


@dataclass(frozen=True)
class FaultSpec:
    """One fault (or a clear). duration_s 0 = until cleared; magnitude None = DEFAULT_MAGNITUDE (SI)."""

    target: str
    mode: str
    index: int | None = None
    duration_s: float = 0.0
    magnitude: float | None = None

    @property
    def key(self) -> tuple[str, int | None]:
        return (self.target, self.index)

    @property
    def label(self) -> str:
        """e.g. 'pressure:freeze', 'esc1:silent'."""
        who = self.target if self.index is None else f"{self.target}{self.index}"
        return f"{who}:{self.mode}"

    @property
    def size(self) -> float:
        """Spike/bias magnitude in SI units (the default when none was given)."""
        if self.magnitude is not None:
            return self.magnitude
        return DEFAULT_MAGNITUDE.get((self.target, self.mode), 0.0)

    @property
    def clears(self) -> bool:
        return self.mode == "clear" or (self.target == "leak" and self.mode == "off")

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"type": "fault", "target": self.target, "mode": self.mode}
        if self.index is not None:
            d["index"] = self.index
        if self.duration_s:
            d["duration_s"] = self.duration_s
        if self.magnitude is not None:
            d["magnitude"] = self.magnitude
        return d


def _finite(d: dict, key: str, where: str, nonneg: bool = False) -> float | None:
    if key not in d:
        return None
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise FaultSpecError(f"{where}: {key} must be a finite number, got {v!r}")
    if nonneg and v < 0:
        raise FaultSpecError(f"{where}: {key} must be >= 0, got {v!r}")
    return float(v)


def parse_fault_spec(d: Any, where: str = "fault", allowed: frozenset[str] = SPEC_KEYS) -> FaultSpec:
    """Validate one fault spec dict (the live command form; scenario events pass EVENT_KEYS as allowed).

    Raises FaultSpecError with one line naming the field: unknown keys, target, mode, index, duration_s,
    magnitude."""
    if not isinstance(d, dict):
        raise FaultSpecError(f"{where}: a fault must be a JSON object / TOML table, got {type(d).__name__}")
    extra = set(d) - allowed
    if extra:
        raise FaultSpecError(f"{where}: unknown keys {sorted(extra)}; allowed {sorted(allowed)}")
    if d.get("type", "fault") != "fault":
        raise FaultSpecError(f"{where}: type must be 'fault', got {d.get('type')!r}")
    target = d.get("target")
    if target == "all":
        if d.get("mode") != "clear":
            raise FaultSpecError(f"{where}: target 'all' only takes mode 'clear'")
        return FaultSpec("all", "clear")
    if target not in TARGET_MODES:
        raise FaultSpecError(f"{where}: target {target!r} unknown; use one of {', '.join(TARGET_MODES)}")
    mode = d.get("mode")
    modes = TARGET_MODES[target]
    if mode != "clear" and mode not in modes:
        known = ", ".join((*modes, "clear"))
        raise FaultSpecError(f"{where}: mode {mode!r} is not a fault mode of {target}; use one of {known}")
    index = d.get("index")
    if target in INDEXED_TARGETS:
        if index is None:
            raise FaultSpecError(f"{where}: index is required for {target} (0-based thruster position)")
        if isinstance(index, bool) or not isinstance(index, int) or index < 0:
            raise FaultSpecError(f"{where}: index must be a whole number >= 0, got {index!r}")
    elif index is not None:
        raise FaultSpecError(f"{where}: index applies to esc and thruster faults only, not {target}")
    duration = _finite(d, "duration_s", where, nonneg=True) or 0.0
    magnitude = _finite(d, "magnitude", where)
    if magnitude is not None and mode not in ("spike", "bias"):
        raise FaultSpecError(f"{where}: magnitude applies to spike and bias only, not {target} {mode}")
    return FaultSpec(str(target), str(mode), index, duration, magnitude)


@dataclass
class ActiveFault:
    """A fault in force: started at t0_s (sim s), ends at t_end_s (inf = until cleared)."""

    spec: FaultSpec
    t0_s: float
    t_end_s: float
    held: Any = None  # freeze: the frozen sample; stuck: the held command


class FaultBoard:
    """Active faults and their effect (see module doc). Call ``update(t_s)`` once per tick before using it.

    n_thrusters: thruster count (indices 0..n-1); seed: spike random streams. ``log`` holds
    (t_s, label, "start" | "end") records in order, for truth logs and tests.
    """

    def __init__(self, n_thrusters: int, seed: int | None = 0) -> None:
        self.n = int(n_thrusters)
        self.active: dict[tuple[str, int | None], ActiveFault] = {}
        self.log: list[tuple[float, str, str]] = []
        self._scheduled: list[tuple[float, FaultSpec]] = []
        rngs = np.random.SeedSequence([0 if seed is None else int(seed), 0xFA17]).spawn(len(SENSOR_TARGETS))
        self._rng = {t: np.random.default_rng(s) for t, s in zip(SENSOR_TARGETS, rngs)}
        # the last output sample per sensor ("imu", "pressure", "nav", "gps"): what a freeze holds. Written by
        # filter_frame, and by keep_imu on the quiet ticks that pass it by (no fault, the IMU alone)
        self.last: dict[str, Any] = {}
        self._last_cmd = np.zeros(self.n)
        self._t = 0.0
        self.revision = 0  # bumps on every start/end (cheap change detection for the edges)

    # -- changing the board
    def apply(self, spec: FaultSpec, t_s: float) -> None:
        """Start (or clear) ``spec`` at sim time t_s. FaultSpecError when the index is out of range."""
        if spec.index is not None and not 0 <= spec.index < self.n:
            raise FaultSpecError(
                f"fault: index {spec.index} out of range; this vehicle has thrusters 0..{self.n - 1}"
            )
        if spec.target == "all":
            for key in list(self.active):
                self._end(key, t_s)
            return
        if spec.clears:
            self._end(spec.key, t_s)
            return
        if spec.key in self.active:
            self._end(spec.key, t_s)
        end = t_s + spec.duration_s if spec.duration_s > 0 else math.inf
        f = ActiveFault(spec, t_s, end)
        if spec.mode == "freeze":
            f.held = self.last.get(spec.target)
            if spec.target == "nav":
                f.held = (self.last.get("nav"), self.last.get("gps"))
        elif spec.mode == "stuck":
            f.held = float(self._last_cmd[spec.index])
        self.active[spec.key] = f
        self.log.append((t_s, spec.label, "start"))
        self.revision += 1

    def schedule(self, spec: FaultSpec, at_s: float) -> None:
        """Apply ``spec`` when update() reaches sim time at_s."""
        self._scheduled.append((float(at_s), spec))
        self._scheduled.sort(key=lambda x: x[0])

    def _end(self, key: tuple[str, int | None], t_s: float) -> None:
        f = self.active.pop(key, None)
        if f is not None:
            self.log.append((t_s, f.spec.label, "end"))
            self.revision += 1

    @property
    def idle(self) -> bool:
        """No fault active and none scheduled: every edge passes its input unchanged."""
        return not self.active and not self._scheduled

    def quiet(self, t_s: float) -> bool:
        """``update(t_s)``, and whether no fault is active or scheduled (then only the clock moved, and every
        edge passes its input unchanged, as ``idle`` says)."""
        self._t = t_s
        if not self._scheduled and not self.active:
            return True
        self.update(t_s)
        return False

    def update(self, t_s: float) -> None:
        """Advance to sim time t_s: start scheduled faults that are due, end the expired ones."""
        self._t = t_s
        if not self._scheduled and not self.active:  # the usual tick: nothing to start or end
            return
        while self._scheduled and self._scheduled[0][0] <= t_s + 1e-9:
            _, spec = self._scheduled.pop(0)
            self.apply(spec, t_s)
        for key, f in list(self.active.items()):
            if t_s >= f.t_end_s - 1e-9:
                self._end(key, f.t_end_s)

    # -- queries
    def get(self, target: str, index: int | None = None) -> ActiveFault | None:
        return self.active.get((target, index))

    def labels(self) -> list[str]:
        return sorted(f.spec.label for f in self.active.values())

    @property
    def mask(self) -> int:
        """Bit mask of the targets with an active fault (TARGET_BITS: imu 1, pressure 2, nav 4, esc 8,
        thruster 16, can 32, leak 64)."""
        m = 0
        for target, _ in self.active:
            m |= TARGET_BITS[target]
        return m

    @property
    def leak(self) -> bool:
        return ("leak", None) in self.active

    @property
    def bus_off(self) -> bool:
        return ("can", None) in self.active

    def esc_mode(self, index: int) -> str | None:
        """'silent', 'error' or None for the ESC at position ``index``."""
        f = self.active.get(("esc", index))
        return f.spec.mode if f is not None else None

    # -- effects
    def thrust(self, commands: np.ndarray) -> np.ndarray:
        """Commands (-1..1 per thruster) the plant gets: dead / silent ESC -> 0, stuck -> held, and all 0
        once the CAN bus has been off longer than ESC_TIMEOUT_S (the ESCs' own timeout)."""
        c = np.asarray(commands, dtype=float).copy()
        if not self.active:
            self._last_cmd = c.copy()
            return c
        for (target, idx), f in self.active.items():
            if target == "thruster":
                c[idx] = 0.0 if f.spec.mode == "dead" else f.held
            elif target == "esc" and f.spec.mode == "silent":
                c[idx] = 0.0
            elif target == "can" and self._t - f.t0_s >= ESC_TIMEOUT_S - 1e-9:
                c[:] = 0.0
        self._last_cmd = c.copy()
        return c

    def keep_imu(self, imu) -> None:
        """A quiet tick's IMU sample (no fault active, the IMU alone), which did not go through filter_frame:
        kept as filter_frame keeps it, the sample a freeze starting later holds (SimulatorCore.sense's
        shortcut, hil.run.fused_inprocess's blocks)."""
        self.last["imu"] = imu

    def filter_frame(self, frame: SensorFrame) -> SensorFrame:
        """The sensor frame as the faulty sensors report it (fields None = no message)."""
        if not self.active:  # no fault: the frame as it is; remember its samples (a freeze holds them)
            last = self.last
            imu = frame.imu
            if imu is not None and imu.fresh:
                last["imu"] = imu
            if frame.pressure is not None:
                last["pressure"] = frame.pressure
            if frame.navfix is not None:
                last["nav"] = frame.navfix
            if frame.gps is not None:
                last["gps"] = frame.gps
            return frame
        imu, pressure, navfix, gps = frame.imu, frame.pressure, frame.navfix, frame.gps
        imu = self._imu(imu)
        pressure = self._pressure(pressure)
        navfix, gps = self._nav(navfix, gps)
        frame = replace(frame, imu=imu, pressure=pressure, navfix=navfix, gps=gps)
        for name, s in (("imu", imu), ("pressure", pressure), ("nav", navfix), ("gps", gps)):
            if s is not None and not (name == "imu" and not getattr(s, "fresh", True)):
                self.last[name] = s
        return frame

    def _spike(self, target: str, size: float) -> float:
        """+-size with probability SPIKE_PROBABILITY, else 0 (two draws per sample, always)."""
        u, sign = self._rng[target].random(2)
        return (size if sign < 0.5 else -size) if u < SPIKE_PROBABILITY else 0.0

    def _imu(self, s: ImuSample | None) -> ImuSample | None:
        f = self.active.get(("imu", None))
        if s is None or f is None:
            return s
        m = f.spec.mode
        if m == "dropout":
            z = np.zeros(3)
            return ImuSample(s.t_s, z, z.copy(), z.copy(), mag_fresh=False, fresh=False)
        if m == "freeze":
            if f.held is None:
                f.held = s
            h = f.held
            return ImuSample(s.t_s, h.accel.copy(), h.gyro.copy(), h.mag.copy(), s.mag_fresh)
        dx = self._spike("imu", f.spec.size) if m == "spike" else f.spec.size
        accel, gyro = s.accel.copy(), s.gyro.copy()
        accel[0] += dx
        gyro[2] += dx
        return ImuSample(s.t_s, accel, gyro, s.mag, s.mag_fresh)

    def _pressure(self, s):
        f = self.active.get(("pressure", None))
        if s is None or f is None:
            return s
        m = f.spec.mode
        if m == "dropout":
            return None
        if m == "freeze":
            if f.held is None:
                f.held = s
            return replace(f.held, t_s=s.t_s)
        dp = self._spike("pressure", f.spec.size) if m == "spike" else f.spec.size
        return replace(s, abs_pressure_pa=max(0.0, s.abs_pressure_pa + dp))

    def _nav(self, fix, gps):
        f = self.active.get(("nav", None))
        if f is None or (fix is None and gps is None):
            return fix, gps
        m = f.spec.mode
        if m == "dropout":
            return None, None
        if m == "freeze":
            held_fix, held_gps = f.held if isinstance(f.held, tuple) else (None, None)
            if fix is not None and held_fix is None:
                held_fix = fix
            if gps is not None and held_gps is None:
                held_gps = gps
            f.held = (held_fix, held_gps)
            fix = replace(held_fix, t_s=fix.t_s) if fix is not None else None
            gps = replace(held_gps, t_s=gps.t_s) if gps is not None else None
            return fix, gps
        dn = self._spike("nav", f.spec.size) if m == "spike" else f.spec.size
        if fix is not None:
            p = fix.position_ned.copy()
            p[0] += dn
            fix = replace(fix, position_ned=p)
        if gps is not None:
            p = gps.position_ned.copy()
            p[0] += dn
            gps = replace(gps, position_ned=p)
        return fix, gps
