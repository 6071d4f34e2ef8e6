"""Multicopter vehicle files (TOML, kind = "multicopter") -> MulticopterModel. Pure data, no numba.

The autopilot may import this module for the vehicle *description* (mass, inertia, rotor geometry, mixer);
the dynamics are in vehicle_sim.physics.multicopter.

Frames and units (DESIGN.md): body FRD about the CG, earth NED; SI. A rotor i sits at r_i (body, m, z = 0
plane), pushes along body -z (up) with F_i = kT w_i^2 (N) and reacts on the body with the yaw torque
-spin_i kQ w_i^2 (N m), spin_i = +1 for a rotor turning CW seen from above (angular velocity along +z FRD).
Normalised command c_i in [0, 1] (negative commands read as 0: the motors do not reverse) maps to the rotor
speed set-point w_max c_i (rad/s); esc.RawCommand.cmd = round(c_i * 8191).

File layout (vehicles/quad-x.toml)::

    name, kind = "multicopter", description
    [rigid_body]   mass_kg, inertia_kg_m2 (3 diag or 3x3, at mass_kg), inertia_scales_with_mass
    [environment]  rho_kg_m3, g_m_s2
    [motor]        arm_m, thrust_coeff, drag_coeff, rotor_inertia_kg_m2, omega_max_rad_s, time_constant_s
    [[rotors]]     name, position_m, spin (+1/-1), esc_index, node_id
    [aerodynamics] drag_area_m2 (3), rot_drag_coeff (3), hub_force_coeff
    [ground]       stiffness_n_m, damping_ratio, friction_mu
    [[payloads]]   name, mass_kg   (released in file order)
    [sensors]      plain numbers
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from vehicles.files import VehicleFileError, read
from vehicles.model import _num as _read_num
from vehicles.model import _vec


@dataclass(frozen=True)
class RotorSpec:
    """One rotor: position (body FRD, m), spin (+1 CW seen from above, -1 CCW), ESC slot and node id."""

    name: str
    position: np.ndarray
    spin: int
    esc_index: int
    node_id: int


@dataclass(frozen=True)
class PayloadSpec:
    """A releasable load (kg), carried at the CG."""

    name: str
    mass_kg: float


@dataclass
class MulticopterModel:
    """Everything the multicopter dynamics and a controller need (SI, body FRD about the CG)."""

    name: str
    mass_kg: float  # vehicle without payloads
    inertia: np.ndarray  # 3x3 at mass_kg, kg m^2
    inertia_scales_with_mass: bool
    rho_kg_m3: float
    g: float
    arm_m: float
    thrust_coeff: float  # kT, N s^2
    drag_coeff: float  # kQ, N m s^2
    rotor_inertia: float  # JR, kg m^2
    omega_max: float  # rad/s
    motor_time_constant_s: float
    rotors: list[RotorSpec]
    drag_area: np.ndarray  # C_u C_v C_w, m^2
    rot_drag_coeff: np.ndarray  # C_p C_q C_r, m^5
    hub_force_coeff: float
    ground_stiffness: float = 2.0e4
    ground_damping_ratio: float = 0.8
    friction_mu: float = 0.6
    payloads: list[PayloadSpec] = field(default_factory=list)
    sensors: dict[str, Any] = field(default_factory=dict)
    description: str = ""
    source: str = ""
    kind: str = "multicopter"

    @property
    def n_rotors(self) -> int:
        return len(self.rotors)

    @property
    def total_mass_kg(self) -> float:
        """Vehicle plus every payload in the file (the take-off mass)."""
        return self.mass_kg + sum(p.mass_kg for p in self.payloads)

    @property
    def max_rotor_thrust_n(self) -> float:
        return self.thrust_coeff * self.omega_max**2

    def inertia_at(self, mass_kg: float) -> np.ndarray:
        """Inertia (3x3, kg m^2) at total mass mass_kg: scaled by mass_kg / mass_kg(file) when the file asks
        (seed 004 section 5), else the file's value."""
        if self.inertia_scales_with_mass:
            return self.inertia * (mass_kg / self.mass_kg)
        return self.inertia.copy()

    def mixer_matrix(self) -> np.ndarray:
        """A (4 x n): [T, K, M, N] = A F with F the rotor thrusts (N), T the total thrust (N, along body -z),
        K M N the body FRD moments (N m): K = -sum y_i F_i, M = sum x_i F_i, N = -sum spin_i (kQ/kT) F_i."""
        c = self.drag_coeff / self.thrust_coeff
        a = np.zeros((4, self.n_rotors))
        for i, r in enumerate(self.rotors):
            a[:, i] = [1.0, -r.position[1], r.position[0], -r.spin * c]
        return a

    def copy(self, **changes: Any) -> MulticopterModel:
        return replace(self, **changes)


def _num(d: dict, key: str, where: str, **kw) -> float:
    """vehicle.py's TOML number reader, refusing +-inf too."""
    return _read_num(d, key, where, finite=True, **kw)


def parse_multicopter(data: dict[str, Any], fname: str = "<dict>") -> MulticopterModel:
    """Build a MulticopterModel from a parsed TOML dict. Raises VehicleFileError (one line)."""
    # long: a table-like parser, one block per TOML table in file order; split, it would scatter the layout
    if data.get("kind") != "multicopter":
        raise VehicleFileError(f"{fname}: kind must be 'multicopter', got {data.get('kind')!r}")
    for tab in ("rigid_body", "motor"):
        if not isinstance(data.get(tab), dict):
            raise VehicleFileError(f"{fname}: missing table [{tab}]")
    rb, mo = data["rigid_body"], data["motor"]
    env = data.get("environment", {})
    aero = data.get("aerodynamics", {})
    gr = data.get("ground", {})
    w = f"{fname}: [rigid_body]"
    mass = _num(rb, "mass_kg", w, positive=True)
    try:
        inertia = np.array(rb["inertia_kg_m2"], dtype=float)
    except (KeyError, TypeError, ValueError):
        raise VehicleFileError(f"{w}: inertia_kg_m2 must be 3 numbers or 3x3 rows") from None
    if inertia.shape == (3,):
        inertia = np.diag(inertia)
    if inertia.shape != (3, 3) or not np.all(np.isfinite(inertia)) or not np.allclose(inertia, inertia.T):
        raise VehicleFileError(f"{w}: inertia_kg_m2 must be 3 numbers or a symmetric 3x3")
    if np.linalg.eigvalsh(inertia).min() <= 0:
        raise VehicleFileError(f"{w}: inertia_kg_m2 must be positive definite")
    wm = f"{fname}: [motor]"
    rotors_raw = data.get("rotors", [])
    if not isinstance(rotors_raw, list) or len(rotors_raw) < 3:
        raise VehicleFileError(f"{fname}: need at least 3 [[rotors]] tables")
    rotors = []
    for i, r in enumerate(rotors_raw):
        wr = f"{fname}: rotors[{i}]"
        spin = r.get("spin")
        if spin not in (1, -1):
            raise VehicleFileError(f"{wr}: spin must be +1 (CW from above) or -1 (CCW), got {spin!r}")
        esc, node = r.get("esc_index", i), r.get("node_id", 30 + i)
        if not isinstance(esc, int) or not 0 <= esc < 20 or not isinstance(node, int) or not 1 <= node <= 127:
            raise VehicleFileError(f"{wr}: esc_index must be 0..19 and node_id 1..127")
        rotors.append(
            RotorSpec(str(r.get("name", f"m{i + 1}")), _vec(r, "position_m", wr, 3), spin, esc, node)
        )
    for key in ("esc_index", "node_id", "name"):
        vals = [getattr(r, key) for r in rotors]
        if len(set(vals)) != len(vals):
            raise VehicleFileError(f"{fname}: rotor {key} values must be unique, got {vals}")
    payloads = []
    for i, p in enumerate(data.get("payloads", [])):
        payloads.append(
            PayloadSpec(
                str(p.get("name", f"p{i + 1}")), _num(p, "mass_kg", f"{fname}: payloads[{i}]", positive=True)
            )
        )
    wa = f"{fname}: [aerodynamics]"
    model = MulticopterModel(
        name=str(data.get("name", Path(fname).stem)),
        mass_kg=mass,
        inertia=inertia,
        inertia_scales_with_mass=bool(rb.get("inertia_scales_with_mass", False)),
        rho_kg_m3=_num(env, "rho_kg_m3", f"{fname}: [environment]", positive=True, default=1.225),
        g=_num(env, "g_m_s2", f"{fname}: [environment]", positive=True, default=9.81),
        arm_m=_num(mo, "arm_m", wm, positive=True),
        thrust_coeff=_num(mo, "thrust_coeff", wm, positive=True),
        drag_coeff=_num(mo, "drag_coeff", wm, positive=True),
        rotor_inertia=_num(mo, "rotor_inertia_kg_m2", wm, nonneg=True, default=0.0),
        omega_max=_num(mo, "omega_max_rad_s", wm, positive=True),
        motor_time_constant_s=_num(mo, "time_constant_s", wm, nonneg=True, default=0.0),
        rotors=rotors,
        drag_area=_vec(aero, "drag_area_m2", wa, 3, default=[0.0, 0.0, 0.0], nonneg=True),
        rot_drag_coeff=_vec(aero, "rot_drag_coeff", wa, 3, default=[0.0, 0.0, 0.0], nonneg=True),
        hub_force_coeff=_num(aero, "hub_force_coeff", wa, nonneg=True, default=0.0),
        ground_stiffness=_num(gr, "stiffness_n_m", f"{fname}: [ground]", positive=True, default=2.0e4),
        ground_damping_ratio=_num(gr, "damping_ratio", f"{fname}: [ground]", nonneg=True, default=0.8),
        friction_mu=_num(gr, "friction_mu", f"{fname}: [ground]", nonneg=True, default=0.6),
        payloads=payloads,
        sensors=dict(data.get("sensors", {})),
        description=str(data.get("description", "")),
        source=fname,
    )
    if np.linalg.matrix_rank(model.mixer_matrix()) < 4:
        raise VehicleFileError(
            f"{fname}: rotor layout cannot produce thrust, roll, pitch and yaw independently"
        )
    return model


def load_multicopter(name_or_path: str | Path) -> MulticopterModel:
    """Load a multicopter by bundled name (e.g. 'quad-x') or .toml path. VehicleFileError (one line)."""
    path, data = read(name_or_path)
    return parse_multicopter(data, str(path))
