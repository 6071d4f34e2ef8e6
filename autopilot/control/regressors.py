"""Model pieces the seeds' controllers use for their own model knowledge (Fossen 2011, SNAME notation).

Frames (DESIGN.md): eta = [x, y, z, phi, theta, psi] (NED m, ZYX rad); nu = [u, v, w, p, q, r] (body FRD m/s,
rad/s); generalised forces body FRD (N, N m) about the body origin CO. Pure functions and one small data
class, no state. J(eta) and g(eta) come from common.frames; this module adds C(nu) (from a mass
matrix, Fossen 2011 eq. 3.46 / 6.43 form), D(nu) (linear + quadratic, positive sign) and the regressor
vectors phi_i of seed 000
eq. (31) (r = sum_i U_i phi_i).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.checks import all_finite
from common.frames import cross3, restoring_forces

N_DTAC_TERMS = 15  # seed 000 eq. (31): U_1 .. U_15


def as_diag6(a, what: str = "value") -> np.ndarray:
    """A 6-vector from a scalar, a 6-vector or the diagonal of a 6x6 matrix."""
    m = np.asarray(a, dtype=float)
    if m.ndim == 0:
        return np.full(6, float(m))
    if m.shape == (6, 6):
        return np.diag(m).copy()
    m = m.reshape(-1)
    if m.shape != (6,):
        raise ValueError(f"{what} must be a scalar, a 6-vector or a 6x6 matrix, got shape {np.shape(a)}")
    return m


def coriolis_times(m: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """C(nu) nu (6) for a symmetric 6x6 inertia M (rigid body + added mass, about CO), Fossen 2011 eq. 3.46:
    with [a1; a2] = M nu, C(nu) nu = [w x a1; v x a1 + w x a2]. Energy-neutral: nu' C(nu) nu = 0."""
    a = m @ nu
    v, w = nu[:3], nu[3:]
    return np.concatenate((cross3(w, a[:3]), cross3(v, a[:3]) + cross3(w, a[3:])))


def coriolis_matrix(m: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """C(nu) (6x6, skew-symmetric) of Fossen 2011 eq. 3.46 for a symmetric M: C(nu) x = C(nu) applied to x,
    with C = [[0, -S(a1)], [-S(a1), -S(a2)]], [a1; a2] = M nu."""
    a = m @ nu
    c = np.zeros((6, 6))
    s1, s2 = _skew(a[:3]), _skew(a[3:])
    c[:3, 3:] = -s1
    c[3:, :3] = -s1
    c[3:, 3:] = -s2
    return c


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def positive_damping(a) -> np.ndarray:
    """6x6 damping with Fossen's positive sign (D nu opposes motion); hydrodynamic derivatives (X_u < 0) are
    negated. Accepts a 6-vector (diagonal) or a 6x6 matrix."""
    d = np.asarray(a, dtype=float)
    if d.ndim == 1:
        d = np.diag(d)
    if d.shape != (6, 6):
        raise ValueError(f"damping must be a 6-vector or 6x6, got shape {d.shape}")
    return -d if np.trace(d) < 0 else d


@dataclass
class RigidBodyModel:
    """What a model-based controller knows about the vehicle: M (6x6, kg / kg m^2), D_l, D_q (6x6, positive
    sign: D(nu) nu = D_l nu + D_q (|nu| .* nu)), weight W and buoyancy B (N), CG r_g and CB r_b (body, m)."""

    m: np.ndarray
    d_lin: np.ndarray
    d_quad: np.ndarray
    weight_n: float
    buoyancy_n: float
    r_g: np.ndarray
    r_b: np.ndarray

    @classmethod
    def from_vehicle(cls, vehicle) -> RigidBodyModel:
        """From a vehicles.model.VehicleModel (the description only, never the simulator's truth)."""
        return cls(
            m=np.asarray(vehicle.mass_matrix, dtype=float).copy(),
            d_lin=positive_damping(vehicle.damping_linear),
            d_quad=positive_damping(vehicle.damping_quadratic),
            weight_n=float(vehicle.weight_n),
            buoyancy_n=float(vehicle.buoyancy_n),
            r_g=np.asarray(vehicle.r_g, dtype=float).copy(),
            r_b=np.asarray(vehicle.r_b, dtype=float).copy(),
        )

    def c_times(self, nu: np.ndarray, x: np.ndarray | None = None) -> np.ndarray:
        """C(nu) x (default x = nu), body (N, N m)."""
        if x is None:
            return coriolis_times(self.m, nu)
        return coriolis_matrix(self.m, nu) @ x

    def d_matrix(self, nu: np.ndarray) -> np.ndarray:
        """D(nu) = D_l + D_q diag(|nu|) (6x6), so D(nu) x = D_l x + D_q (|nu| .* x)."""
        return self.d_lin + self.d_quad * np.abs(nu)[None, :]

    def g(self, eta: np.ndarray) -> np.ndarray:
        """g(eta) (6, body), Fossen 2011 eq. 4.6."""
        return restoring_forces(eta, self.weight_n, self.buoyancy_n, self.r_g, self.r_b)


def dtac_regressors(eta: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """phi (15 x 6) of seed 000 eq. (31), r = sum_i U_i phi_i (U_i 6x6):

    - i = 1..6: phi_i = nu_i nu (the factorisation C_v,i(nu) = nu_i 1 1' of C(nu) = sum_i C_i .* C_v,i(nu),
      eq. 4, for a Coriolis matrix linear in nu, so (U_i .* C_v,i) nu = nu_i U_i nu);
    - i = 7: phi_7 = nu (linear damping);
    - i = 8..13: phi_{7+k} = |nu_k| nu (quadratic damping, one U per DOF);
    - i = 14: g1 = [sin th, cos th sin ph, cos th cos ph, 0, 0, 0] (restoring forces: W - B along the body's
      down axis up to sign), i = 15: g2 = [0, 0, 0, sin th, cos th sin ph, cos th cos ph] (restoring moments),
      so that g(eta) = B1 g1 + B2 g2 (eq. 6) for any CG/CB.
    """
    phi = np.empty((N_DTAC_TERMS, 6))
    phi[0:6] = nu[:, None] * nu[None, :]
    phi[6] = nu
    phi[7:13] = np.abs(nu)[:, None] * nu[None, :]
    sf, cf = math.sin(eta[3]), math.cos(eta[3])
    st, ct = math.sin(eta[4]), math.cos(eta[4])
    trig = np.array([st, ct * sf, ct * cf])
    phi[13] = np.concatenate((trig, np.zeros(3)))
    phi[14] = np.concatenate((np.zeros(3), trig))
    return phi


def check_vec6(a, what: str) -> np.ndarray:
    """Float 6-vector, finite, or ValueError naming `what` (the finite check compiled: all_finite)."""
    v = np.asarray(a, dtype=float).reshape(-1)
    if v.shape != (6,):
        raise ValueError(f"{what} must have 6 elements, got shape {np.shape(a)}")
    if not all_finite(v):
        raise ValueError(f"{what}: non-finite value")
    return v


def check_inputs(name: str, t: float, eta, nu, ref) -> tuple[np.ndarray, np.ndarray]:
    """Validate one controller call (raise ValueError before any state is touched). The finite checks are
    compiled (common.checks.all_finite, the answer of np.all(np.isfinite(a))): they run every control step."""
    if not math.isfinite(float(t)):
        raise ValueError(f"{name}: non-finite t")
    e = check_vec6(eta, f"{name}: eta")
    n = check_vec6(nu, f"{name}: nu")
    for a in (ref.eta_r, ref.eta_r_dot, ref.eta_r_ddot):
        if not all_finite(np.asarray(a, dtype=float).reshape(-1)):
            raise ValueError(f"{name}: non-finite reference")
    return e, n
