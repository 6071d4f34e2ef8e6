"""Adaptive nonlinear state feedback (ANSF, Fossen 2002) in the regressor form of seed 002 (Maalouf et al.),
depth and pitch on ac-rov, any subset of the 6 DOFs.

Frames and units (DESIGN.md): eta (NED m, ZYX rad), nu (body FRD), tau (body FRD N, N m). Per controlled DOF j
the parameters are theta_j = [M_j, D_j, G_j] (mass or inertia, linear damping, restoring coefficient), seed
002 (16)-(17): for z, G = W - B; for theta, G = z_G W (x_G = x_B = z_B = 0, the origin at the CB). Per sample
(own h):

- Commanded earth acceleration (19): a^n = eta_d_ddot - K_P eta_t - K_I int(eta_t) dt - K_D eta_t_dot, with
  eta_t = eta - eta_d (angles wrapped) and eta_t_dot = J(eta) nu - eta_d_dot, on the controlled DOFs (zero
  elsewhere).
- Body acceleration (11), (20): a^b = J^-1 (a^n - J_dot nu), J_dot by a backward difference of J over one
  sample (J^-1 as READINGS reads (20)-(21); for depth and pitch at small roll it is the paper's diagonal
  (20)).
- Regressor (18): Phi_j = [a^b_j, nu_j, r_j(eta)] with the restoring regressor r_j of Fossen's g(eta):
  X sin th, Y -cos th sin ph, Z -cos th cos ph (seed 002 (18)), K cos th sin ph, M sin th (seed 002 (18)), N
  0.
- Control (15): tau_j = Phi_j theta_hat_j.
- Adaptation (21)-(22): theta_hat_j_dot = -Gamma_j Phi_j' (J^-1 y_A)_j, y_A = c0 eta_t + c1 eta_t_dot (forward
  Euler at h); estimates kept inside +-ANSF_PMAX (a guard, not in the paper) and the mass estimate >= 1 % of
  its initial value.
- Table 1: c0 = 0.1, c1 = 0.05; K_P,z = 0.42, K_I,z = 0.055, K_D,z = 0.05, K_P,th = 0.2, K_I,th = 0.055,
  K_D,th = 0.05; Gamma_z = 0.2, Gamma_th = 1; initial M_z = 1 kg, D_z = 0.2 N s/m, (W - B) = 0.7 N,
  M_th = 0.117 kg m^2, D_th = 0.01 N m s/rad, z_G W = 0.055 N m. We start (W - B) at -0.7 N, not the printed
  +0.7: the sign of (18) and the paper's reported convergence to -0.95 N need it (READINGS.md); with +0.7 our
  buoyant ac-rov is first pushed 2 m up. ANSF_G0_Z sets it. Other vehicles start from their description
  (M_ii, D_l,ii, W - B or z_G W - z_B B), Table 1's gains on z and theta, (0.4, 0.05, 0.5, 0.2) elsewhere.
- The integral stops growing while the allocator reports saturation (notify_saturation(scale < 1)).
- Finding: with exact model cancellation E = int(eta_t) dt obeys E''' + K_D E'' + K_P E' + K_I E = 0 per
  DOF, stable only if K_D K_P > K_I (Routh). Table 1 breaks it (z: 0.05 x 0.42 = 0.021 < 0.055; theta: 0.01 <
  0.055), so on our ac-rov model the depth limit-cycles (held by the quadratic damping), on the shipped plant
  (box skin friction) and on one whose damping equals Table 1's initial estimates alike (docs/results.md). We
  keep Table 1 as the default (it is the paper's) and announce the violation in warnings() (drained list of
  strings, for STATUSTEXT) and in telemetry an_routh (0 = violated). Routh needs K_D > K_I / K_P = 0.13 (z)
  and 0.275 (theta); K_D = 2 on both settles the depth (docs/results.md, row `ansf K_D=2`), K_D = 0.5 meets
  Routh but creeps (docs/controllers.md).
- Defaults that are not the paper's (chosen): ANSF_PMAX = 1000, far above every Table 1 value (1 kg at most),
  only stops a diverging estimate before it overflows; the mass floor (1 % of the initial value) keeps the
  mass estimate positive (a negative one inverts the commanded acceleration); on DOFs other than z and theta
  (K_P, K_I, K_D, Gamma) = (0.4, 0.05, 0.5, 0.2): Table 1's depth Gamma, gains of Table 1's order that meet
  Routh (0.5 x 0.4 = 0.2 > 0.05).
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.control.base import Controller
from autopilot.control.regressors import check_inputs, positive_damping
from autopilot.types import ParamSpec, Reference
from common.checks import all_finite
from common.frames import jacobian, jacobian_inv, wrap_angle

DOF_NAMES = ("X", "Y", "Z", "K", "M", "N")
# seed 002 Table 1, per DOF index: (KP, KI, KD, Gamma, M0, D0, G0)
TABLE1 = {
    2: (0.42, 0.055, 0.05, 0.2, 1.0, 0.2, -0.7),  # (W - B) sign: see the module docstring
    4: (0.2, 0.055, 0.05, 1.0, 0.117, 0.01, 0.055),
}
C0, C1 = 0.1, 0.05  # c0, c1 of y_A (22), seed 002 Table 1
OTHER_DOF = (0.4, 0.05, 0.5, 0.2)  # (K_P, K_I, K_D, Gamma) off z and theta: chosen (module docstring)


def restoring_regressor(eta: np.ndarray) -> np.ndarray:
    """r(eta) (6): the trigonometric factor of each DOF's dominant restoring term (see module docstring)."""
    sf, cf = math.sin(eta[3]), math.cos(eta[3])
    st, ct = math.sin(eta[4]), math.cos(eta[4])
    return np.array([st, -ct * sf, -ct * cf, ct * sf, st, 0.0])


class ANSFController(Controller):
    """Seed 002 ANSF (module docstring). Params ANSF_*, telemetry an_M0, an_G0 ..."""

    name = "ansf"

    def __init__(self, vehicle, dofs: tuple[int, ...] = (2, 4), h: float = 0.02) -> None:
        super().__init__()
        self.dofs = tuple(int(d) for d in dofs)
        if not self.dofs or any(d < 0 or d > 5 for d in self.dofs) or len(set(self.dofs)) != len(self.dofs):
            raise ValueError(f"ansf: dofs must be distinct indices 0..5, got {dofs}")
        m = np.diag(np.asarray(vehicle.mass_matrix, dtype=float))
        d = np.diag(positive_damping(vehicle.damping_linear))
        w, b = float(vehicle.weight_n), float(vehicle.buoyancy_n)
        rg, rb = np.asarray(vehicle.r_g, dtype=float), np.asarray(vehicle.r_b, dtype=float)
        g_desc = [w - b, w - b, w - b, rg[2] * w - rb[2] * b, rg[2] * w - rb[2] * b, 0.0]
        specs = [
            ParamSpec("ANSF_H", float(h), 1e-4, 1.0, "s", "sample time"),
            ParamSpec("ANSF_C0", C0, 0.0, 1e3, "", "c0 of y_A (eq. 22, Table 1)"),
            ParamSpec("ANSF_C1", C1, 0.0, 1e3, "", "c1 of y_A (eq. 22, Table 1)"),
            ParamSpec("ANSF_PMAX", 1e3, 1e-6, 1e9, "", "guard: |theta_hat| bound"),
        ]
        for j in self.dofs:
            n = DOF_NAMES[j]
            kp, ki, kd, gam, m0, d0, g0 = TABLE1.get(j, (*OTHER_DOF, m[j], d[j], g_desc[j]))
            if getattr(vehicle, "name", "") != "ac-rov":  # Table 1's initial values describe ac-rov only
                m0, d0, g0 = m[j], d[j], g_desc[j]
            specs += [
                ParamSpec(f"ANSF_KP_{n}", kp, 0.0, 1e4, "1/s^2", f"K_P, {n} (eq. 19)"),
                ParamSpec(f"ANSF_KI_{n}", ki, 0.0, 1e4, "1/s^3", f"K_I, {n} (eq. 19)"),
                ParamSpec(f"ANSF_KD_{n}", kd, 0.0, 1e4, "1/s", f"K_D, {n} (eq. 19)"),
                ParamSpec(f"ANSF_GAM_{n}", gam, 0.0, 1e6, "", f"Gamma, {n} (eq. 21)"),
                ParamSpec(f"ANSF_M0_{n}", float(m0), 1e-6, 1e6, "", f"initial mass/inertia, {n}"),
                ParamSpec(f"ANSF_D0_{n}", float(d0), -1e6, 1e6, "", f"initial damping, {n}"),
                ParamSpec(f"ANSF_G0_{n}", float(g0), -1e6, 1e6, "", f"initial restoring coefficient, {n}"),
            ]
        self._add_params(specs)
        self._warnings: list[str] = []
        self._gains()
        self.reset()

    def routh_ok(self) -> np.ndarray:
        """Per controlled DOF: K_D K_P > K_I > 0 or K_I = 0 with K_D, K_P > 0 (the error dynamics are
        stable)."""
        return (self.kd * self.kp > self.ki) & (self.kp > 0) & (self.kd > 0)

    def warnings(self) -> list[str]:
        """New warnings since the last call (drained): gains whose error dynamics are unstable (Routh)."""
        out, self._warnings = self._warnings, []
        return out

    def _announce_guard(self, held: np.ndarray, pmax: float) -> None:
        """One warning per estimate when it reaches the +-ANSF_PMAX guard (again only after it left it)."""
        names = [DOF_NAMES[j] for j in self.dofs]
        for i, k in zip(*np.nonzero(held & ~self._held), strict=True):
            self._warnings.append(f"ansf: {'MDG'[k]}_{names[i]} estimate held at guard ANSF_PMAX={pmax:g}")
        self._held = held

    def _gains(self) -> None:
        v = self._values
        self.h = v["ANSF_H"]
        names = [DOF_NAMES[j] for j in self.dofs]
        self.kp = np.array([v[f"ANSF_KP_{n}"] for n in names])
        self.ki = np.array([v[f"ANSF_KI_{n}"] for n in names])
        self.kd = np.array([v[f"ANSF_KD_{n}"] for n in names])
        self.gam = np.array([v[f"ANSF_GAM_{n}"] for n in names])
        self.theta0 = np.array([[v[f"ANSF_{k}0_{n}"] for k in ("M", "D", "G")] for n in names])
        for n, ok, kp, ki, kd in zip(names, self.routh_ok(), self.kp, self.ki, self.kd, strict=True):
            if not ok:
                self._warnings.append(
                    f"ansf: {n} gains unstable (Routh K_D K_P > K_I): {kd:g} x {kp:g} <= {ki:g}"
                )

    def _on_param_changed(self, name: str, value: float) -> None:
        self._gains()

    def reset(self) -> None:
        self._held = np.zeros((len(self.dofs), 3), dtype=bool)
        self.theta = self._initial()
        self.integral = np.zeros(len(self.dofs))
        self.tau = np.zeros(6)
        self.t_last: float | None = None
        self._j_prev: np.ndarray | None = None
        self.saturated = False
        self.e = np.zeros(len(self.dofs))

    def _initial(self) -> np.ndarray:
        return self.theta0.copy()  # (n, 3): [M, D, G] per DOF, Table 1

    def notify_saturation(self, scale: float) -> None:
        self.saturated = bool(scale < 1.0 - 1e-9)

    def update(self, t: float, eta: np.ndarray, nu: np.ndarray, ref: Reference) -> np.ndarray:
        eta, nu = check_inputs(self.name, t, eta, nu, ref)
        sample = self._sample(t)
        if sample is None:
            return self.tau.copy()
        first, dt = sample
        v = self._values
        idx = list(self.dofs)
        jm, jinv = jacobian(eta), jacobian_inv(eta)
        et = eta - ref.eta_r
        et[3:] = wrap_angle(et[3:])
        et_dot = jm @ nu - ref.eta_r_dot
        e, e_dot = et[idx], et_dot[idx]
        a_n = np.zeros(6)
        a_n[idx] = ref.eta_r_ddot[idx] - self.kp * e - self.ki * self.integral - self.kd * e_dot  # (19)
        j_dot = np.zeros((6, 6)) if first else (jm - self._j_prev) / dt
        a_b = jinv @ (a_n - j_dot @ nu)  # (11), (20)
        rr = restoring_regressor(eta)
        phi = np.stack((a_b[idx], nu[idx], rr[idx]), axis=1)  # (18): (n, 3)
        tau_j = np.einsum("ij,ij->i", phi, self.theta)  # (15)
        y_a = np.zeros(6)
        y_a[idx] = v["ANSF_C0"] * e + v["ANSF_C1"] * e_dot  # (22)
        jy = (jinv @ y_a)[idx]
        theta_new = self.theta - dt * self.gam[:, None] * phi * jy[:, None]  # (21)
        pmax = v["ANSF_PMAX"]
        theta_new = np.clip(theta_new, -pmax, pmax)
        theta_new[:, 0] = np.maximum(theta_new[:, 0], 0.01 * self.theta0[:, 0])
        tau = np.zeros(6)
        tau[idx] = tau_j
        if not (all_finite(tau) and np.all(np.isfinite(theta_new))):  # tau 1-D: compiled; theta 2-D
            raise ValueError("ansf: non-finite control; state kept")
        new_i = self.integral + e * dt
        if self.saturated:
            new_i = np.where(np.abs(new_i) > np.abs(self.integral), self.integral, new_i)
        self.integral = new_i
        self._announce_guard(np.abs(theta_new) >= pmax * (1 - 1e-9), pmax)
        self.theta, self.tau, self.e = theta_new, tau, e
        self._j_prev, self.t_last = jm, float(t)
        return tau.copy()

    def telemetry(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for i in range(len(self.dofs)):
            out[f"an_M{i}"] = float(self.theta[i, 0])
            out[f"an_D{i}"] = float(self.theta[i, 1])
            out[f"an_G{i}"] = float(self.theta[i, 2])
            out[f"an_I{i}"] = float(self.integral[i])
        out["an_routh"] = float(self.routh_ok().all())
        return out
