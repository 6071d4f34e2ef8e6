"""L1 adaptive controller of seed 002 (Maalouf et al.), depth and pitch on ac-rov, any subset of the 6 DOFs.

Frames and units (DESIGN.md): eta (NED m, ZYX rad), nu (body FRD), tau (body FRD N, N m). The controlled DOFs
(default z and theta, seed 002 section 3.2.2) are worked in the earth frame: per DOF j, x = [eta_j; eta_j_dot]
(eta_dot = J(eta) nu), and the state of all of them is x = [eta_1 (n); eta_2 (n)] of (31).

- Model (31)-(32), Remark 1: A = [[0, I], [0, -D M^-1]], B_m = [0; M^-1] with the constant M_j = M_ii and
  D_j = D_l,ii of the vehicle description (body values used in the earth frame, Remark 1). u_m = -k_m x with
  k_m placing a double pole at -w_m per DOF (k_m = [M w_m^2, 2 M w_m - D]; the paper gives no k_m; w_m =
  0.5 rad/s chosen, WM_DEFAULT), so A_m = A - B_m k_m is Hurwitz.
- Predictor (28): x_hat_dot = A_m x_hat + B_m (u_a + theta_hat ||x||_inf + sigma_hat) (omega = I, not adapted,
  as in the paper's experiments).
- Adaptation, two laws (READINGS.md; L1_LAW):
  0 (default) piecewise-constant law (Cao and Hovakimyan): at each sample Ts = h,
    sigma_full = -Phi(Ts)^-1 e^(A_m Ts) x_tilde, Phi(Ts) = A_m^-1 (e^(A_m Ts) - I); the predictor then takes
    sigma_full directly (exact discrete step). The control takes the matched part of the disturbance that
    acted over the past sample, sigma_hat = B_m^+ e^(-A_m Ts) sigma_full = -B_m^+ Phi^-1 x_tilde (B_m^+
    sigma_full itself is biased by e^(A_m Ts): 2 % of W - B at Ts = 0.02 s, a 1.7 cm depth offset on ac-rov).
    sigma_hat lumps theta ||x|| + sigma (theta_hat stays 0). Stable at the 50 Hz loop rate.
  1 projection-based gradient (29): theta_hat_dot = Gamma Proj(theta_hat, -(x_tilde' P B_m)' ||x||_inf),
    sigma_hat_dot = Gamma Proj(sigma_hat, -(x_tilde' P B_m)'), A_m' P + P A_m = -Q (read as in READINGS), Q =
    L1_Q I, integrated by forward Euler with L1_NSUB substeps per sample; Proj the smooth projection operator
    (Lavretsky) onto |theta_j| <= L1_THMAX, |sigma_j| <= L1_SGMAX (epsilon 0.1).
- Control law (30): u_a = -k D(s) (eta_hat_l - k_g r), D(s) = 1/s (so C(s) = k / (s + k)), eta_hat_l = u_a +
  theta_hat ||x||_inf + sigma_hat (sigma_hat included, READINGS.md), k_g = -(C A_m^-1 B_m)^-1, r = eta_d of
  the controlled DOFs. Table 2: k_z = 0.4, k_theta = 0.3, Gamma_z = 10000, Gamma_theta = 1300 (Gamma is used
  by the gradient law, L1_LAW 1, only); estimates start at 0.
- Output: u = u_m + u_a (earth-frame generalised force on the controlled DOFs), tau = J(eta)^T u (the paper's
  u = K^-1 T^-1 J^T (u_a + u_m) before the thruster mapping, which the allocator does).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from autopilot.control.base import Controller, vector_norm
from autopilot.control.regressors import check_inputs, positive_damping
from autopilot.types import ParamSpec, Reference
from common.checks import all_finite
from common.frames import jacobian, wrap_angle

DOF_NAMES = ("X", "Y", "Z", "K", "M", "N")
TABLE2 = {2: (0.4, 10000.0), 4: (0.3, 1300.0)}  # DOF index: (k, Gamma), seed 002 Table 2
# Table 2's Gamma enters only the gradient law (29), L1_LAW = 1; the default piecewise-constant law has no
# adaptation gain (its rate is set by the sample time Ts, READINGS.md).
#: Chosen (the paper gives no k_m): the reference model's double pole, rad/s, on every DOF (depth and pitch
#: alike). It settles (5 %) in 4.74 / w_m = 9.5 s, well inside the paper's 40 s ramps and 40-75 s settling
#: times, and its state feedback k_m = [M w_m^2, 2 M w_m - D] stays far inside the actuators: on ac-rov a 10
#: cm depth error asks 0.11 N of the 2 N heave, a 10 deg pitch error 0.005 N m of the 0.12 N m the two 1 N
#: thrusters at +-0.06 m give. Faster poles raise the gain of the estimator's noise in u_m.
WM_DEFAULT = 0.5
#: Chosen: Lavretsky's projection tolerance epsilon; the outward adaptation fades out over the last 5 % of the
#: bound (from bound / sqrt(1 + eps) = 0.95 bound).
PROJ_EPS = 0.1
#: Chosen projection bounds of the gradient law (L1_LAW 1): 5 N (sigma_hat) and 5 N per unit of ||x||_inf
#: (theta_hat; ||x|| is about 1 m or rad here) are 2.5x ac-rov's total vertical thrust (2 x 1 N): an estimate
#: beyond what the thrusters can cancel is of no use to (30), and the margin keeps the bound away from a
#: converging estimate (W - B = -0.95 N).
THMAX_DEFAULT, SGMAX_DEFAULT = 5.0, 5.0


def proj(theta: np.ndarray, y: np.ndarray, bound: float, eps: float = PROJ_EPS) -> np.ndarray:
    """Element-wise smooth projection operator: y unchanged inside, its outward part faded out between
    |theta| = bound / sqrt(1 + eps) and bound (f(theta) = ((1 + eps) theta^2 - bound^2) / (eps bound^2))."""
    f = ((1.0 + eps) * theta**2 - bound**2) / (eps * bound**2)
    out = (f > 0.0) & (y * theta > 0.0)
    return np.where(out, y * (1.0 - np.minimum(f, 1.0)), y)


class L1Controller(Controller):
    """Seed 002 L1 adaptive controller (module docstring). Params L1_*, telemetry theta0, sigma0 ..."""

    name = "l1"

    def __init__(self, vehicle, dofs: tuple[int, ...] = (2, 4), h: float = 0.02) -> None:
        super().__init__()
        self.dofs = tuple(int(d) for d in dofs)
        if not self.dofs or any(d < 0 or d > 5 for d in self.dofs) or len(set(self.dofs)) != len(self.dofs):
            raise ValueError(f"l1: dofs must be distinct indices 0..5, got {dofs}")
        m = np.diag(np.asarray(vehicle.mass_matrix, dtype=float))
        d = np.diag(positive_damping(vehicle.damping_linear))
        self.m_j = m[list(self.dofs)]
        self.d_j = d[list(self.dofs)]
        specs = [
            ParamSpec("L1_H", float(h), 1e-4, 1.0, "s", "sample time"),
            ParamSpec("L1_LAW", 0.0, 0.0, 1.0, "", "adaptation: 0 piecewise-constant, 1 gradient (29)"),
            ParamSpec("L1_NSUB", 20.0, 1.0, 10000.0, "", "Euler substeps per sample (L1_LAW 1)"),
            ParamSpec("L1_Q", 0.01, 1e-9, 1e6, "", "Q = L1_Q I of the Lyapunov equation (L1_LAW 1)"),
            ParamSpec("L1_THMAX", THMAX_DEFAULT, 1e-9, 1e6, "", "projection bound of |theta_hat|"),
            ParamSpec("L1_SGMAX", SGMAX_DEFAULT, 1e-9, 1e6, "N", "projection bound of |sigma_hat|"),
        ]
        for j in self.dofs:
            k, gam = TABLE2.get(j, (0.4, 10000.0))
            n = DOF_NAMES[j]
            specs += [
                ParamSpec(f"L1_K_{n}", k, 1e-6, 1e4, "1/s", f"filter gain k, {n} (eq. 30, Table 2)"),
                ParamSpec(f"L1_GAM_{n}", gam, 0.0, 1e9, "", f"Gamma, {n} (Table 2; L1_LAW 1 only)"),
                ParamSpec(f"L1_WM_{n}", WM_DEFAULT, 1e-3, 100.0, "rad/s", f"A_m double pole w_m, {n}"),
            ]
        self._add_params(specs)
        self._gains()
        self.reset()

    # -- parameters ------------------------------------------------------------------------------------------
    def _gains(self) -> None:
        v = self._values
        self.h = v["L1_H"]
        names = [DOF_NAMES[j] for j in self.dofs]
        self.k = np.array([v[f"L1_K_{n}"] for n in names])
        self.gam = np.array([v[f"L1_GAM_{n}"] for n in names])
        wm = np.array([v[f"L1_WM_{n}"] for n in names])
        n = len(self.dofs)
        self.km1 = self.m_j * wm**2
        self.km2 = 2.0 * self.m_j * wm - self.d_j
        a_m = np.zeros((2 * n, 2 * n))
        a_m[:n, n:] = np.eye(n)
        a_m[n:, :n] = -np.diag(self.km1 / self.m_j)
        a_m[n:, n:] = -np.diag((self.d_j + self.km2) / self.m_j)
        b_m = np.zeros((2 * n, n))
        b_m[n:, :] = np.diag(1.0 / self.m_j)
        self.a_m, self.b_m = a_m, b_m
        c = np.zeros((n, 2 * n))
        c[:, :n] = np.eye(n)
        self.k_g = -np.linalg.inv(c @ np.linalg.solve(a_m, b_m))
        self.p = scipy.linalg.solve_continuous_lyapunov(a_m.T, -v["L1_Q"] * np.eye(2 * n))
        ts = self.h
        self.e_at = scipy.linalg.expm(a_m * ts)
        self.phi = np.linalg.solve(a_m, self.e_at - np.eye(2 * n))
        self.pwc_gain = -np.linalg.solve(self.phi, self.e_at)
        self.sigma_past = -np.linalg.inv(self.phi)  # e^(-A_m Ts) sigma_full: what acted over the past sample
        self.b_pinv = np.linalg.pinv(b_m)

    def _validate(self, name: str, value: float) -> None:
        if name == "L1_LAW" and value not in (0.0, 1.0):
            raise ValueError(f"L1_LAW must be 0 or 1, got {value:g}")
        if name.startswith("L1_WM_"):
            j = DOF_NAMES.index(name[-1])
            i = self.dofs.index(j)
            if 2.0 * self.m_j[i] * value - self.d_j[i] < -self.d_j[i]:
                raise ValueError(f"{name}: A_m would not be Hurwitz")

    def _on_param_changed(self, name: str, value: float) -> None:
        self._gains()

    def reset(self) -> None:
        n = len(self.dofs)
        self.x_hat: np.ndarray | None = None
        self.theta = np.zeros(n)  # estimates start at zero (Table 2)
        self.sigma = np.zeros(n)
        self.sigma_full = np.zeros(2 * n)
        self.u_a = np.zeros(n)
        self.u = np.zeros(n)
        self.tau = np.zeros(6)
        self.x_tilde = np.zeros(2 * n)
        self.t_last: float | None = None
        self._held = np.zeros((2, n), dtype=bool)  # theta, sigma per DOF at their projection bound
        self._warnings: list[str] = getattr(self, "_warnings", [])

    def warnings(self) -> list[str]:
        """New warnings since the last call (drained): an estimate reached its projection bound (L1_LAW 1;
        the piecewise-constant law has no projection, its sigma_hat is a function of x_tilde)."""
        out, self._warnings = self._warnings, []
        return out

    def _announce_bounds(self, theta: np.ndarray, sigma: np.ndarray, thmax: float, sgmax: float) -> None:
        held = np.vstack((np.abs(theta) >= thmax * (1 - 1e-6), np.abs(sigma) >= sgmax * (1 - 1e-6)))
        for k, i in zip(*np.nonzero(held & ~self._held), strict=True):
            name, bound = (("theta", f"L1_THMAX={thmax:g}"), ("sigma", f"L1_SGMAX={sgmax:g}"))[k]
            self._warnings.append(f"l1: {name}_hat of DOF {self.dofs[i]} held at projection bound {bound}")
        self._held = held

    def state(self, eta: np.ndarray, nu: np.ndarray, jm: np.ndarray | None = None) -> np.ndarray:
        """x = [eta_j; eta_j_dot] of the controlled DOFs (earth frame); jm: J(eta) when the caller has it."""
        idx = list(self.dofs)
        return np.concatenate((eta[idx], ((jacobian(eta) if jm is None else jm) @ nu)[idx]))

    # -- the law ---------------------------------------------------------------------------------------------
    def update(self, t: float, eta: np.ndarray, nu: np.ndarray, ref: Reference) -> np.ndarray:
        eta, nu = check_inputs(self.name, t, eta, nu, ref)
        h = self.h
        if self._in_hold(t):
            return self.tau.copy()
        v = self._values
        idx = list(self.dofs)
        n = len(idx)
        jm = jacobian(eta)  # J(eta) of this sample, for the state and the output
        x = self.state(eta, nu, jm)
        r = ref.eta_r[idx].copy()
        for i, j in enumerate(idx):  # angles: work relative to the measured angle's branch
            if j >= 3:
                r[i] = x[i] + float(wrap_angle(r[i] - x[i]))
        if self.x_hat is None:
            self.x_hat = x.copy()
        xn = float(np.max(np.abs(x)))
        x_tilde = self.x_hat - x
        u_m = -(self.km1 * x[:n] + self.km2 * x[n:])
        law_pwc = v["L1_LAW"] == 0.0
        if law_pwc:
            self.sigma_full = self.pwc_gain @ x_tilde
            self.sigma = self.b_pinv @ self.sigma_past @ x_tilde
            self.theta[:] = 0.0
            eta_l = self.u_a + self.sigma
            u_a_new = self.u_a + h * (-self.k * (eta_l - self.k_g @ r))
            # exact predictor step over [t, t + h] with u_a held and sigma_full constant
            x_hat_new = self.e_at @ self.x_hat + self.phi @ (self.b_m @ self.u_a + self.sigma_full)
            theta, sigma = self.theta, self.sigma
        else:
            nsub = int(v["L1_NSUB"])
            dt = h / nsub
            x_hat, theta, sigma, u_a = (
                self.x_hat.copy(),
                self.theta.copy(),
                self.sigma.copy(),
                self.u_a.copy(),
            )
            thmax, sgmax = v["L1_THMAX"], v["L1_SGMAX"]
            for _ in range(nsub):  # x held over the sample (zero-order hold of the measurement)
                xt = x_hat - x
                g = -(xt @ self.p @ self.b_m)
                x_hat = x_hat + dt * (self.a_m @ x_hat + self.b_m @ (u_a + theta * xn + sigma))
                theta = theta + dt * self.gam * proj(theta, g * xn, thmax)
                sigma = sigma + dt * self.gam * proj(sigma, g, sgmax)
                theta = np.clip(theta, -thmax, thmax)
                sigma = np.clip(sigma, -sgmax, sgmax)
                u_a = u_a + dt * (-self.k * (u_a + theta * xn + sigma - self.k_g @ r))
            x_hat_new, u_a_new = x_hat, u_a
        u_out = u_m + self.u_a  # the filter state at this sample (strictly proper D(s): no feed-through)
        full = np.zeros(6)
        full[idx] = u_out
        tau = jm.T @ full
        if not (all_finite(tau) and all_finite(x_hat_new) and all_finite(u_a_new)):  # compiled checks
            raise ValueError("l1: non-finite control; state kept")
        self.x_hat, self.u_a = x_hat_new, u_a_new
        if not law_pwc:
            self._announce_bounds(theta, sigma, v["L1_THMAX"], v["L1_SGMAX"])
            self.theta, self.sigma = theta, sigma
        self.x_tilde, self.u, self.tau, self.t_last = x_tilde, u_out, tau, float(t)
        return tau.copy()

    def telemetry(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for i in range(len(self.dofs)):
            out[f"theta{i}"] = float(self.theta[i])
            out[f"sigma{i}"] = float(self.sigma[i])
            out[f"omega{i}"] = 1.0  # omega = I, not adapted (Table 2 / docs/controllers.md)
            out[f"l1_ua{i}"] = float(self.u_a[i])
        out["l1_xtil"] = vector_norm(self.x_tilde)
        return out
