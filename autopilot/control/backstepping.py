"""Six-DOF vectorial backstepping with a disturbance observer, actuator dynamics and tanh saturation (seed
003, von Ellenrieder 2018).

Frames and units (DESIGN.md): eta (NED m, ZYX rad), nu = v (body FRD m/s, rad/s), tau (body FRD N, N m). Per
sample (own sample time h, param BS_H; between samples tau is held):

- Errors and reference (3)-(5), (14)-(15): eta_t = eta - eta_d (angles wrapped); eta_r_dot = alpha1 =
  eta_d_dot - Lambda eta_t; v_r = J^-1 eta_r_dot; s = eta_dot - eta_r_dot, eta_dot = J(eta) v.
- v_r_dot = J^-1 (eta_d_ddot - Lambda eta_t_dot) + (d/dt J^-1) eta_r_dot, the last term by a backward
  difference of J^-1 over one sample (J^-1 is known; its derivative is not measured).
- Stabilising function (23): alpha2 = M v_r_dot + C(v) v_r + D(v) v_r + g(eta) - J^T Kd s - J^T Kp eta_t,
  with M, C, D, g from the vehicle description (autopilot.control.regressors.RigidBodyModel).
- Actuators (7), (9): T u_dot = -u + u_c, tau_i(u_i) = u_iM tanh(u_i / u_iM). The actuator state u is not
  measured: the controller integrates (7) itself (exact zero-order-hold step) from the u_c it sent.
- Virtual control (22): tau(u) = z + alpha2 - d_hat, so z = tau(u) - alpha2 + d_hat.
- Control law (32): u_c = u + T (d tau/du)^-1 (alpha2_dot - d_hat_dot - J^-1 s - Kz z), d tau/du =
  diag(sech^2(u_i / u_iM)); alpha2_dot and d_hat_dot are backward differences low-passed with time constant
  BS_TF. u_c is clipped to +-range u_iM (range = the tanh curves' gain: what vehicle_sim's actuator reaches
  at a command of 1; actuator_model).
- Disturbance observer (33)-(34): d_hat = q + K0 M v; q_dot = -K0 q - K0 [-C(v) v - D(v) v - g(eta) + tau(u) +
  K0 M v] (forward Euler at h).
- Output: tau(u_c) = u_M tanh(u_c / u_M), the force the actuators settle to; through vehicle_sim's tanh curve
  (u = 3 u_M c) and its lag the plant's actuator then follows (7) towards u_c exactly (B = I on auv-6dof).
  On a vehicle with a thruster allocation this is an approximation.
- Gain conditions (47)-(49), refused in set_param: lambda_min(K0) > 1; lambda_min(Kd) > 1 - lambda_D,min
  (lambda_D,min of the linear damping, D(v) >= D_l); mu > C_d / (2 B0), C_d = rho^2 / 2 (rho bound of |d_dot|,
  BS_RHO; B0 the level of V3 the initial state is inside, BS_B0), mu of (46) =
  min(lambda_min(Kp Lambda) / lambda_max(Kp), lambda_min(Kz), lambda_min(K0 - 1),
      (lambda_D,min + lambda_min(Kd) - 1) / lambda_M,max).

The actuator model comes from the vehicle file (actuator_model): T = the thrusters' time constant (auv-6dof:
0.25 s, seed 003's T), u_M = their authority per DOF, and the command range of u_c = the tanh curves' gain
(vehicle_sim's TanhCurve u = gain u_M c: 3 on auv-6dof). A vehicle whose thrusters are not tanh actuators of
one DOF each (bluerov2-heavy: T200 thrusters through an allocation) does not fit (9); the controller then
keeps the range 3 (chosen: tanh(3) = 0.995, the law may ask for all of u_M) and announces the mismatch in
warnings() at its first step (STATUSTEXT).

Gains are not in the paper; each default follows a design rule from Lambda, the mass matrix and T (chosen,
docs/controllers.md):
- Lambda = 0.5 /s (LAMBDA_DEFAULT): the path loop's time constant 2 s is 8 x seed 003's actuator T = 0.25 s,
  so the cascade's outer loop is well slower than the actuator loop it commands, and on the 1 m/s sine path
  the commands stay inside the saturation (docs/controllers.md: stiffer Lambda clips u_c).
- Kp = M_ii Lambda^2: the eta_t loop's natural frequency sqrt(Kp / M_ii) equals Lambda.
- Kd = max(1, 2 Lambda M_ii): the s loop's pole Kd / M_ii at 2 Lambda (twice as fast as the eta_t loop),
  floored at 1 so that (48) holds on the light rotational DOFs (lambda_D,min >= 0).
- Kz = 1 / T: the actuator-error loop z at the actuator's own bandwidth (4 /s on auv-6dof).
- K0 = max(2, 1 / (2 T)) /s: the observer's time constant twice the actuator's (its estimate is cancelled
  through the actuators, it need not be faster than them), at least twice (47)'s bound K0 > 1. auv-6dof: 2 /s
  (0.5 s, between the path loop's 2 s and the actuator's 0.25 s); bluerov2-heavy (T = 0.05 s): 10 /s, which
  halves the pitch excursion of a 2 kg payload (docs/controllers.md).
- BS_TF = T / 5 (0.05 s on auv-6dof, 5 samples of h = 0.01 s): smooths the backward differences' noise while
  adding little lag inside the actuator loop.
- rho = 0.5 N/s: the RMS rate of seed 003 case 2's largest disturbance component as sampled at h = 0.01 s
  (a_n sqrt(0.01 s) / 0.01 s = 0.047 / 0.1 = 0.47 N/s; scenario seed003-case2); case 3's x5 gives 2.5 N/s,
  for which our gains do not meet (49) (mu = 0.0015 < 2.5^2 / 4 / B0 = 0.011).
- B0 = 1/2 sum_i u_M,i^2 (auv-6dof: 138): a bound of V3 at the start when the vehicle starts at rest on the
  path: eta_t = s = 0, the actuators at rest, so V3(0) = 1/2 |z(0)|^2 + 1/2 |d(0)|^2 with z(0) = -g(eta0),
  inside B0 whenever the restoring force is within the actuators' range (auv-6dof: 1/2 7^2 + case 2's
  1/2 |b0|^2 = 25). Then (49) asks mu > rho^2 / (4 B0) = 4.5e-4 (mu = 0.0015 on auv-6dof).
h = 0.01 s (the actuator time constant 0.25 s is 25 samples).
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.control.base import Controller, vector_norm
from autopilot.control.regressors import RigidBodyModel, check_inputs, coriolis_matrix
from autopilot.types import ParamSpec, Reference
from common.checks import all_finite
from common.frames import jacobian, jacobian_inv, wrap_angle

DOFS = ("X", "Y", "Z", "K", "M", "N")
TAU_SAT_SEED003 = (7.00, 9.49, 9.49, 0.95, 4.75, 4.75)  # section 3, N / N m
T_SEED003 = 0.25  # s, seed 003's actuator time constant (when the vehicle gives none)
U_CMD_RANGE = 3.0  # |u_c| <= 3 u_M when the thrusters are not tanh curves (chosen: module docstring)
LAMBDA_DEFAULT = 0.5  # 1/s (module docstring)
K0_MIN, RHO_DEFAULT = 2.0, 0.5  # 1/s, N/s (module docstring)


def actuator_limits(vehicle) -> np.ndarray:
    """u_M per DOF (6): the tanh curves' u_max when each thruster acts on one DOF alone (B = I), else the
    thrusters' combined authority sum_j |B_ij| f_max,j; seed 003's tau_sat when neither is known."""
    ths = list(getattr(vehicle, "thrusters", []) or [])
    b = np.asarray(getattr(vehicle, "b_matrix", np.zeros((6, 0))), dtype=float)
    if ths and b.shape == (6, len(ths)):
        um = np.zeros(6)
        generalised = all(np.count_nonzero(np.abs(b[:, j]) > 1e-12) == 1 for j in range(len(ths)))
        for j, th in enumerate(ths):
            lim = min(abs(float(th.max_forward_n)), abs(float(th.max_reverse_n)))
            lim = float(getattr(th.curve, "u_max", lim)) if generalised else lim
            um += np.abs(b[:, j]) * lim
        if np.all(um > 0):
            return um
        return np.where(um > 0, um, TAU_SAT_SEED003)
    return np.array(TAU_SAT_SEED003)


def actuator_model(vehicle) -> tuple[float, float, str | None]:
    """(T s, command range, mismatch) of the vehicle's thrusters for (7) and (9): T = their largest
    time_constant_s (seed 003's 0.25 s when none is given), the range = the tanh curves' common gain when
    every thruster is a tanh curve acting on one DOF alone (then tau(u_c) maps exactly onto the plant), else
    U_CMD_RANGE with mismatch = one line saying why the thrusters do not fit seed 003's model."""
    ths = list(getattr(vehicle, "thrusters", []) or [])
    if not ths:
        return T_SEED003, U_CMD_RANGE, None
    t_act = max(float(getattr(th, "time_constant_s", 0.0) or 0.0) for th in ths) or T_SEED003
    b = np.asarray(getattr(vehicle, "b_matrix", np.zeros((6, 0))), dtype=float)
    gains = {
        float(getattr(th.curve, "gain", math.nan)) for th in ths if getattr(th.curve, "kind", "") == "tanh"
    }
    one_dof = b.shape == (6, len(ths)) and all(
        np.count_nonzero(np.abs(b[:, j]) > 1e-12) == 1 for j in range(len(ths))
    )
    if one_dof and len(gains) == 1 and all(getattr(th.curve, "kind", "") == "tanh" for th in ths):
        return t_act, gains.pop(), None
    name = getattr(vehicle, "name", "the vehicle")
    kinds = sorted({str(getattr(th.curve, "kind", "?")) for th in ths})
    return (
        t_act,
        U_CMD_RANGE,
        (
            f"backstepping: {name}'s thrusters ({', '.join(kinds)}{'' if one_dof else ', allocated'}) are"
            f" not seed 003's one-DOF tanh actuators (9); u_M tanh(u / u_M) with T = {t_act:g} s only"
            " approximates them"
        ),
    )


def dob_step(
    q: np.ndarray,
    eta: np.ndarray,
    nu: np.ndarray,
    tau_u: np.ndarray,
    k0: np.ndarray,
    model: RigidBodyModel,
    h: float,
    d_of_nu: np.ndarray | None = None,
    g_of_eta: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Disturbance observer (33)-(34), one forward-Euler step of h seconds: (d_hat, q_next) (N, N m).
    d_hat = q + K0 M v; q_dot = -K0 q - K0 [-C(v) v - D(v) v - g(eta) + tau(u) + K0 M v] (K0 diagonal, 6).
    d_of_nu, g_of_eta: model.d_matrix(nu) and model.g(eta) when the caller has made them this sample."""
    mv = model.m @ nu
    d_hat = q + k0 * mv
    dm = model.d_matrix(nu) if d_of_nu is None else d_of_nu
    g = model.g(eta) if g_of_eta is None else g_of_eta
    q_dot = -k0 * q - k0 * (-model.c_times(nu) - dm @ nu - g + tau_u + k0 * mv)
    return d_hat, q + h * q_dot


class BacksteppingController(Controller):
    """Seed 003 backstepping + disturbance observer (module docstring). Params BS_*, telemetry bs_*."""

    name = "backstepping"

    def __init__(self, vehicle, h: float = 0.01) -> None:
        super().__init__()
        self.model = RigidBodyModel.from_vehicle(vehicle)
        self.u_max = actuator_limits(vehicle)
        t_act, self.u_cmd_range, mismatch = actuator_model(vehicle)
        self._warnings: list[str] = [mismatch] if mismatch else []
        md = np.diag(self.model.m)
        lam, k0 = LAMBDA_DEFAULT, max(K0_MIN, 0.5 / t_act)
        self.lam_d_min = float(np.linalg.eigvalsh(0.5 * (self.model.d_lin + self.model.d_lin.T)).min())
        self.lam_m_max = float(np.linalg.eigvalsh(0.5 * (self.model.m + self.model.m.T)).max())
        specs = [
            ParamSpec("BS_H", float(h), 1e-4, 1.0, "s", "sample time"),
            ParamSpec("BS_T", t_act, 1e-3, 10.0, "s", "actuator time constant T (eq. 7; the thrusters')"),
            ParamSpec(
                "BS_TF", t_act / 5.0, 0.0, 10.0, "s", "low-pass of the alpha2 / d_hat derivatives (T/5)"
            ),
            ParamSpec(
                "BS_RHO", RHO_DEFAULT, 0.0, 1e6, "N/s", "bound rho of |d_dot| in C_d = rho^2/2 (eq. 49)"
            ),
            ParamSpec("BS_B0", 0.5 * float(np.sum(self.u_max**2)), 1e-9, 1e12, "", "level B0 of V3 (eq. 49)"),
        ]
        for i, d in enumerate(DOFS):
            lin = i < 3
            u_p, u_f = ("m", "N") if lin else ("rad", "N m")
            specs += [
                ParamSpec(f"BS_LAM_{d}", lam, 0.0, 100.0, "1/s", f"Lambda, {d} (eq. 15)"),
                ParamSpec(f"BS_KP_{d}", float(md[i] * lam**2), 0.0, 1e6, f"{u_f}/{u_p}", f"Kp, {d} (eq. 23)"),
                ParamSpec(
                    f"BS_KD_{d}",
                    float(max(1.0, 2 * lam * md[i])),
                    0.0,
                    1e6,
                    f"{u_f} s/{u_p}",
                    f"Kd, {d} (23)",
                ),
                ParamSpec(f"BS_KZ_{d}", 1.0 / t_act, 0.0, 1e4, "1/s", f"Kz, {d} (eq. 31; 1/T)"),
                ParamSpec(f"BS_K0_{d}", k0, 0.0, 1e4, "1/s", f"observer gain K0, {d} (eq. 33)"),
            ]
        self._add_params(specs)
        self._gains()
        self._validate("BS_H", self._values["BS_H"])
        self.reset()

    # -- parameters ------------------------------------------------------------------------------------------
    def _vec(self, key: str, v: dict[str, float] | None = None) -> np.ndarray:
        v = self._values if v is None else v
        return np.array([v[f"BS_{key}_{d}"] for d in DOFS])

    def _gains(self) -> None:
        v = self._values
        self.h = v["BS_H"]
        self.lam, self.kp, self.kd = self._vec("LAM"), self._vec("KP"), self._vec("KD")
        self.kz, self.k0 = self._vec("KZ"), self._vec("K0")

    def mu(self, v: dict[str, float] | None = None) -> float:
        """mu of seed 003 (46) for the gains in v (default: the current ones)."""
        lam, kp, kd = self._vec("LAM", v), self._vec("KP", v), self._vec("KD", v)
        kz, k0 = self._vec("KZ", v), self._vec("K0", v)
        kpmax = max(float(kp.max()), 1e-300)
        return min(
            float((kp * lam).min()) / kpmax,
            float(kz.min()),
            float(k0.min()) - 1.0,
            (self.lam_d_min + float(kd.min()) - 1.0) / self.lam_m_max,
        )

    def _validate(self, name: str, value: float) -> None:
        v = dict(self._values)
        v[name] = value
        k0min = float(self._vec("K0", v).min())
        if not k0min > 1.0:
            raise ValueError(
                f"{name} = {value:g} breaks seed 003 (47): need lambda_min(K0) > 1 (got {k0min:g})"
            )
        kdmin = float(self._vec("KD", v).min())
        if not kdmin > 1.0 - self.lam_d_min:
            raise ValueError(
                f"{name} = {value:g} breaks seed 003 (48): need lambda_min(Kd) > 1 - lambda_D,min = "
                f"{1.0 - self.lam_d_min:g} (got {kdmin:g})"
            )
        cd = 0.5 * v["BS_RHO"] ** 2
        mu = self.mu(v)
        if not mu > cd / (2.0 * v["BS_B0"]):
            raise ValueError(
                f"{name} = {value:g} breaks seed 003 (49): need mu > C_d/(2 B0) = {cd / (2 * v['BS_B0']):g} "
                f"(mu = {mu:g})"
            )

    def _on_param_changed(self, name: str, value: float) -> None:
        self._gains()

    def warnings(self) -> list[str]:
        """New warnings since the last call (drained): the vehicle's thrusters do not fit (7)/(9)."""
        out, self._warnings = self._warnings, []
        return out

    # -- state -----------------------------------------------------------------------------------------------
    def reset(self) -> None:
        self.u = np.zeros(6)  # modelled actuator state (7)
        self.q = np.zeros(6)  # observer state (33)
        self.d_hat = np.zeros(6)
        self.z = np.zeros(6)
        self.tau = np.zeros(6)
        self.u_c = np.zeros(6)
        self.t_last: float | None = None
        self._jinv_prev: np.ndarray | None = None
        self._alpha2_prev: np.ndarray | None = None
        self._dhat_prev: np.ndarray | None = None
        self.alpha2_dot = np.zeros(6)
        self.d_hat_dot = np.zeros(6)
        self.e = np.zeros(6)
        self.n_clip = 0

    def tau_of_u(self, u: np.ndarray) -> np.ndarray:
        """Seed 003 (9): u_M tanh(u / u_M) (N, N m)."""
        return self.u_max * np.tanh(u / self.u_max)

    # -- the law ---------------------------------------------------------------------------------------------
    def update(self, t: float, eta: np.ndarray, nu: np.ndarray, ref: Reference) -> np.ndarray:
        eta, nu = check_inputs(self.name, t, eta, nu, ref)
        sample = self._sample(t)
        if sample is None:
            return self.tau.copy()
        first, dt = sample
        h, v = self.h, self._values
        mdl = self.model
        jm, jinv = jacobian(eta), jacobian_inv(eta)
        et = eta - ref.eta_r
        et[3:] = wrap_angle(et[3:])
        eta_dot = jm @ nu
        eta_r_dot = ref.eta_r_dot - self.lam * et  # (15)
        s = eta_dot - eta_r_dot  # (14)
        v_r = jinv @ eta_r_dot  # (5)
        et_dot = eta_dot - ref.eta_r_dot
        jinv_dot = np.zeros((6, 6)) if first else (jinv - self._jinv_prev) / dt
        v_r_dot = jinv @ (ref.eta_r_ddot - self.lam * et_dot) + jinv_dot @ eta_r_dot
        cm = coriolis_matrix(mdl.m, nu)
        dm = mdl.d_matrix(nu)
        g = mdl.g(eta)
        alpha2 = (
            mdl.m @ v_r_dot + cm @ v_r + dm @ v_r + g - jm.T @ (self.kd * s) - jm.T @ (self.kp * et)
        )  # (23)
        # disturbance observer (33)-(34)
        tau_u = self.tau_of_u(self.u)
        d_hat, q_next = dob_step(self.q, eta, nu, tau_u, self.k0, mdl, h, dm, g)  # D(nu), g(eta) above
        # filtered derivatives of alpha2 and d_hat
        tf = v["BS_TF"]
        kf = dt / (tf + dt)
        if not first:
            self.alpha2_dot += kf * ((alpha2 - self._alpha2_prev) / dt - self.alpha2_dot)
            self.d_hat_dot += kf * ((d_hat - self._dhat_prev) / dt - self.d_hat_dot)
        z = tau_u - alpha2 + d_hat  # (22)
        sech2 = 1.0 - np.tanh(self.u / self.u_max) ** 2
        sech2 = np.maximum(sech2, 1e-6)
        t_act = v["BS_T"]
        u_c = self.u + t_act / sech2 * (self.alpha2_dot - self.d_hat_dot - jinv @ s - self.kz * z)  # (32)
        lim = self.u_cmd_range * self.u_max
        clipped = np.abs(u_c) > lim
        u_c = np.clip(u_c, -lim, lim)
        tau_out = self.tau_of_u(u_c)
        if not (all_finite(tau_out) and all_finite(q_next)):  # compiled np.all(np.isfinite(.)) (1-D)
            raise ValueError("backstepping: non-finite control; state kept")
        # commit state: observer and actuator model advance over the coming sample
        self.q = q_next
        self.u = u_c + (self.u - u_c) * math.exp(-h / t_act)
        self.n_clip += int(clipped.any())
        self.d_hat, self.z, self.u_c, self.e, self.tau = d_hat, z, u_c, et, tau_out
        self._jinv_prev, self._alpha2_prev, self._dhat_prev = jinv, alpha2, d_hat
        self.t_last = float(t)
        return tau_out.copy()

    def telemetry(self) -> dict[str, float]:
        return {
            "bs_dx": float(self.d_hat[0]),
            "bs_dy": float(self.d_hat[1]),
            "bs_dz": float(self.d_hat[2]),
            "bs_dn": float(self.d_hat[5]),
            "bs_dnorm": vector_norm(self.d_hat),
            "bs_znorm": vector_norm(self.z),
            "bs_epos": vector_norm(self.e[:3]),
            "bs_clip": float(self.n_clip),
        }
