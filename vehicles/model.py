"""Vehicle files (TOML) -> VehicleModel, the data model of a vehicle: rigid body, hydrodynamics, thrusters.

Frames and units (DESIGN.md): body FRD with origin CO; positions in m, masses kg, inertia kg m^2 about CO,
generalised forces tau = [X Y Z K M N] (N, N m). Hydrodynamic coefficients are given as positive numbers
(added mass diag [Xu', Yv', Zw', Kp', Mq', Nr'] = -[X_udot ...]; damping Xu = -X_u, Xuu = -X_|u|u), the way
von Benzon et al. (2022) tabulate them, so M_A, D_l and D_q are positive semi-definite matrices.

Pure data: no numba here (the autopilot imports this module for the vehicle description).

File layout (see vehicles/*.toml for commented examples)::

    name, kind, description
    [rigid_body]  mass_kg, inertia_kg_m2 (3 diag or 3x3 about CO), r_g_m, r_b_m, volume_m3
    [environment] rho_kg_m3, g_m_s2
    [hydrodynamics] added_mass, damping_linear, damping_quadratic (6 diag or 6x6)
    [[thrusters]] name, position_m, direction (or wrench = 6-vector, generalised actuator), curve = {...},
                  max_forward_n, max_reverse_n (optional: from the curve), time_constant_s, rate_limit_per_s,
                  esc_index, node_id, pwm = { channel, reversed, deadband_us } (optional: the PWM path)
    [pwm] neutral_us, range_us, deadband_us (optional: every thruster's PWM defaults, see PwmSpec)
    [sensors] ... plain numbers (read by vehicle_sim.sensors.suite)
    [ardusub] ... output mapping for the ArduSub personality
    [surface] hull_height_m (optional: the free-surface model of vehicle_sim.physics.surface; without it the
              simulator has no surface and the vehicle is always fully submerged)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from vehicles.files import VehicleFileError, read
from vehicles.thrust_curves import ThrustCurve, curve_from_dict


def skew(a: np.ndarray) -> np.ndarray:
    """S(a) with S(a) b = a x b."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


#: PWM defaults (a Blue Robotics Basic ESC / T200, the reference vehicle's): 1500 us stops, 1100..1900 us is
#: full reverse..full forward (+-400 us), and +-25 us around 1500 us is the ESC's dead-band (Basic ESC
#: datasheet: "1500 us stopped, +-25 us deadband")
PWM_NEUTRAL_US, PWM_RANGE_US, PWM_DEADBAND_US = 1500, 400, 25


@dataclass(frozen=True)
class PwmSpec:
    """How a thruster is driven by a PWM pulse (the flight controller's output, autopilot.io.pwm_sink).

    channel: the RC / output channel (1-based; ArduSub SERVOn with SERVOn_FUNCTION = RCINn, PX4 actuator
    set n). reversed: the ESC or propeller is wired so that a pulse above neutral pushes against
    `direction`. neutral_us, range_us: the stop pulse and the full-scale span each way (us). deadband_us:
    the ESC does not turn while |pulse - neutral| <= deadband_us; the autopilot jumps over it.
    """

    channel: int
    reversed: bool = False
    neutral_us: int = PWM_NEUTRAL_US
    range_us: int = PWM_RANGE_US
    deadband_us: int = PWM_DEADBAND_US

    def pulse_us(self, c: float) -> int:
        """The pulse (us) for a normalised command c in [-1, 1] (NaN: neutral): 0 is neutral, any other
        command starts past the dead-band, so |c| maps linearly onto deadband..range on its side."""
        c = float(c)
        if not math.isfinite(c) or c == 0.0:
            return self.neutral_us
        c = max(-1.0, min(1.0, -c if self.reversed else c))
        mag = self.deadband_us + abs(c) * (self.range_us - self.deadband_us)
        return round(self.neutral_us + math.copysign(mag, c))

    def command(self, pulse_us: float) -> float:
        """What the ESC makes of a pulse, as a normalised command (the inverse of pulse_us): 0 inside the
        dead-band, else linear to +-1 at neutral +- range (clipped)."""
        x = float(pulse_us) - self.neutral_us
        if not math.isfinite(x) or abs(x) <= self.deadband_us:
            return 0.0
        c = math.copysign(min(1.0, (abs(x) - self.deadband_us) / (self.range_us - self.deadband_us)), x)
        return -c if self.reversed else c


@dataclass
class ThrusterSpec:
    """One thruster (or generalised actuator).

    position: body FRD, m (w.r.t. CO). direction: unit thrust direction (body) for a positive command.
    wrench: optional 6-vector; when set the actuator is generalised (B column = wrench, e.g. seed 003's B = I)
    and position/direction only feed the advance speed (direction = 0 -> va = 0).
    max_forward_n / max_reverse_n: force limits (N, both >= 0). time_constant_s: first-order motor lag of the
    normalised command (0 = none). rate_limit_per_s: max |dc/dt| of the lagged command (1/s, inf = none).
    esc_index: index in esc.RawCommand.cmd and HIL_ACTUATOR_CONTROLS.controls.
    node_id: DroneCAN node id (default 20 + index; 10 is the autopilot's, as on ArduPilot).
    pwm: the PWM path's channel, reversal and dead-band (PwmSpec; channel default index + 1).
    """

    name: str
    position: np.ndarray
    direction: np.ndarray
    curve: ThrustCurve
    max_forward_n: float
    max_reverse_n: float
    time_constant_s: float
    rate_limit_per_s: float
    esc_index: int
    node_id: int
    wrench: np.ndarray | None = None
    pwm: PwmSpec | None = None

    @property
    def b_column(self) -> np.ndarray:
        """[d; r x d] (or the given wrench): generalised force per N of thrust."""
        if self.wrench is not None:
            return np.asarray(self.wrench, dtype=float).copy()
        return np.concatenate([self.direction, np.cross(self.position, self.direction)])


@dataclass
class VehicleModel:
    """Everything the dynamics need about one vehicle (SI, body FRD, about CO)."""

    name: str
    kind: str
    mass_kg: float
    inertia: np.ndarray  # 3x3 about CO, kg m^2
    r_g: np.ndarray  # CG, body m
    r_b: np.ndarray  # CB, body m
    volume_m3: float
    rho_kg_m3: float
    g: float
    added_mass: np.ndarray  # 6x6 M_A
    damping_linear: np.ndarray  # 6x6 D_l
    damping_quadratic: np.ndarray  # 6x6 D_q (D_n(nu) nu = D_q (|nu| * nu))
    thrusters: list[ThrusterSpec] = field(default_factory=list)
    sensors: dict[str, Any] = field(default_factory=dict)
    ardusub: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    source: str = ""
    hull_height_m: float = (
        0.0  # m, hull height for the free-surface model (vehicle_sim.physics.surface); 0 = none
    )

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.g

    @property
    def buoyancy_n(self) -> float:
        return self.rho_kg_m3 * self.g * self.volume_m3

    @property
    def m_rb(self) -> np.ndarray:
        """Rigid-body mass matrix about CO (Fossen 2011 eq. 3.44): [[m I, -m S(r_g)], [m S(r_g), I_o]]."""
        m = self.mass_kg
        s = skew(self.r_g)
        out = np.zeros((6, 6))
        out[:3, :3] = m * np.eye(3)
        out[:3, 3:] = -m * s
        out[3:, :3] = m * s
        out[3:, 3:] = self.inertia
        return out

    @property
    def mass_matrix(self) -> np.ndarray:
        """M = M_RB + M_A (6x6)."""
        return self.m_rb + self.added_mass

    @property
    def b_matrix(self) -> np.ndarray:
        """Configuration matrix B (6 x n): tau = B f."""
        if not self.thrusters:
            return np.zeros((6, 0))
        return np.column_stack([t.b_column for t in self.thrusters])

    def copy(self, **changes: Any) -> VehicleModel:
        """A deep-enough copy (arrays copied) with some fields replaced."""
        base = replace(
            self,
            inertia=self.inertia.copy(),
            r_g=self.r_g.copy(),
            r_b=self.r_b.copy(),
            added_mass=self.added_mass.copy(),
            damping_linear=self.damping_linear.copy(),
            damping_quadratic=self.damping_quadratic.copy(),
            thrusters=list(self.thrusters),
            sensors=dict(self.sensors),
            ardusub=dict(self.ardusub),
        )
        return replace(base, **changes)


# ---------------------------------------------------------------------------------------------------------
# Loading


def _num(
    d: dict,
    key: str,
    where: str,
    *,
    positive: bool = False,
    nonneg: bool = False,
    finite: bool = False,
    default=None,
) -> float:
    """d[key] as a float (default if missing and given); NaN is refused, and +-inf too when finite=True."""
    if key not in d:
        if default is not None:
            return float(default)
        raise VehicleFileError(f"{where}: missing key {key!r}")
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or math.isnan(v) or (finite and math.isinf(v)):
        kind = "a finite number" if finite else "a number"
        raise VehicleFileError(f"{where}: {key} must be {kind}, got {v!r}")
    v = float(v)
    if positive and not (v > 0 and math.isfinite(v)):
        raise VehicleFileError(f"{where}: {key} must be positive and finite, got {v!r}")
    if nonneg and not v >= 0:
        raise VehicleFileError(f"{where}: {key} must be >= 0, got {v!r}")
    return v


def _vec(d: dict, key: str, where: str, n: int, default=None, nonneg: bool = False) -> np.ndarray:
    """d[key] as n finite floats (default if missing and given); all >= 0 when nonneg=True."""
    if key not in d:
        if default is not None:
            return np.array(default, dtype=float)
        raise VehicleFileError(f"{where}: missing key {key!r} ({n} numbers)")
    try:
        a = np.array(d[key], dtype=float)
    except (TypeError, ValueError):
        raise VehicleFileError(f"{where}: {key} must be a list of {n} numbers, got {d[key]!r}") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise VehicleFileError(f"{where}: {key} must be {n} finite numbers, got {d[key]!r}")
    if nonneg and np.any(a < 0):
        raise VehicleFileError(f"{where}: {key} must be >= 0, got {d[key]!r}")
    return a


def _mat(d: dict, key: str, where: str, n: int, default=None) -> np.ndarray:
    """n diagonal numbers or an n x n nested list -> symmetric positive semi-definite matrix."""
    if key not in d:
        if default is not None:
            return np.array(default, dtype=float)
        raise VehicleFileError(f"{where}: missing key {key!r} ({n} diagonal numbers or {n}x{n} rows)")
    try:
        a = np.array(d[key], dtype=float)
    except (TypeError, ValueError):
        raise VehicleFileError(f"{where}: {key} must be {n} numbers or {n}x{n} rows") from None
    if a.shape == (n,):
        a = np.diag(a)
    if a.shape != (n, n) or not np.all(np.isfinite(a)):
        raise VehicleFileError(f"{where}: {key} must be {n} numbers or {n}x{n} rows, got shape {a.shape}")
    if not np.allclose(a, a.T, atol=1e-9 * max(1.0, np.abs(a).max())):
        raise VehicleFileError(f"{where}: {key} must be symmetric")
    if np.linalg.eigvalsh(a).min() < -1e-9 * max(1.0, np.abs(a).max()):
        raise VehicleFileError(
            f"{where}: {key} must be positive semi-definite (coefficients as positive numbers)"
        )
    return a


_TOP_KEYS = {
    "name",
    "kind",
    "description",
    "rigid_body",
    "environment",
    "hydrodynamics",
    "thrusters",
    "sensors",
    "ardusub",
    "surface",
    "pwm",
}
_THR_KEYS = {
    "name",
    "position_m",
    "direction",
    "wrench",
    "curve",
    "max_forward_n",
    "max_reverse_n",
    "time_constant_s",
    "rate_limit_per_s",
    "esc_index",
    "node_id",
    "pwm",
}
_PWM_KEYS = {"channel", "reversed", "neutral_us", "range_us", "deadband_us"}


def _pwm_int(d: dict, key: str, where: str, default: int, lo: int, hi: int) -> int:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise VehicleFileError(f"{where}: {key} must be an integer in {lo}..{hi}, got {v!r}")
    return int(v)


def _pwm(i: int, t: dict, base: dict, where: str) -> PwmSpec:
    """A thruster's PwmSpec from its `pwm` table over the file's [pwm] defaults."""
    d = t.get("pwm", {})
    if not isinstance(d, dict):
        raise VehicleFileError(f"{where}: pwm must be a table, e.g. pwm = {{ channel = 1 }}")
    extra = set(d) - _PWM_KEYS
    if extra:
        raise VehicleFileError(f"{where}: pwm: unknown keys {sorted(extra)}; allowed {sorted(_PWM_KEYS)}")
    merged = {**base, **d}
    rev = merged.get("reversed", False)
    if not isinstance(rev, bool):
        raise VehicleFileError(f"{where}: pwm.reversed must be true or false, got {rev!r}")
    # 1..18: RC_CHANNELS_OVERRIDE carries 18 channels
    channel = _pwm_int(merged, "channel", where + ": pwm", i + 1, 1, 18)
    neutral = _pwm_int(merged, "neutral_us", where + ": pwm", PWM_NEUTRAL_US, 800, 2200)
    span = _pwm_int(merged, "range_us", where + ": pwm", PWM_RANGE_US, 50, 1000)
    dead = _pwm_int(merged, "deadband_us", where + ": pwm", PWM_DEADBAND_US, 0, span - 1)
    return PwmSpec(channel, rev, neutral, span, dead)


def _thruster(i: int, t: Any, fname: str, pwm_base: dict | None = None) -> ThrusterSpec:
    where = f"{fname}: thrusters[{i}]"
    if not isinstance(t, dict):
        raise VehicleFileError(f"{where}: must be a [[thrusters]] table")
    extra = set(t) - _THR_KEYS
    if extra:
        raise VehicleFileError(f"{where}: unknown keys {sorted(extra)}; allowed {sorted(_THR_KEYS)}")
    name = str(t.get("name", f"t{i + 1}"))
    pos = _vec(t, "position_m", where, 3, default=[0.0, 0.0, 0.0])
    wrench = _vec(t, "wrench", where, 6) if "wrench" in t else None
    if wrench is None:
        d = _vec(t, "direction", where, 3)
        nd = float(np.linalg.norm(d))
        if nd < 1e-9:
            raise VehicleFileError(f"{where}: direction must be a non-zero 3-vector")
        d = d / nd
    else:
        d = _vec(t, "direction", where, 3, default=[0.0, 0.0, 0.0])
        nd = float(np.linalg.norm(d))
        d = d / nd if nd > 1e-9 else d
    try:
        curve = curve_from_dict(t.get("curve"))
    except ValueError as e:
        raise VehicleFileError(f"{where}: {e}") from None
    fmax = _num(t, "max_forward_n", where, positive=True, default=curve.max_forward_n)
    frev = _num(t, "max_reverse_n", where, nonneg=True, default=curve.max_reverse_n)
    tc = _num(t, "time_constant_s", where, nonneg=True, default=0.0)
    rl = _num(t, "rate_limit_per_s", where, positive=True, default=math.inf)
    esc = t.get("esc_index", i)
    node = t.get("node_id", 20 + i)
    for k, v in (("esc_index", esc), ("node_id", node)):
        if isinstance(v, bool) or not isinstance(v, int):
            raise VehicleFileError(f"{where}: {k} must be an integer, got {v!r}")
    if not 0 <= esc < 20:
        raise VehicleFileError(
            f"{where}: esc_index must be in 0..19 (esc.RawCommand has 20 slots), got {esc}"
        )
    if not 1 <= node <= 127:
        raise VehicleFileError(f"{where}: node_id must be in 1..127 (DroneCAN), got {node}")
    pwm = _pwm(i, t, pwm_base or {}, where)
    return ThrusterSpec(name, pos, d, curve, fmax, frev, tc, rl, int(esc), int(node), wrench, pwm)


def parse_vehicle(data: dict[str, Any], fname: str = "<dict>") -> VehicleModel:
    """Build a VehicleModel from an already-parsed TOML dict. Raises VehicleFileError (one line)."""
    # long: a table-like parser, one block per TOML table in file order; split, it would scatter the layout
    if data.get("kind") == "multicopter":
        raise VehicleFileError(
            f"{fname}: a multicopter file: load it with vehicles.load "
            "(the underwater simulator and autopilot take kind = 'underwater' vehicles)"
        )
    extra = set(data) - _TOP_KEYS
    if extra:
        raise VehicleFileError(
            f"{fname}: unknown top-level keys {sorted(extra)}; allowed {sorted(_TOP_KEYS)}"
        )
    for tab in ("rigid_body", "hydrodynamics"):
        if not isinstance(data.get(tab), dict):
            raise VehicleFileError(f"{fname}: missing table [{tab}]")
    rb = data["rigid_body"]
    hy = data["hydrodynamics"]
    env = data.get("environment", {})
    if not isinstance(env, dict):
        raise VehicleFileError(f"{fname}: [environment] must be a table")
    kind = str(data.get("kind", "underwater"))
    if kind != "underwater":
        raise VehicleFileError(f"{fname}: kind {kind!r} not supported yet; use 'underwater'")
    w = f"{fname}: [rigid_body]"
    mass = _num(rb, "mass_kg", w, positive=True)
    inertia = _mat(rb, "inertia_kg_m2", w, 3)
    if np.linalg.eigvalsh(inertia).min() <= 0:
        raise VehicleFileError(f"{w}: inertia_kg_m2 must be positive definite")
    r_g = _vec(rb, "r_g_m", w, 3, default=[0.0, 0.0, 0.0])
    r_b = _vec(rb, "r_b_m", w, 3, default=[0.0, 0.0, 0.0])
    volume = _num(rb, "volume_m3", w, nonneg=True)
    we = f"{fname}: [environment]"
    rho = _num(env, "rho_kg_m3", we, positive=True, default=1000.0)
    g = _num(env, "g_m_s2", we, positive=True, default=9.81)
    wh = f"{fname}: [hydrodynamics]"
    ma = _mat(hy, "added_mass", wh, 6)
    dl = _mat(hy, "damping_linear", wh, 6)
    dq = _mat(hy, "damping_quadratic", wh, 6, default=np.zeros((6, 6)))
    thr = data.get("thrusters", [])
    if not isinstance(thr, list):
        raise VehicleFileError(f"{fname}: thrusters must be an array of [[thrusters]] tables")
    pwm_base = data.get("pwm", {})
    if not isinstance(pwm_base, dict) or "channel" in pwm_base:
        raise VehicleFileError(
            f"{fname}: [pwm] must be a table of defaults (neutral_us, range_us, deadband_us)"
        )
    thrusters = [_thruster(i, t, fname, pwm_base) for i, t in enumerate(thr)]
    for key in ("name", "esc_index", "node_id"):
        vals = [getattr(t, key) for t in thrusters]
        if len(set(vals)) != len(vals):
            raise VehicleFileError(f"{fname}: thruster {key} values must be unique, got {vals}")
    channels = [t.pwm.channel for t in thrusters]
    if len(set(channels)) != len(channels):
        raise VehicleFileError(f"{fname}: thruster pwm channels must be unique, got {channels}")
    sensors = data.get("sensors", {})
    ardusub = data.get("ardusub", {})
    if not isinstance(sensors, dict) or not isinstance(ardusub, dict):
        raise VehicleFileError(f"{fname}: [sensors] and [ardusub] must be tables")
    surface = data.get("surface", {})
    if not isinstance(surface, dict):
        raise VehicleFileError(f"{fname}: [surface] must be a table (hull_height_m = ...)")
    extra = set(surface) - {"hull_height_m"}
    if extra:
        raise VehicleFileError(f"{fname}: [surface]: unknown keys {sorted(extra)}; allowed ['hull_height_m']")
    hull = _num(surface, "hull_height_m", f"{fname}: [surface]", positive=True) if surface else 0.0
    model = VehicleModel(
        name=str(data.get("name", Path(fname).stem)),
        kind=kind,
        mass_kg=mass,
        inertia=inertia,
        r_g=r_g,
        r_b=r_b,
        volume_m3=volume,
        rho_kg_m3=rho,
        g=g,
        added_mass=ma,
        damping_linear=dl,
        damping_quadratic=dq,
        thrusters=thrusters,
        sensors=sensors,
        ardusub=ardusub,
        description=str(data.get("description", "")),
        source=fname,
        hull_height_m=hull,
    )
    if np.linalg.eigvalsh(0.5 * (model.mass_matrix + model.mass_matrix.T)).min() <= 0:
        raise VehicleFileError(
            f"{fname}: mass matrix M_RB + M_A is not positive definite; check CG and inertia"
        )
    return model


def load_vehicle(name_or_path: str | Path) -> VehicleModel:
    """Load an underwater vehicle by bundled name or .toml path. VehicleFileError (one line)."""
    path, data = read(name_or_path)
    return parse_vehicle(data, str(path))
