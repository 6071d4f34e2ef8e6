"""Discrete-time adaptive speed-gradient controller of seed 000 (Jordan and Bustamante), 6 DOF.

Frames and units (DESIGN.md): eta (NED m, ZYX rad), nu (body FRD m/s, rad/s), tau (body FRD N, N m). The law
runs at its own sample time h (param DT_H) and holds tau in between. Index n is the sample t_n; the measures
are the noisy eta, nu the loop hands in (the paper's eta + delta eta).

Per sample (seed 000 section 4, algorithm of section 6; readings of /work/shared/seeds/READINGS.md):

- Path errors (22)-(23): e_n = eta_n - eta_r,n (angles wrapped); w_n = nu_n - J_n^-1 eta_r_dot,n + J_n^-1 Kp
  e_n.
- Next sample: the paper's (30)/(34) need e_n+1 and J_n+1. We predict with (19): eta_n+1 = eta_n + h J_n
  nu_n, and the reference by its Taylor step eta_r,n+1 = eta_r + h eta_r_dot + h^2/2 eta_r_ddot (eta_r_dot,n+1
  likewise). s_n = J_n^-1 eta_r_dot,n - J_n+1^-1 eta_r_dot,n+1 - J_n^-1 Kp e_n + J_n+1^-1 Kp e_n+1   (34)
- tau = tau1 + tau2 (29); tau1 = -Kv w_n - (1/h) M_lo s_n - r_n   (30, signs that make (32), (35) follow)
- r_n = sum_i U_i phi_i (31), phi_i of autopilot.control.regressors.dtac_regressors (15 matrices U_i, 6x6).
- p_hat_n = M_lo (nu_n - nu_n-1)/h - tau_n-1 (45), tau_n-1 the last applied thrust (scaled by the allocator's
  saturation factor when it reports one).
- tau2 = M_lo x with a x'x + b'x + c = 0 (41): a = h^2 (42);
  b = 2h [(I - h K*_v) w + h M_lo^-1 (p_hat - r)] (43 corrected: DT_BREAD = 0, default) or as printed
  b = 2h (I - h K*_v) w + 2h M_lo^-1 (p_hat - r) (DT_BREAD = 1); K*_v = M_lo^-1 Kv;
  c = (44) with the Delta J (noise) terms set to zero;
  x = -b/(2a) + sigma 1, sigma = +-(1/(2a)) sqrt((b'b - 4ac)/6) (46), the sign giving the smaller |tau2|
  (section 5.4); when b'b < 4ac, the real part tau2 = -M_lo b/(2a) (72).
- Adaptive law (57), (62): U_i,n+1 = U_i,n - Gamma_i dQ/dU_i, dQ/dU_i = -2h a_n phi_i',
  a_n = M_lo^-T [h M_lo^-1 tau2 + h M_lo^-1 (p_hat - r) + (I - h K*_v) w]. Gamma_i = DT_GAMMA I.
  DT_GRAD = 1 drops the tau2 term from a_n (a "tau1 gradient", not in the paper): see docs/controllers.md.
- Boundedness (section 5.3): optional leakage U <- (1 - DT_LEAK) U and a projection of each U_i onto the ball
  ||U_i||_F <= DT_UMAX. A U_i reaching the bound is counted (telemetry dt_proj) and announced once per
  excursion in warnings() (a drained list of strings the loop turns into STATUSTEXT).
- Design conditions (67)-(69), refused in set_param: (2/h) I > Kp >= 0 and (2/h) M_lo > Kv >= 0 (diagonal).

A consequence (READINGS.md, reproduced in tests/autopilot/control/test_dtac.py): with the corrected b and the
case-study gains (h Kp = I, h K*_v = I) b'b - 4ac = -4 h^2 |e_n+1|^2 <= 0, so (72) is taken on every step, tau
becomes -(1/h) M_lo (w + s) - p_hat and a_n = 0: the U_i never move. The gains on other vehicles keep away
from that point (RECIPE_HK).
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.control.base import Controller, vector_norm
from autopilot.control.regressors import N_DTAC_TERMS, check_inputs, dtac_regressors
from autopilot.types import ParamSpec, Reference
from common.checks import all_finite
from common.frames import jacobian, jacobian_inv, wrap_angle

DOFS = ("X", "Y", "Z", "K", "M", "N")
# Seed 000 section 7 case study: h (section 7.2), Kp and Kv (90), the lower bound M_lo (85)
CASE_H = 0.2
CASE_KP = (5.0,) * 6
CASE_KV = (300.0, 300.0, 300.0, 25.0, 50.0, 50.0)
CASE_MLO = (60.0, 60.0, 60.0, 5.0, 10.0, 10.0)
# Other vehicles. M_lo = diag(M_RB), the rigid-body mass and inertia of the vehicle file without added mass:
# seed 000 section 6 step 1 ("for instance M = Mb") and section 8 (the body's own inertia is a lower bound,
# as M_A >= 0). Gains: h Kp = h K*_v = RECIPE_HK I (K*_v = M_lo^-1 Kv), derived below (RECIPE_HK).
#
# Why not the case study's h Kp = h K*_v = I. Completing the square in (41) with a = h^2 and the corrected b
# of (43), b = 2h beta, beta = (I - h K*_v) w + h M_lo^-1 (p_hat - r), and c of (44) (Delta J = 0) gives
#     (b'b - 4ac) / (4 h^2) = |(I - h K*_v) w_n|^2 + |(I - h Kp) e_n|^2 - |e_n+1|^2        (e_n+1 predicted)
# (c = |e_n+1|^2 - |(I - h Kp) e|^2 + |beta|^2 - |(I - h K*_v) w|^2, since h (J w + eta_r_dot) +
# (eta_r - eta_r,n+1) + (I - h Kp) e = e + h J nu + eta_r - eta_r,n+1 = e_n+1). At h Kp = h K*_v = I the
# first two terms vanish, so the roots are complex on every sample with e_n+1 != 0: the fallback (72) is
# taken, tau no longer depends on any U_i and the gradient (57) is zero (READINGS.md; the U_i never move).
# With e_n+1 ~ (I - h Kp) e + h J w (the prediction (19) with nu = J^-1 (eta_r_dot - Kp e) + w) the real
# branch needs, for h Kp = h K*_v = k I,
#     (1 - k)^2 |w|^2 >= h^2 |J w|^2 + 2 h (1 - k) e' J w,
# i.e. (1 - k)^2 > h^2 on average (the cross term changes sign with the noise): k < 1 - h. Within (67)-(69)
# (0 <= k < 2) we take k = 1/2, the middle of the contracting range 0 < k <= 1: each sample still removes
# half of the position and velocity error (the case study removes all of it, which is what leaves no room
# for the quadratic), and the real branch holds for every h < 1/2 s with a margin 1/4 - h^2 (at h = 0.2 s:
# 0.21 against a cross term of order h |e| |w|). It is the case study's own point at h = 0.1 s
# (h Kp = 0.1 x 5, h K*_v = 0.1 x 300/60): seed000-adaptive flies that. Measured on bluerov2-square (h =
# 0.2 s): fallback on 0.1 % of the samples, U_i moving; with k = 1 on 100 % and U_i = 0 (docs/results.md).
RECIPE_HK = 0.5
# Projection radius of each U_i (section 5.3 asks for a bound, gives none): chosen 2000, about 4x the
# largest ideal |U*_i|_F on seed-uuv (U*_10 = -D_q,z, 450 N s^2/m^2; -D_l 143; the C_i entries <= 190 kg),
# so the ball holds the ideal values with margin and only stops a noise drift. Units of U_i vary with i
# (N s/m, N s^2/m^2, N); on bluerov2-heavy (largest ideal: D_q,y = 217) it is looser still.
DT_UMAX = 2000.0


def recipe_tact(vehicle) -> float:
    """DT_TACT of the recipe: the median first-order lag of the vehicle file's thrusters (0 without any).

    The paper's (45) takes the thrust of the last interval as tau_n-1, which holds for its ideal actuators
    (seed-uuv keeps DT_TACT = 0). Behind a lagging thruster the applied thrust is the lag's mean instead;
    modelling it removes the thrust error the law otherwise reads as a disturbance and answers at the
    sample rate. Measured on bluerov2-square at 0.2 m/s nose first (docs/ardusub-results.md): thrust
    1203 -> 1082 N s with 0.05 s, the share of the thrust above 0.5 Hz 10.4 % -> 1.8 %."""
    lags = [float(t.time_constant_s) for t in getattr(vehicle, "thrusters", ())]
    return float(np.median(lags)) if lags else 0.0


def _wrap_eta(e: np.ndarray) -> np.ndarray:
    out = e.copy()
    out[3:] = wrap_angle(out[3:])
    return out


class DTACController(Controller):
    """Seed 000 adaptive speed-gradient controller (module docstring). Params DT_*, telemetry U8norm etc."""

    name = "dtac"

    def __init__(self, vehicle=None, h: float | None = None) -> None:
        super().__init__()
        is_case = vehicle is None or getattr(vehicle, "name", "") == "seed-uuv"
        h0 = CASE_H if h is None else float(h)
        if is_case:
            kp, kv, mlo, tact = CASE_KP, CASE_KV, CASE_MLO, 0.0
        else:  # M_lo = diag(M_RB), h Kp = h K*_v = RECIPE_HK I (module constants: sources and derivation)
            mlo = tuple(float(m) for m in np.diag(np.asarray(vehicle.m_rb)))
            kv = tuple(RECIPE_HK * m / h0 for m in mlo)
            kp = (RECIPE_HK / h0,) * 6
            tact = recipe_tact(vehicle)
        specs = [ParamSpec("DT_H", h0, 1e-3, 5.0, "s", "sample time h (seed 000 section 7: 0.2 s)")]
        for i, d in enumerate(DOFS):
            unit_m = "kg" if i < 3 else "kg m^2"
            specs += [
                ParamSpec(f"DT_KP_{d}", kp[i], 0.0, 1e4, "1/s", f"Kp diagonal, {d} (eq. 23)"),
                ParamSpec(f"DT_KV_{d}", kv[i], 0.0, 1e7, "kg/s", f"Kv diagonal, {d} (eq. 30)"),
                ParamSpec(f"DT_MLO_{d}", mlo[i], 1e-6, 1e7, unit_m, f"lower bound of M, {d} (eq. 57)"),
            ]
        specs += [
            ParamSpec("DT_GAMMA", 1.0, 0.0, 1e6, "", "adaptation gain Gamma_i = DT_GAMMA I (62); 1 = (91)"),
            ParamSpec("DT_BREAD", 0.0, 0.0, 1.0, "", "b of (43): 0 corrected (h^2), 1 as printed (2h)"),
            ParamSpec("DT_GRAD", 0.0, 0.0, 1.0, "", "gradient: 0 eq. (57), 1 without the tau2 term"),
            ParamSpec("DT_UMAX", DT_UMAX, 0.0, 1e9, "", "projection radius of each U_i (Frobenius)"),
            ParamSpec("DT_LEAK", 0.0, 0.0, 1.0, "", "leakage per sample: U <- (1 - DT_LEAK) U"),
            ParamSpec("DT_TACT", tact, 0.0, 10.0, "s", "thruster lag in p_hat (45); 0 = paper"),
        ]
        self._add_params(specs)
        self._gains()
        self.reset()

    # -- parameters ---------------------------------------------------------------------------------------
    def _gains(self) -> None:
        v = self._values
        self.h = v["DT_H"]
        self.kp = np.array([v[f"DT_KP_{d}"] for d in DOFS])
        self.kv = np.array([v[f"DT_KV_{d}"] for d in DOFS])
        self.m_lo = np.array([v[f"DT_MLO_{d}"] for d in DOFS])

    def _validate(self, name: str, value: float) -> None:
        v = dict(self._values)
        v[name] = value
        h = v["DT_H"]
        for d in DOFS:
            kp, kv, mlo = v[f"DT_KP_{d}"], v[f"DT_KV_{d}"], v[f"DT_MLO_{d}"]
            if not (2.0 / h > kp >= 0.0):
                raise ValueError(
                    f"{name} = {value:g} breaks seed 000 (67): need 2/h I > Kp >= 0 "
                    f"(DOF {d}: 2/h = {2.0 / h:g}, Kp = {kp:g})"
                )
            if not (2.0 / h * mlo > kv >= 0.0):
                raise ValueError(
                    f"{name} = {value:g} breaks seed 000 (69): need 2/h M_lo > Kv >= 0 "
                    f"(DOF {d}: 2/h M_lo = {2.0 / h * mlo:g}, Kv = {kv:g})"
                )
        if name in ("DT_BREAD", "DT_GRAD") and value not in (0.0, 1.0):
            raise ValueError(f"{name} must be 0 or 1, got {value:g}")

    def _on_param_changed(self, name: str, value: float) -> None:
        self._gains()
        if name == "DT_UMAX":
            self._project()

    # -- state ----------------------------------------------------------------------------------------------
    def reset(self) -> None:
        self.u = np.zeros((N_DTAC_TERMS, 6, 6))  # U_i = 0 at start (no knowledge of the vehicle)
        self.tau = np.zeros(6)
        self.tau_act = np.zeros(6)  # modelled thrust at the last sample (DT_TACT > 0)
        self.tau1 = np.zeros(6)
        self.tau2 = np.zeros(6)
        self.t_last: float | None = None
        self.nu_prev: np.ndarray | None = None
        self.scale = 1.0
        self.e = np.zeros(6)
        self.disc = 0.0
        self.fallback = False
        self.n_steps = 0
        self.n_fallback = 0
        self.n_proj = 0
        self._at_bound = np.zeros(N_DTAC_TERMS, dtype=bool)
        self._warnings: list[str] = []

    def notify_saturation(self, scale: float) -> None:
        """Allocator's scale (<= 1): the applied thrust was scale * tau (used in p_hat, eq. 45)."""
        s = float(scale)
        self.scale = min(max(s, 0.0), 1.0) if math.isfinite(s) else 1.0

    def warnings(self) -> list[str]:
        """New warnings since the last call (drained): a U_i reached its projection bound."""
        out, self._warnings = self._warnings, []
        return out

    # -- the law --------------------------------------------------------------------------------------------
    def update(self, t: float, eta: np.ndarray, nu: np.ndarray, ref: Reference) -> np.ndarray:
        eta, nu = check_inputs(self.name, t, eta, nu, ref)
        h = self.h
        if self._in_hold(t):
            return self.tau.copy()  # zero-order hold between samples
        v = self._values
        kp, kv, mlo = self.kp, self.kv, self.m_lo
        minv = 1.0 / mlo
        kvs = kv * minv  # K*_v = M_lo^-1 Kv
        jinv = jacobian_inv(eta)
        e = _wrap_eta(eta - ref.eta_r)  # (22)
        w = nu - jinv @ ref.eta_r_dot + jinv @ (kp * e)  # (23)
        # one-step prediction (19) of the vehicle and Taylor step of the reference
        jm = jacobian(eta)  # J(eta) of this sample (the prediction and J w below)
        eta1 = eta + h * (jm @ nu)
        eta_r1 = ref.eta_r + h * ref.eta_r_dot + 0.5 * h * h * ref.eta_r_ddot
        eta_r_dot1 = ref.eta_r_dot + h * ref.eta_r_ddot
        e1 = _wrap_eta(eta1 - eta_r1)
        jinv1 = jacobian_inv(eta1)
        s = jinv @ ref.eta_r_dot - jinv1 @ eta_r_dot1 - jinv @ (kp * e) + jinv1 @ (kp * e1)  # (34)
        phi = dtac_regressors(eta, nu)
        r = np.einsum("ikj,ij->k", self.u, phi)  # (31)
        if self.nu_prev is None or self.t_last is None:
            p_hat = np.zeros(6)
        else:
            dt = self._elapsed(t, floor=h)
            p_hat = mlo * (nu - self.nu_prev) / dt - self._applied_mean(dt)  # (45)
        tau1 = -kv * w - mlo * s / h - r  # (30)
        q = minv * (p_hat - r)
        a = h * h  # (42)
        if v["DT_BREAD"] == 0.0:
            b = 2 * h * ((1 - h * kvs) * w + h * q)  # (43) corrected
        else:
            b = 2 * h * (1 - h * kvs) * w + 2 * h * q  # (43) as printed
        vj = jm @ w + ref.eta_r_dot  # J w + eta_r_dot
        dr = ref.eta_r - eta_r1
        dr[3:] = wrap_angle(dr[3:])
        ekp = (1 - h * kp) * e
        c = (  # (44), Delta J terms = 0
            h * h * (vj @ vj)
            + 2 * h * (vj @ dr)
            + dr @ dr
            + 2 * ekp @ (h * vj + dr)
            + h * h * (q @ q)
            + 2 * h * (q @ ((1 - h * kvs) * w))
        )
        disc = float(b @ b - 4 * a * c)
        if disc >= 0.0:  # (46): the root with the smaller |tau2|
            sig = math.sqrt(disc / 6.0) / (2 * a)
            cands = [mlo * (-b / (2 * a) + sg * sig) for sg in (1.0, -1.0)]
            tau2 = min(cands, key=lambda x: float(x @ x))
            self.fallback = False
        else:  # (72): real part of the complex roots
            tau2 = -mlo * b / (2 * a)
            self.fallback = True
            self.n_fallback += 1
        tau = tau1 + tau2
        if not all_finite(tau):  # compiled np.all(np.isfinite(tau))
            raise ValueError("dtac: non-finite control (gains or measures out of range); state kept")
        # adaptive law (57), (62)
        an = h * q + (1 - h * kvs) * w
        if v["DT_GRAD"] == 0.0:
            an = an + h * minv * tau2
        an = minv * an
        gam = v["DT_GAMMA"]
        leak = v["DT_LEAK"]
        if leak > 0.0:
            self.u *= 1.0 - leak
        if gam > 0.0:
            self.u += (2 * h * gam) * an[None, :, None] * phi[:, None, :]
        self._project()
        self.tau, self.tau1, self.tau2, self.e, self.disc = tau, tau1, tau2, e, disc
        self.nu_prev, self.t_last = nu.copy(), float(t)
        self.scale = 1.0
        self.n_steps += 1
        return tau.copy()

    def _applied_mean(self, dt: float) -> np.ndarray:
        """Mean thrust applied over the last interval (N, N m): scale * tau_n-1 (paper), or with DT_TACT = T
        > 0 a first-order lag from the thrust at the interval's start, mean = c + (a0 - c) (T/dt)(1 -
        e^(-dt/T))."""
        cmd = self.scale * self.tau
        tact = self._values["DT_TACT"]
        if tact <= 0.0:
            self.tau_act = cmd.copy()
            return cmd
        k = math.exp(-dt / tact)
        mean = cmd + (self.tau_act - cmd) * (tact / dt) * (1.0 - k)
        self.tau_act = cmd + (self.tau_act - cmd) * k
        return mean

    def _project(self) -> None:
        """Section 5.3: hold each U_i inside ||U_i||_F <= DT_UMAX; flag the first step at the bound."""
        umax = self._values["DT_UMAX"]
        norms = np.sqrt(np.einsum("ijk,ijk->i", self.u, self.u))
        over = norms > umax
        if over.any():
            self.u[over] *= (umax / norms[over])[:, None, None]
            self.n_proj += int(over.sum())
            for i in np.flatnonzero(over & ~self._at_bound):
                self._warnings.append(f"dtac: U_{i + 1} held at projection bound DT_UMAX={umax:g}")
        self._at_bound = over

    def u_norms(self) -> np.ndarray:
        """||U_i||_F, i = 1..15 (15,)."""
        return np.sqrt(np.einsum("ijk,ijk->i", self.u, self.u))

    def telemetry(self) -> dict[str, float]:
        n = self.u_norms()
        return {
            **{f"U{i + 1}norm": float(n[i]) for i in range(len(n))},  # Frobenius norm of each U_i
            "Unorm": float(np.sqrt((n**2).sum())),
            "dt_fback": 1.0 if self.fallback else 0.0,
            "dt_fbrate": self.n_fallback / max(self.n_steps, 1),
            "dt_disc": float(self.disc),
            "dt_tau2": vector_norm(self.tau2),
            "dt_proj": float(self.n_proj),
            "dt_epos": vector_norm(self.e[:3]),
        }
