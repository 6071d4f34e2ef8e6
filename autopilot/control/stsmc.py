"""`stsmc`: the seed-004 quadrotor controller (super-twisting sliding mode + nonlinear H-infinity +
finite-time mass estimation; Arellano-Muro, Osuna-Gonzalez and Cespi 2024, section 4), with adaptation
switchable off (the paper's red curves) and an optional disturbance estimate (ours, the paper's future work).

Interface (autopilot.control.base): update(t, eta, nu, ref) -> tau, tau = [0, 0, -u1, K, M, N] body FRD
(u1 = total rotor thrust, N, along body -z; moments N m). eta (NED m, ZYX rad), nu (FRD m/s, rad/s).
Internally the paper's z-up frames (autopilot.control.stsmc_parts: earth NWU, body FLU).

Blocks (signs re-derived, shared/seeds/READINGS.md):
- Altitude (14)-(20): z1 = x7r - x7, z2 = x7r_dot - x8, zeta1 = [z1, z2];
  v1 = -B11^T P1 zeta1 (19), P1 from the Riccati equation (20) with kappa1, rho1 and C1^T C1 =
  [[1.806, 1.158], [1.158, 2.532]] (reproduces the paper's P1 = [[2.3853, 0.1143], [0.1143, 0.3723]]);
  U = g + x7r_ddot + K1 zeta1 - v1 (- w8_hat), u1 = m_hat U / R33 (15), R33 = x1^2 + x13^2 - x3^2 - x5^2;
  m_hat from the super-twisting state estimator and the sign law (16).
- Horizontal (21)-(25): zeta21 = [z3; z4], v21 = -B21v^T P21 zeta21, P21 from (25) with C21 = [I2 0];
  [x3d, x5d] = B21^-1 ([x9r_ddot, x11r_ddot] + K21 zeta21 - v21) (23),
  B21 = (2 u1 / m_hat) [[x13, x1], [-x1, x13]]; x13r from psi_r by (26); the desired half-angle tilt is
  limited to sin(STS_TILT / 2).
- Attitude (26)-(39): z5 = x_d - [x3, x5, x13]; desired body rates x_Omega_d = (B22 - B23_hat)^-1
  (f5_hat + K22 z5) (35), with f5_hat, B23_hat from the estimator (30)-(34) truncated at N = 0;
  z6 = x_Omega_d - x_Omega; u = Gamma6 theta6_hat + Lambda |z6|^(1/2) sign(z6) + sigma,
  sigma_dot = M sign(z6) (37), theta6_hat_dot = Gamma6^T M sign(z6) (38); moments [d u2, d u3, c u4].
  u2, u3, u4 are all differential rotor thrusts (N): the paper prints b3 = 1/Iz (u4 a torque in N m), but with
  the section-5 gains Lambda_z = 2, M_z = 3 in N m a rotor with c = kQ/kT = 0.016 m would need ~60x its
  authority, so we read b3 = c/Iz (u4 in N, yaw torque c u4), like b1 = d/Ix.
- adaptation off (STS_ADAPT = 0): m_hat_dot = 0 in (16) and theta6_hat_dot = 0 in (38) ("setting (16) and (38)
  as zero at all times", section 5); theta6 stays at the vehicle file's (2.45 kg) values; the estimator
  (30)-(34) keeps running (it is not adaptation of the plant).
- Robustness additions to (38) (ours): no adaptation while |z6_i| < STS_DZ6 (dead zone) and a leakage
  -STS_LEAK6 (theta6 - theta6_nom(m_hat)) towards the theta6 of the file's inertia scaled by m_hat / m
  (section 5: inertia proportional to mass). Without them the sign law drifts to its bounds in a few seconds
  (the rate loop limit-cycles against the motor lag) and the vehicle tumbles after the last release.
  And a projection of theta6 onto nominal +- STS_TH6SPAN |nominal| (default 1: each entry within 0..2x its
  nominal, inertia known to a factor of 2). Why (measured through the HIL stack, docs/multicopter.md): a step
  of the mission's reference acceleration (AirGuidance's 1.5 m/s^2 leg starts) spikes w_d_dot to 30 rad/s^2,
  (38) then drives 1/b1, 1/b2 to an 8x bound within 0.25 s, and the w_d_dot feed-forward at 9x its
  nominal gain holds a 6 Hz pitch limit cycle (q std 5 rad/s, rotor thrusts swinging 1..48 N) through the
  rest of the flight; its thrust ripple and the w^2 rectification (mean thrust 7.5 N below the command)
  were what biased the release identification of the mass by +10..+40 %. In-process (smooth min-jerk
  references) theta6 sits at the bound too but the loop tolerates it; its figures do not change.
- Disturbance estimate (ours, the paper's future work). STS_DIST = 1: stsmc_parts.
  ReleaseReferencedDisturbanceObserver: w8_hat = LPF(y - phi / m_ref) with a reference mass taken from (16)
  once it converged after take-off and re-identified over STS_WWIN s after each release (notify_release(),
  the mission knows when it drops a load); w8_hat enters (15) and (16), so (16) converges to the true mass in
  wind. STS_DIST = 2: the older excitation (STS_DITHER m/s^2 at STS_FDITHER Hz on U) with a recursive
  least-squares fit of 1/m (stsmc_parts.DitherDisturbanceEstimator). Measured numbers in docs/multicopter.md.
- Thrust that acted (ours): when the caller tells `rotor_thrusts` after each step (MulticopterCore,
  hil.papers.seed004.run_delivery: the set-points of the commands sent), (16) and the release observer use
  the sum
  of those thrusts each lagged like its motor (motor_time_constant_s on sqrt(F)) times R33, instead of the
  commanded u1 (see _acting_thrust: a yaw step dips the sum although the mixer keeps it).

Numbers: section 5 gives K1 = [9, 6], gamma = 2.5, kappa1 = 0.2818, rho1 = 0.1, K21 = [4 0 3 0; 0 4 0 3],
kappa21 = 0.1961, rho21 = 0.1, Lambda = diag(4, 4, 2), M = diag(8, 8, 3). Chosen (not in the paper):
lambda = 8, alpha = 30 in (16) (READINGS.md); kappa21 = 0.35 because (25) has no solution for kappa21 < ~0.27
with C21 = [I2 0] (and the printed P21 satisfies (25) for no positive semi-definite C21^T C21, checked);
K22 = diag(8, 8, 4) 1/s; alpha1 = 20, alpha2 = 0.05, gamma1 = 2, gamma2 = 0.2 in (30)-(34); sigma clamped to
+-[3, 3, 1] (anti-windup); sample time h = 0.004 s (the 250 Hz lockstep period).
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.control.base import Controller, vector_norm
from autopilot.control.stsmc_parts import (
    S_FLIP,
    DesiredQuaternionEstimator,
    DitherDisturbanceEstimator,
    ReleaseReferencedDisturbanceObserver,
    SuperTwistingMassEstimator,
    b22,
    hinf_riccati,
    sqrt_sign,
    x13_from_yaw,
)
from autopilot.types import ParamSpec, Reference
from common.frames import euler_to_quat, rot_nb

C1TC1 = np.array([[1.806, 1.158], [1.158, 2.532]])  # READINGS.md: reproduces the paper's P1
SIGMA_MAX = np.array([3.0, 3.0, 1.0])  # N, N, N m (u2, u3 in N; u4 in N m)
RATE_MAX = np.array([4.0, 4.0, 2.0])  # rad/s, desired body-rate limit


YAW_FRAME_SWITCH = math.radians(60.0)  # re-centre the controller's yaw frame beyond this yaw reference offset


def _wrap(a: float) -> float:
    """Angle wrapped to [-pi, pi] (rad)."""
    return math.atan2(math.sin(a), math.cos(a))


def _quad_a(k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A = [[0, I], [-Kp, -Kv]] and B = [0; I] of a double integrator under PD gains k = (Kp, Kv) per axis."""
    n = k.shape[1]
    a = np.zeros((2 * n, 2 * n))
    a[:n, n:] = np.eye(n)
    a[n:, :n] = -np.diag(k[0])
    a[n:, n:] = -np.diag(k[1])
    b = np.zeros((2 * n, n))
    b[n:, :] = np.eye(n)
    return a, b


class STSMCController(Controller):
    """Seed-004 controller for a multicopter described by a vehicles.multicopter.MulticopterModel
    (or anything with mass_kg, inertia, arm_m, rotor_inertia, g; max_rotor_thrust_n / n_rotors /
    motor_time_constant_s optional). The payload list is not read: the load is unknown to the law."""

    name = "stsmc"

    def __init__(self, vehicle, h: float = 0.004, adaptive: bool = True, disturbance_estimate: bool = False):
        super().__init__()
        self.h = float(h)
        self.vehicle = vehicle
        self.g = float(getattr(vehicle, "g", 9.81))
        m_nom = float(vehicle.mass_kg)
        self.m_nom = m_nom
        self.inertia_nom = np.diag(np.asarray(vehicle.inertia, dtype=float))
        self.arm = float(getattr(vehicle, "arm_m", 0.25))
        self.jr = float(getattr(vehicle, "rotor_inertia", 0.0))
        kt, kq = getattr(vehicle, "thrust_coeff", None), getattr(vehicle, "drag_coeff", None)
        self.c_yaw = float(kq) / float(kt) if kt and kq else 1.0  # m: yaw torque per N of differential thrust
        n_rot = int(getattr(vehicle, "n_rotors", 4))
        self.u1_max = float(getattr(vehicle, "max_rotor_thrust_n", math.inf)) * n_rot
        self.motor_tau = float(getattr(vehicle, "motor_time_constant_s", 0.0))
        # m_hat's bounds use only the airframe, not the payload list (the load is unknown, seed 004): the
        # upper bound is the heaviest total mass the rotors can hold up, u1_max / g (quad-x: 200 N / 9.81 =
        # 20.4 kg; any estimate above it describes a vehicle that could not be flying); without a thrust
        # limit, 3 x the airframe (chosen: the thrust-to-weight ratio of a typical delivery multicopter).
        # The lower bound is half the airframe's own mass (chosen: the airframe never leaves, and an
        # estimate below half of it is already far outside any payload change; it keeps 1/m_hat finite).
        m_lift = self.u1_max / self.g if math.isfinite(self.u1_max) else 3.0 * m_nom
        self._add_params(
            [
                ParamSpec("STS_K11", 9.0, 0.1, 100.0, "1/s^2", "altitude gain k11 (15)"),
                ParamSpec("STS_K12", 6.0, 0.1, 50.0, "1/s", "altitude gain k12 (15)"),
                ParamSpec("STS_KAPPA1", 0.2818, 0.05, 0.99, "", "H-inf attenuation kappa1 (20)"),
                ParamSpec("STS_RHO1", 0.1, 0.0, 10.0, "", "Riccati rho1 (20)"),
                ParamSpec("STS_GAMMA", 2.5, 0.0, 20.0, "kg/s", "mass adaptation rate gamma (16)"),
                ParamSpec("STS_LAM", 8.0, 0.1, 100.0, "", "ST observer lambda (16)"),
                ParamSpec("STS_ALPHA", 30.0, 0.1, 500.0, "m/s^3", "ST observer alpha (16)"),
                ParamSpec("STS_M0", m_nom, 0.01, 1000.0, "kg", "initial mass estimate"),
                ParamSpec("STS_MMIN", 0.5 * m_nom, 0.01, 1000.0, "kg", "lower bound of m_hat"),
                ParamSpec("STS_MMAX", m_lift, 0.01, 1000.0, "kg", "upper bound of m_hat (max thrust / g)"),
                ParamSpec("STS_K21P", 4.0, 0.1, 50.0, "1/s^2", "horizontal gain k21,1 = k21,2 (23)"),
                ParamSpec("STS_K21V", 3.0, 0.1, 50.0, "1/s", "horizontal gain k21,3 = k21,4 (23)"),
                ParamSpec("STS_KAPPA21", 0.35, 0.05, 0.99, "", "H-inf attenuation kappa21 (25)"),
                ParamSpec("STS_RHO21", 0.1, 0.0, 10.0, "", "Riccati rho21 (25)"),
                ParamSpec("STS_TILT", 0.6, 0.05, 1.2, "rad", "max tilt of the desired attitude"),
                ParamSpec("STS_K22XY", 8.0, 0.1, 100.0, "1/s", "attitude gain K22 roll/pitch (35)"),
                ParamSpec("STS_K22Z", 4.0, 0.1, 100.0, "1/s", "attitude gain K22 yaw (35)"),
                ParamSpec("STS_LAMXY", 4.0, 0.0, 100.0, "", "ST Lambda roll/pitch (37)"),
                ParamSpec("STS_LAMZ", 2.0, 0.0, 100.0, "", "ST Lambda yaw (37)"),
                ParamSpec("STS_MXY", 8.0, 0.0, 200.0, "", "ST M roll/pitch (37)"),
                ParamSpec("STS_MZ", 3.0, 0.0, 200.0, "", "ST M yaw (37)"),
                ParamSpec("STS_ALPHA1", 20.0, 0.0, 500.0, "1/s", "estimator alpha1 (33)"),
                ParamSpec("STS_ALPHA2", 0.05, 0.0, 10.0, "1/s", "estimator alpha2 (33)"),
                ParamSpec("STS_GAMMA1", 2.0, 0.0, 100.0, "", "estimator gamma1 (34)"),
                ParamSpec("STS_GAMMA2", 0.2, 0.0, 100.0, "", "estimator gamma2 (34)"),
                ParamSpec("STS_GAMMA6", 1.0, 0.0, 100.0, "", "scale of the theta6 law (38)"),
                ParamSpec("STS_DZ6", 0.05, 0.0, 5.0, "rad/s", "dead zone of z6 in (38)"),
                ParamSpec("STS_LEAK6", 0.2, 0.0, 10.0, "1/s", "leakage of theta6 to nominal"),
                ParamSpec("STS_TH6SPAN", 1.0, 0.0, 8.0, "", "theta6 projection: nominal +- span x |nominal|"),
                ParamSpec("STS_ADAPT", 1.0 if adaptive else 0.0, 0.0, 1.0, "", "1 adapt m, theta6; 0 off"),
                ParamSpec(
                    "STS_DIST",
                    1.0 if disturbance_estimate else 0.0,
                    0.0,
                    2.0,
                    "",
                    "w8 estimate: 0 off (paper), 1 release-referenced observer, 2 dither + RLS",
                ),
                ParamSpec("STS_WWIN", 0.3, 0.02, 2.0, "s", "identification window after a release"),
                ParamSpec("STS_DITHER", 0.6, 0.0, 3.0, "m/s^2", "excitation amplitude (STS_DIST)"),
                ParamSpec("STS_FDITHER", 3.0, 0.5, 20.0, "Hz", "excitation frequency (STS_DIST)"),
                ParamSpec("STS_WHOLD", 1.5, 0.0, 10.0, "s", "hold of w8_hat after a release"),
                ParamSpec("STS_WFORGET", 0.5, 0.05, 100.0, "s", "RLS forgetting time (STS_DIST)"),
                ParamSpec("STS_WCUT", 2.0, 0.01, 20.0, "Hz", "w8_hat low-pass cut-off (STS_DIST)"),
                ParamSpec("STS_WSEED", 1.0, 0.0, 1.0, "", "1: re-seed 1/m from m_hat after hold"),
            ]
        )
        self.rotor_momentum = 0.0  # sum spin_i w_i (rad/s), told by the mixer; 0 when unknown
        # per-rotor thrusts (N) of the commands sent after the last update, told by the caller
        # (MulticopterCore, hil.papers.seed004.run_delivery); consumed by the next update; None = unknown
        self.rotor_thrusts: np.ndarray | None = None
        self._status: list[str] = []
        self._gains()
        self.reset()

    # -- parameters -------------------------------------------------------------------------------------
    def _validate(self, name: str, value: float) -> None:
        if name in ("STS_KAPPA1", "STS_RHO1", "STS_K11", "STS_K12"):
            v = dict(self._values, **{name: value})
            a, b = _quad_a(np.array([[v["STS_K11"]], [v["STS_K12"]]]))
            hinf_riccati(a, b, b, C1TC1 + v["STS_RHO1"] * np.eye(2), v["STS_KAPPA1"])
        if name in ("STS_KAPPA21", "STS_RHO21", "STS_K21P", "STS_K21V"):
            v = dict(self._values, **{name: value})
            a, b = _quad_a(np.array([[v["STS_K21P"]] * 2, [v["STS_K21V"]] * 2]))
            c = np.hstack([np.eye(2), np.zeros((2, 2))])
            hinf_riccati(a, b, b, c.T @ c + v["STS_RHO21"] * np.eye(4), v["STS_KAPPA21"])
        lo = value if name == "STS_MMIN" else self._values.get("STS_MMIN", 0.0)
        hi = value if name == "STS_MMAX" else self._values.get("STS_MMAX", math.inf)
        if name in ("STS_MMIN", "STS_MMAX") and not lo < hi:
            raise ValueError(f"{name}: need STS_MMIN < STS_MMAX, got {lo} and {hi}")

    def _on_param_changed(self, name: str, value: float) -> None:
        self._gains()
        if name == "STS_WWIN":  # the observer's settings take effect at once (a GCS may set them in flight)
            self.dob.window_s = float(value)
        elif name == "STS_WCUT":
            self.dob.w_cut = float(value)
        if name in ("STS_M0", "STS_MMIN", "STS_MMAX", "STS_GAMMA", "STS_LAM", "STS_ALPHA"):
            m = self.mass_est
            v = self._values
            m.gamma, m.lam, m.alpha = v["STS_GAMMA"], v["STS_LAM"], v["STS_ALPHA"]
            m.m0, m.m_min, m.m_max = v["STS_M0"], v["STS_MMIN"], v["STS_MMAX"]
            m.m_hat = min(max(m.m_hat, m.m_min), m.m_max)

    def _gains(self) -> None:
        v = self._values
        self.k1 = np.array([v["STS_K11"], v["STS_K12"]])
        a1, b1 = _quad_a(np.array([[v["STS_K11"]], [v["STS_K12"]]]))
        self.p1 = hinf_riccati(a1, b1, b1, C1TC1 + v["STS_RHO1"] * np.eye(2), v["STS_KAPPA1"])
        k21 = np.array([[v["STS_K21P"]] * 2, [v["STS_K21V"]] * 2])
        self.k21 = np.hstack([np.diag(k21[0]), np.diag(k21[1])])  # 2 x 4
        a21, b21 = _quad_a(k21)
        c21 = np.hstack([np.eye(2), np.zeros((2, 2))])
        self.p21 = hinf_riccati(a21, b21, b21, c21.T @ c21 + v["STS_RHO21"] * np.eye(4), v["STS_KAPPA21"])
        self.k22 = np.array([v["STS_K22XY"], v["STS_K22XY"], v["STS_K22Z"]])
        self.lam6 = np.array([v["STS_LAMXY"], v["STS_LAMXY"], v["STS_LAMZ"]])
        self.m6 = np.array([v["STS_MXY"], v["STS_MXY"], v["STS_MZ"]])

    @property
    def adaptive(self) -> bool:
        return self._values["STS_ADAPT"] >= 0.5

    @property
    def uses_disturbance_estimate(self) -> bool:
        return self._values["STS_DIST"] >= 0.5

    @property
    def disturbance_mode(self) -> int:
        """0: none (the paper), 1: release-referenced observer, 2: dither + RLS."""
        return round(self._values["STS_DIST"])

    def _w8_hat(self) -> float:
        mode = self.disturbance_mode
        return self.dob.w8_hat if mode == 1 else self.dist_est.w8_hat if mode == 2 else 0.0

    def theta6_nominal(self, mass_kg: float | None = None) -> np.ndarray:
        """theta6 (36) at the vehicle file's inertia, scaled to mass_kg when the file says the inertia scales
        with mass (seed 004 section 5): [1/b1, a1/b1, a2/b1, 1/b2, a3/b2, a4/b2, 1/b3, a5/b3]."""
        scale = 1.0
        if mass_kg is not None and getattr(self.vehicle, "inertia_scales_with_mass", False):
            scale = float(mass_kg) / self.m_nom
        ix, iy, iz = self.inertia_nom * scale
        d, jr = self.arm, self.jr
        b1, b2, b3 = d / ix, d / iy, self.c_yaw / iz
        a1, a2, a3, a4, a5 = (iy - iz) / ix, jr / ix, (iz - ix) / iy, jr / iy, (ix - iy) / iz
        return np.array([1 / b1, a1 / b1, a2 / b1, 1 / b2, a3 / b2, a4 / b2, 1 / b3, a5 / b3])

    # -- state ------------------------------------------------------------------------------------------
    def reset(self) -> None:
        v = self._values
        self.mass_est = SuperTwistingMassEstimator(
            v["STS_M0"], v["STS_GAMMA"], v["STS_LAM"], v["STS_ALPHA"], v["STS_MMIN"], v["STS_MMAX"], self.g
        )
        self.dist_est = DitherDisturbanceEstimator(
            self.h,
            v["STS_M0"],
            v["STS_FDITHER"],
            self.motor_tau,
            v["STS_WFORGET"],
            v["STS_WCUT"],
            v["STS_MMIN"],
            v["STS_MMAX"],
        )
        self.dob = ReleaseReferencedDisturbanceObserver(
            self.h, self.motor_tau, v["STS_WCUT"], v["STS_WWIN"], m_min=v["STS_MMIN"], m_max=v["STS_MMAX"]
        )
        self.att_est = DesiredQuaternionEstimator(
            v["STS_ALPHA1"], v["STS_ALPHA2"], v["STS_GAMMA1"], v["STS_GAMMA2"]
        )
        self.theta6 = self.theta6_nominal()
        self.sigma = np.zeros(3)
        self.w_d_prev: np.ndarray | None = None
        self.w_d_dot = np.zeros(3)
        self.w_d = np.zeros(3)
        self.tau = np.zeros(6)
        self.t_last: float | None = None
        self.u1 = 0.0
        self.u_alt = self.g
        self.err = np.zeros(4)
        self.z6 = np.zeros(3)
        self.xd = np.zeros(3)
        self._xq_prev: np.ndarray | None = None
        self._psi0: float | None = None
        self._was_clamped = False
        self._rotor_lag: np.ndarray | None = None  # sqrt of the rotor thrusts through the motor lag (sqrt N)
        self._r33_prev: float | None = None

    def _acting_thrust(self) -> float | None:
        """Vertical thrust (N) that acted over the interval now ending: the rotor thrusts told after the last
        update, each lagged like its motor (the rotor speed w ~ sqrt(F) lags its set-point by
        motor_time_constant_s), summed, times the last R33. Why per rotor: thrust ~ w^2, so a differential
        (yaw) step with the sum kept still dips the summed thrust (measured in HIL: -2.5 N for 50 ms at
        24 N on a yaw-rate step), which a lag of the sum cannot show. None when the caller told nothing."""
        f, self.rotor_thrusts = self.rotor_thrusts, None
        if f is None or self._r33_prev is None:
            self._rotor_lag = None
            return None
        r = np.sqrt(np.clip(np.asarray(f, dtype=float), 0.0, None))
        if self._rotor_lag is None or self._rotor_lag.shape != r.shape:
            self._rotor_lag = r
        elif self.motor_tau > 0:
            self._rotor_lag = self._rotor_lag + (1.0 - math.exp(-self.h / self.motor_tau)) * (
                r - self._rotor_lag
            )
        else:
            self._rotor_lag = r
        return self._r33_prev * float(self._rotor_lag @ self._rotor_lag)

    def notify_release(self) -> None:
        """Told by the mission when it releases a payload. Only the disturbance estimates use it: the
        release-referenced observer (STS_DIST = 1) identifies the new 1/m over STS_WWIN s with w8 held on its
        trend; the dither RLS (STS_DIST = 2) holds w8_hat for STS_WHOLD s and opens its covariance. The
        paper's estimator (16) needs no notice."""
        self.dob.release()
        self.dist_est.hold(self._values["STS_WHOLD"])

    def pop_status(self) -> list[str]:
        """STATUSTEXT-worthy messages since the last call (e.g. the mass estimate hit a bound)."""
        out, self._status = self._status, []
        return out

    def _in_yaw_frame(self, eta: np.ndarray, ref: Reference) -> tuple[np.ndarray, Reference]:
        """eta and ref in an earth frame yawed by psi0 (NED rotated about down); psi0 is re-centred midway
        between the yaw and its reference when either is more than YAW_FRAME_SWITCH away from it. Why: the
        attitude error of (27)-(35) is the quaternion's vector part, whose yaw part sin(psi / 2) loses its
        gain near psi = +-180 deg (x1 -> 0); in a frame near the yaw the vehicle always flies near x1 = 1. tau
        is in the body frame, which the rotation does not touch; the estimator (30)-(34) restarts at a
        re-centring."""
        psi_r, psi = float(ref.eta_r[5]), float(eta[5])
        far = self._psi0 is None or max(abs(_wrap(psi_r - self._psi0)), abs(_wrap(psi - self._psi0)))
        if self._psi0 is None or far > YAW_FRAME_SWITCH:
            first = self._psi0 is None
            if not first:
                self.att_est.reset()
            mid = _wrap(psi + 0.5 * _wrap(psi_r - psi))  # both within 90 deg of the frame, even for a U-turn
            self._psi0 = 0.0 if first and max(abs(psi_r), abs(psi)) <= YAW_FRAME_SWITCH else mid
            self._xq_prev = None
        if self._psi0 == 0.0:
            return eta, ref
        c, s = math.cos(self._psi0), math.sin(self._psi0)
        r2 = np.array([[c, s], [-s, c]])  # NED -> frame yawed by psi0, horizontal part

        def turn(x: np.ndarray, yaw: bool) -> np.ndarray:
            out = np.array(x, dtype=float)
            out[:2] = r2 @ out[:2]
            if yaw:
                out[5] = _wrap(out[5] - self._psi0)
            return out

        ref_f = Reference(turn(ref.eta_r, True), turn(ref.eta_r_dot, False), turn(ref.eta_r_ddot, False))
        return turn(eta, True), ref_f

    # -- the law ----------------------------------------------------------------------------------------
    def update(self, t: float, eta: np.ndarray, nu: np.ndarray, ref: Reference) -> np.ndarray:
        eta, nu = self._checked_state(t, eta, nu, ref)
        if self._in_hold(t):
            return self.tau.copy()  # zero-order hold between samples
        eta_house, ref_house = eta, ref
        eta, ref = self._in_yaw_frame(eta, ref)
        pos, vel, xq, w_b = self._paper_state(eta, nu)
        pr, vr, ar = S_FLIP * ref.eta_r[:3], S_FLIP * ref.eta_r_dot[:3], S_FLIP * ref.eta_r_ddot[:3]
        psi_r = -ref.eta_r[5]
        u1, u_alt, m_hat = self._altitude(t, pos, vel, pr, vr, ar, xq)
        xd = self._attitude_set_point(pos, vel, pr, vr, ar, psi_r, u1, m_hat, xq)
        u, z6, w_d = self._attitude_and_rates(xd, xq, w_b)
        moments_flu = np.array([self.arm * u[0], self.arm * u[1], self.c_yaw * u[2]])
        m_frd = S_FLIP * moments_flu
        self.tau = np.array([0.0, 0.0, -u1, m_frd[0], m_frd[1], m_frd[2]])
        self.t_last = float(t)
        self.u1, self.u_alt, self.xd, self.z6, self.w_d = u1, u_alt, xd, z6, w_d
        eta, ref = eta_house, ref_house
        dpsi = math.atan2(math.sin(ref.eta_r[5] - eta[5]), math.cos(ref.eta_r[5] - eta[5]))
        self.err = np.array([ref.eta_r[0] - eta[0], ref.eta_r[1] - eta[1], ref.eta_r[2] - eta[2], dpsi])
        return self.tau.copy()

    def _paper_state(
        self, eta: np.ndarray, nu: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """House frames (NED, FRD) -> the paper's (z up): position and velocity (NWU m, m/s), the attitude
        quaternion x (kept continuous in time) and the body rates (FLU rad/s)."""
        r_nb = rot_nb(eta[3], eta[4], eta[5])
        vel = S_FLIP * (r_nb @ nu[:3])  # earth NWU velocity
        pos = S_FLIP * eta[:3]
        q = euler_to_quat(eta[3], eta[4], eta[5])
        xq = np.array([q[0], q[1], -q[2], -q[3]])
        # double cover: keep the quaternion continuous in time (x1 may go negative past psi = +-180 deg)
        ref_q = self._xq_prev if self._xq_prev is not None else np.array([1.0, 0.0, 0.0, 0.0])
        if float(xq @ ref_q) < 0:
            xq = -xq
        self._xq_prev = xq
        return pos, vel, xq, S_FLIP * nu[3:]

    def _altitude(self, t, pos, vel, pr, vr, ar, xq) -> tuple[float, float, float]:
        """Altitude law (14)-(16) and the mass and disturbance estimators: (u1 thrust N, u_alt m/s^2, m_hat
        kg used)."""
        v = self._values
        g = self.g
        x1, x3, x5, x13 = xq
        zeta1 = np.array([pr[2] - pos[2], vr[2] - vel[2]])
        v1 = -float(self.p1[1] @ zeta1)
        w8_hat = self._w8_hat()
        u_alt = g + ar[2] + float(self.k1 @ zeta1) - v1 - w8_hat
        dither = 0.0
        if self.disturbance_mode == 2:
            dither = self.dist_est.dither(t, v["STS_DITHER"])
        r33 = max(x1 * x1 + x13 * x13 - x3 * x3 - x5 * x5, 0.3)
        m_hat = self.mass_est.m_hat
        u1 = min(max(m_hat * (u_alt + dither) / r33, 0.0), self.u1_max)
        thrust_up = r33 * u1
        # the estimator sees the thrust that acts now (our addition: w8_hat; 0 in the paper) and, when the
        # caller tells the rotor thrusts, the lagged thrust that acted over the last interval
        phi_acting = self._acting_thrust()
        self._r33_prev = r33
        self.mass_est.step(self.h, vel[2], thrust_up, u_alt, self.adaptive, w8_hat, phi_acting)
        if self.mass_est.clamped and not self._was_clamped:
            self._status.append(
                f"stsmc: mass estimate clamped to [{self.mass_est.m_min:.2f}, {self.mass_est.m_max:.2f}] kg"
            )
        self._was_clamped = self.mass_est.clamped
        if self.disturbance_mode == 1:
            self.dob.step(vel[2], thrust_up, g, self.mass_est.m_hat, phi_acting)
        elif self.disturbance_mode == 2:
            seed = self.mass_est.m_hat if v["STS_WSEED"] >= 0.5 else None
            self.dist_est.step(vel[2], thrust_up, g, seed)
        return u1, u_alt, m_hat

    def _attitude_set_point(self, pos, vel, pr, vr, ar, psi_r, u1, m_hat, xq) -> np.ndarray:
        """Horizontal law (21)-(25): the attitude set-point [x3d, x5d, x13r] that tilts the thrust towards
        the horizontal reference, the tilt limited to STS_TILT, the yaw from psi_r."""
        x1, _x3, _x5, x13 = xq
        zeta21 = np.array([pr[0] - pos[0], pr[1] - pos[1], vr[0] - vel[0], vr[1] - vel[1]])
        v21 = -(self.p21[2:, :] @ zeta21)
        hxy = ar[:2] + self.k21 @ zeta21 - v21
        u1_eff = max(u1, 0.2 * m_hat * self.g)
        # B21^-1 of (2 u1 / m_hat) [[x13, x1], [-x1, x13]] in closed form (det = k^2 (x1^2 + x13^2))
        kb = 2.0 * u1_eff / m_hat
        det = kb * max(x1 * x1 + x13 * x13, 1e-6)
        x35d = np.array([x13 * hxy[0] - x1 * hxy[1], x1 * hxy[0] + x13 * hxy[1]]) / det
        lim = math.sin(0.5 * self._values["STS_TILT"])
        n35 = float(np.linalg.norm(x35d))
        if n35 > lim:
            x35d *= lim / n35
        x13r = x13_from_yaw(psi_r, float(x35d[0]), float(x35d[1]))
        # (26) has two roots with the same yaw, (x1d, x13r) and (-x1d, -x13r): take the one nearer the current
        # quaternion, or a reference crossing +-180 deg asks for a turn the long way round
        x1d = math.sqrt(max(1.0 - float(x35d @ x35d) - x13r * x13r, 0.0))
        if x1d * x1 + x13r * x13 < 0.0:
            x13r = -x13r
        return np.array([x35d[0], x35d[1], x13r])

    def _attitude_and_rates(self, xd, xq, w_b) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Attitude kinematics (26)-(35) -> the rate set-point w_d, then the adaptive super-twisting body-rate
        law (36)-(38): (u the three moment inputs, z6 = w_d - w_b, w_d), rad/s."""
        h = self.h
        v = self._values
        _x1, x3, x5, x13 = xq
        z5 = xd - np.array([x3, x5, x13])
        bq = b22(xq)
        f5 = self.att_est.f_hat(w_b) if self.att_est.started else np.zeros(3)
        w_d = np.linalg.solve(bq - self.att_est.c0, f5 + self.k22 * z5)
        w_d = np.clip(w_d, -RATE_MAX, RATE_MAX)
        self.att_est.step(h, xd, w_b, z5, w_d, adapt=True)
        if self.w_d_prev is not None:
            a = 1.0 - math.exp(-h / 0.02)
            self.w_d_dot += a * ((w_d - self.w_d_prev) / h - self.w_d_dot)
        self.w_d_prev = w_d
        z6 = w_d - w_b
        om = self.rotor_momentum
        p, qq, r = w_b
        wd1, wd2, wd3 = self.w_d_dot
        gam6 = np.zeros((3, 8))
        gam6[0, 0:3] = [wd1, -qq * r, -qq * om]
        gam6[1, 3:6] = [wd2, -p * r, p * om]
        gam6[2, 6:8] = [wd3, -p * qq]
        sgn6 = np.sign(z6)
        u = gam6 @ self.theta6 + self.lam6 * sqrt_sign(z6) + self.sigma
        self.sigma = np.clip(self.sigma + h * self.m6 * sgn6, -SIGMA_MAX, SIGMA_MAX)
        if self.adaptive:
            nom = self.theta6_nominal(self.mass_est.m_hat)
            sdz = np.where(np.abs(z6) > v["STS_DZ6"], sgn6, 0.0)
            th = self.theta6 + h * (
                v["STS_GAMMA6"] * (gam6.T @ (self.m6 * sdz)) - v["STS_LEAK6"] * (self.theta6 - nom)
            )
            span = v["STS_TH6SPAN"] * np.abs(nom) + 1e-6
            self.theta6 = np.clip(th, nom - span, nom + span)
            for i in (0, 3, 6):  # the 1/b entries stay positive
                self.theta6[i] = max(self.theta6[i], 0.25 * nom[i])
        return u, z6, w_d

    @property
    def m_hat(self) -> float:
        return self.mass_est.m_hat

    def telemetry(self) -> dict[str, float]:
        return {
            "sts_mhat": float(self.mass_est.m_hat),
            "sts_mdith": float(self.dist_est.mass),
            "sts_w8": float(self._w8_hat()),
            "sts_mref": float(self.dob.mass_ref),
            "sts_eps1": float(self.mass_est.eps1),
            "sts_ex": float(self.err[0]),
            "sts_ey": float(self.err[1]),
            "sts_ez": float(self.err[2]),
            "sts_epsi": float(self.err[3]),
            "sts_th6": vector_norm(self.theta6),
            "sts_sig": vector_norm(self.sigma),
            "sts_u1": float(self.u1),
            "sts_clamp": 1.0 if self.mass_est.clamped else 0.0,
        }
