"""6-DOF PID baseline in the body frame, with model feed-forward.

Law (body FRD, per DOF i in X Y Z K M N):

    e    = J(eta)^-1 [p - p_r ; wrap(Theta - Theta_r)]   position error rotated to body, attitude error
                                                         mapped by T_Theta^-1 (small-angle body error)
    nu_r = J(eta)^-1 eta_r_dot,   e_v = nu - nu_r                 velocity error, body
    a_r  = [R^T p_r_ddot - omega x (R^T p_r_dot) ; T^-1 Theta_r_ddot]   reference acceleration in body
    tau  = M a_r + D(nu_r) nu_r + g(eta) - Kp e - Kd e_v - Ki int(e) dt

M (rigid body + added mass), D (linear + quadratic, Fossen's positive sign) and g(eta)
(Fossen eq. 4.6) come from the vehicle file; each feed-forward term has a 0..1 weight parameter. The
T_Theta_dot term of a_r is left out (it is second order in the angular rates).

Integral: the position error is integrated in NED and the integral rotated into the body
(tau_I = -Ki [R^T int(p - p_r) dt ; int(e_att) dt]), so a constant current or a payload weight, constant in
the earth frame, is not re-learnt after every turn. What remains in a current: the drag change at leg starts.
Anti-windup: the integral contribution |Ki int e| is clamped to PID_IMAX_<dof> (N or N m), and integration
stops on an axis while the allocator reports saturation (notify_saturation(scale < 1)) if it would grow
|int e| (conditional integration).

Default gains: per DOF, Kp = M_ii wn^2, Kd = 2 zeta wn M_ii (a critically damped pole pair at wn on the
feed-forward-linearised axis), Ki = wn Kp / 2, wn = 1 rad/s in X/Y/Z, 4 rad/s in roll/pitch (small inertia,
stiff against the coupling of the vertical thrusters), 1.5 rad/s in yaw, zeta = 1. Integration only inside an
error zone (PID_IZONE_T 1 m, PID_IZONE_R 0.2 rad), which stops the wind-up of a large set-point step (10-40 %
overshoot on a 2 m step without it). Tuned in closed loop with vehicle_sim.physics.dynamics.Plant for
bluerov2-heavy
on a 4 m square mission at 0.25 m/s (tests/autopilot/control/test_pid.py): max tracking error 5 mm in still
water, 0.15 m
(RMS 5 cm) in a 0.11 m/s current (measured; wn = 0.8 gave 0.3 m, wn = 1.2 gave 0.12 m but larger thrust peaks
on steps).
Sample time h = 0.02 s: between samples update() holds the last tau.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.control.base import Controller
from autopilot.control.pid_kernel import (
    N_PAR,
    P_BUOY,
    P_FF_ACC,
    P_FF_DAMP,
    P_FF_G,
    P_IMAX,
    P_IZONE_R,
    P_IZONE_T,
    P_KD,
    P_KI,
    P_KP,
    P_RB,
    P_RG,
    P_WEIGHT,
    pid_step,
    warm_up,
)
from autopilot.types import ParamSpec, Reference

DOFS = ("X", "Y", "Z", "K", "M", "N")
WN = (1.0, 1.0, 1.0, 4.0, 4.0, 1.5)  # rad/s per DOF: stiff roll/pitch (small inertia), gentle yaw
ZETA = 1.0
KI_FACTOR = 0.5  # Ki = KI_FACTOR * wn * Kp: integral time constant Kp/Ki = 2 / wn (2 s in translation)
# m, rad: an error whose P term must stay within the actuators' authority (caps wn on weak DOFs)
E_NOMINAL = (0.5, 0.5, 0.5, 0.2, 0.2, 0.2)
IMAX = (10.0, 10.0, 10.0, 2.0, 2.0, 2.0)  # N, N m


def _as_matrix(a, n: int = 6) -> np.ndarray:
    m = np.asarray(a, dtype=float)
    if m.ndim == 1:
        m = np.diag(m)
    if m.shape != (n, n):
        raise ValueError(f"expected a {n}-vector or {n}x{n} matrix, got shape {m.shape}")
    return m


def _positive_damping(a) -> np.ndarray:
    """Damping matrix with Fossen's sign (positive diagonal, D nu opposes motion). Vehicle files holding
    hydrodynamic derivatives (X_u < 0) are negated."""
    d = _as_matrix(a)
    return -d if np.trace(d) < 0 else d


def actuator_authority(vehicle) -> np.ndarray:
    """Largest generalised force per DOF (6, N / N m) the thrusters give alone:
    sum_j |B_ij| min(f_fwd, f_rev). Zero for a DOF no thruster acts on (or without a thruster description)."""
    b = getattr(vehicle, "b_matrix", None)
    ths = getattr(vehicle, "thrusters", None)
    if b is None or not ths:
        return np.zeros(6)
    lim = np.array([min(abs(float(t.max_forward_n)), abs(float(t.max_reverse_n))) for t in ths])
    return np.abs(np.asarray(b, dtype=float)) @ lim


def vehicle_mass_matrix(vehicle) -> np.ndarray:
    """M = M_RB + M_A (6x6) from a vehicle description (uses .mass_matrix when present)."""
    mm = getattr(vehicle, "mass_matrix", None)
    if mm is not None:
        return _as_matrix(mm)
    m = float(vehicle.mass_kg)
    mrb = np.zeros((6, 6))
    mrb[:3, :3] = m * np.eye(3)
    mrb[3:, 3:] = _as_matrix(vehicle.inertia, 3)
    return mrb + np.abs(_as_matrix(getattr(vehicle, "added_mass", np.zeros(6))))


class PIDController(Controller):
    """Body-frame 6-DOF PID with M, D, g feed-forward (see module docstring). Params PID_KP_X .. PID_KD_N."""

    name = "pid"

    def __init__(self, vehicle, h: float = 0.02) -> None:
        super().__init__()
        if not (h > 0 and math.isfinite(h)):
            raise ValueError(f"sample time h must be > 0 s, got {h}")
        self.h = float(h)
        self.m = vehicle_mass_matrix(vehicle)
        self.d_lin = _positive_damping(getattr(vehicle, "damping_linear", np.zeros(6)))
        self.d_quad = _positive_damping(getattr(vehicle, "damping_quadratic", np.zeros(6)))
        self.weight_n = float(getattr(vehicle, "weight_n", 0.0))
        self.buoyancy_n = float(getattr(vehicle, "buoyancy_n", 0.0))
        self.r_g = np.asarray(getattr(vehicle, "r_g", np.zeros(3)), dtype=float)
        self.r_b = np.asarray(getattr(vehicle, "r_b", np.zeros(3)), dtype=float)
        diag_m = np.diag(self.m)
        self.authority = actuator_authority(vehicle)
        specs: list[ParamSpec] = []
        for i, d in enumerate(DOFS):
            lin = i < 3
            wn = WN[i]
            # authority cap: a nominal error must not ask for more than the actuators can give on this DOF
            if self.authority[i] > 0:
                wn = min(wn, math.sqrt(self.authority[i] / (E_NOMINAL[i] * diag_m[i])))
            kp = float(diag_m[i] * wn**2)
            kd = float(2 * ZETA * wn * diag_m[i])
            ki = KI_FACTOR * wn * kp
            u_p, u_f = ("m", "N") if lin else ("rad", "N m")
            big = 1e6
            specs += [
                ParamSpec(f"PID_KP_{d}", kp, 0.0, big, f"{u_f}/{u_p}", f"proportional gain, body {d}"),
                ParamSpec(f"PID_KI_{d}", ki, 0.0, big, f"{u_f}/({u_p} s)", f"integral gain, body {d}"),
                ParamSpec(f"PID_KD_{d}", kd, 0.0, big, f"{u_f} s/{u_p}", f"derivative gain, body {d}"),
                ParamSpec(
                    f"PID_IMAX_{d}",
                    IMAX[i],
                    0.0,
                    big,
                    u_f,
                    f"anti-windup: max |integral term|, body {d}",
                ),
            ]
        specs += [
            ParamSpec("PID_IZONE_T", 1.0, 0.0, 100.0, "m", "integrate X/Y/Z only while |error| below this"),
            ParamSpec("PID_IZONE_R", 0.2, 0.0, 10.0, "rad", "integrate K/M/N only while |error| below this"),
            ParamSpec("PID_FF_ACC", 1.0, 0.0, 1.0, "", "weight of the M a_r feed-forward"),
            ParamSpec("PID_FF_DAMP", 1.0, 0.0, 1.0, "", "weight of the D(nu_r) nu_r feed-forward"),
            ParamSpec("PID_FF_G", 1.0, 0.0, 1.0, "", "weight of the restoring g(eta) feed-forward"),
        ]
        self._add_params(specs)
        self._gains()
        self.reset()
        warm_up()  # the compiled law is loaded now, not at the first armed step

    def _gains(self) -> None:
        v = self._values
        self.kp = np.array([v[f"PID_KP_{d}"] for d in DOFS])
        self.ki = np.array([v[f"PID_KI_{d}"] for d in DOFS])
        self.kd = np.array([v[f"PID_KD_{d}"] for d in DOFS])
        self.imax = np.array([v[f"PID_IMAX_{d}"] for d in DOFS])
        # the compiled step's constants in two arrays (pid_kernel.P_* layout), rebuilt on every param change
        par = np.zeros(N_PAR)
        par[P_KP : P_KP + 6], par[P_KI : P_KI + 6] = self.kp, self.ki
        par[P_KD : P_KD + 6], par[P_IMAX : P_IMAX + 6] = self.kd, self.imax
        par[P_IZONE_T], par[P_IZONE_R] = v["PID_IZONE_T"], v["PID_IZONE_R"]
        par[P_FF_ACC], par[P_FF_DAMP], par[P_FF_G] = v["PID_FF_ACC"], v["PID_FF_DAMP"], v["PID_FF_G"]
        par[P_WEIGHT], par[P_BUOY] = self.weight_n, self.buoyancy_n
        par[P_RG : P_RG + 3], par[P_RB : P_RB + 3] = self.r_g, self.r_b
        self._par = par
        self._mats = np.array([self.m, self.d_lin, self.d_quad])

    def _on_param_changed(self, name: str, value: float) -> None:
        self._gains()
        if name.startswith(("PID_KI_", "PID_IMAX_")):
            self._clamp_integral()

    def _clamp_integral(self) -> None:
        lim = np.where(self.ki > 0, self.imax / np.maximum(self.ki, 1e-12), 0.0)
        self.integral = np.clip(self.integral, -lim, lim)

    def reset(self) -> None:
        self.integral = np.zeros(6)
        self.t_last: float | None = None
        # tau, e, e_v: the rows of the one array each sample's compiled step writes (self.tau is handed out as
        # a copy, e and e_v only read as numbers)
        self._out = np.zeros((3, 6))
        self.tau, self.e, self.e_v = self._out
        self.saturated = False

    def notify_saturation(self, scale: float) -> None:
        """Told by the loop after allocation: scale < 1 means tau was scaled down (saturation)."""
        self.saturated = bool(scale < 1.0 - 1e-9)

    def update(self, t: float, eta: np.ndarray, nu: np.ndarray, ref: Reference) -> np.ndarray:
        """tau for eta, nu (flat float64 arrays of 6) and ref at time t (s); the finite checks of eta, nu and
        ref run in the compiled step, which refuses bad input before touching the state."""
        r0, r1, r2 = ref.eta_r, ref.eta_r_dot, ref.eta_r_ddot
        in_hold = self._in_hold(t)
        if in_hold or not math.isfinite(t) or eta.shape != (6,) or nu.shape != (6,):
            self._checked_state(t, eta, nu, ref)  # raises the one-line error for bad input
            if in_hold:
                return self.tau.copy()  # zero-order hold between samples
        dt = self._elapsed(t)
        # the checks and the law of the module docstring, compiled (autopilot.control.pid_kernel): integral
        # updated and tau, e, e_v written in place, nothing touched when it refuses the input
        if not pid_step(
            eta, nu, r0, r1, r2, self.integral, self.saturated, dt, self._par, self._mats, self._out
        ):
            self._checked_state(t, eta, nu, ref)  # raises the one-line error (nothing changed)
            raise ValueError(f"{self.name}: non-finite input")  # not reached: _checked_state raised
        self.t_last = float(t)
        return self.tau.copy()

    def telemetry(self) -> dict[str, float]:
        e = self.e.tolist()
        i_term, tau = self.ki * self.integral, self.tau
        return {
            "pid_ex": e[0],
            "pid_ey": e[1],
            "pid_ez": e[2],
            "pid_epsi": e[5],
            "pid_iz": float(i_term[2]),
            "pid_inorm": math.sqrt(i_term.dot(i_term)),  # np.linalg.norm of a vector: sqrt(x.dot(x))
            "pid_tau": math.sqrt(tau.dot(tau)),
            "pid_sat": 1.0 if self.saturated else 0.0,
        }
