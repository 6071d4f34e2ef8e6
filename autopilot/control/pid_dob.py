"""PID with the disturbance observer of seed 003 (von Ellenrieder 2018, eqs. (33)-(34)): Table 4's case 4.

The paper compares its backstepping law with "a manually tuned nonlinear PID controller with a disturbance
observer" and gives neither the PID's form nor its gains. Ours is the baseline PID of autopilot.control.pid
(body frame, model feed-forward M a_r + D(nu_r) nu_r + g(eta), anti-windup) with the observer's estimate
subtracted and, to make it the paper's "nonlinear" PID, the Coriolis and centripetal feed-forward C(v) v_r
(v_r = J^-1 eta_d_dot; on a slender AUV the Munk moment of C_A(v) v alone exceeds the yaw actuator's 4.75 N m
at 0.2 m/s of sway, and the baseline PID, which has no C term, loses the heading; PDOB_FF_C = 0 drops it):

    tau = sat(tau_PID + C(v) v_r - d_hat)                              (N, N m; body FRD)
    d_hat = q + K0 M v                                                 (33)
    q_dot = -K0 q - K0 [-C(v) v - D(v) v - g(eta) + tau_a + K0 M v]    (34), forward Euler at h

where, as in the paper's model (1), M v_dot + C(v) v + D(v) v + g(eta) = tau_a + d: d_hat estimates the
disturbance d (and any model error) and the law cancels it. tau_a is the generalised force the actuators
apply. It is not measured: we model it as the last command scaled by the allocator (notify_saturation) and
clipped to the actuator limits u_M (autopilot.control.backstepping.actuator_limits), lagged by the
thrusters' first-order time constant (PDOB_TACT, default the vehicle file's mean time_constant_s; exact
zero-order-hold step). M, C, D, g come from the vehicle description (RigidBodyModel), as for backstepping.

sat clips each DOF to its actuator limit u_M, as the paper's actuators (9) saturate one by one (our
allocator would otherwise scale the whole wrench down when one DOF asks too much, heave included).

Gains: the PID's (PID_*, autopilot.control.pid) and PDOB_K0 = 2 /s (the observer gain of our backstepping,
lambda_min(K0) > 1 as (47) asks of it; refused otherwise). Sample time h = PDOB_H (default 0.01 s, seed 003's
loop rate).
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.control.backstepping import actuator_limits, dob_step
from autopilot.control.base import vector_norm
from autopilot.control.pid import PIDController
from autopilot.control.regressors import RigidBodyModel
from autopilot.types import ParamSpec, Reference
from common.frames import jacobian_inv


class PIDDOBController(PIDController):
    """Baseline PID minus the (33)-(34) disturbance estimate (module docstring). Params PID_*, PDOB_*."""

    name = "pid_dob"

    def __init__(self, vehicle, h: float = 0.01) -> None:
        self.model = RigidBodyModel.from_vehicle(vehicle)
        self.u_max = actuator_limits(vehicle)
        tcs = [float(t.time_constant_s) for t in getattr(vehicle, "thrusters", []) or []]
        t_act = float(np.mean(tcs)) if tcs else 0.0
        super().__init__(vehicle, h=h)
        self._add_params(
            [
                ParamSpec("PDOB_K0", 2.0, 0.0, 1e3, "1/s", "observer gain K0 (33)-(34); (47): > 1"),
                ParamSpec("PDOB_TACT", t_act, 0.0, 10.0, "s", "actuator lag used for the applied force"),
                ParamSpec("PDOB_H", float(h), 1e-4, 1.0, "s", "sample time"),
                ParamSpec("PDOB_FF_C", 1.0, 0.0, 1.0, "", "weight of the C(nu) nu_r feed-forward"),
            ]
        )
        self.reset()

    def _validate(self, name: str, value: float) -> None:
        if name == "PDOB_K0" and not value > 1.0:
            raise ValueError(f"PDOB_K0 = {value} breaks seed 003 (47): need lambda_min(K0) > 1")

    def _on_param_changed(self, name: str, value: float) -> None:
        if name == "PDOB_H":
            self.h = float(value)
        elif name.startswith("PID_"):
            super()._on_param_changed(name, value)

    def reset(self) -> None:
        super().reset()
        self.q = np.zeros(6)
        self.d_hat = np.zeros(6)
        self.tau_a = np.zeros(6)  # modelled applied force
        self.tau_out = np.zeros(6)
        self.scale = 1.0

    def notify_saturation(self, scale: float) -> None:
        super().notify_saturation(scale)
        self.scale = float(scale) if math.isfinite(scale) else 1.0

    def update(self, t: float, eta: np.ndarray, nu: np.ndarray, ref: Reference) -> np.ndarray:
        if self._in_hold(t):
            self._checked_state(t, eta, nu, ref)
            return self.tau_out.copy()
        dt = self._elapsed(t, floor=0.0)
        tau_pid = super().update(t, eta, nu, ref)  # validates, sets t_last
        eta_v, nu_v = np.asarray(eta, float).reshape(-1), np.asarray(nu, float).reshape(-1)
        if dt > 0:
            applied = np.clip(self.tau_out * self.scale, -self.u_max, self.u_max)
            tc = self._values["PDOB_TACT"]
            alpha = 1.0 - math.exp(-dt / tc) if tc > 0 else 1.0
            self.tau_a = self.tau_a + alpha * (applied - self.tau_a)
            self.d_hat, q_next = dob_step(
                self.q, eta_v, nu_v, self.tau_a, np.full(6, self._values["PDOB_K0"]), self.model, dt
            )
            self.q = q_next
        # per-DOF saturation, as the paper's actuators (9) saturate one by one (our allocator would scale the
        # whole wrench down when one DOF asks too much, and the heave that keeps the depth goes with it)
        nu_r = jacobian_inv(eta_v) @ ref.eta_r_dot
        ff_c = self._values["PDOB_FF_C"] * self.model.c_times(nu_v, nu_r)
        self.tau_out = np.clip(tau_pid + ff_c - self.d_hat, -self.u_max, self.u_max)
        return self.tau_out.copy()

    def telemetry(self) -> dict[str, float]:
        out = super().telemetry()
        out.update(
            {
                "pd_dx": float(self.d_hat[0]),
                "pd_dy": float(self.d_hat[1]),
                "pd_dz": float(self.d_hat[2]),
                "pd_dn": float(self.d_hat[5]),
                "pd_dnorm": vector_norm(self.d_hat),
            }
        )
        return out
