"""Pure building blocks of the seed-004 controller (autopilot.control.stsmc).

Seed 004: Arellano-Muro, Osuna-Gonzalez and Cespi (2024), "Finite-time mass estimation using H-infinity and
sliding mode control for a multicopter". Signs of (14)-(17) and (35)-(39) re-derived
  (shared/seeds/READINGS.md).

Frames: the paper's z-up frames. Earth "NWU" (x north, y west, z up), body "FLU" (x forward, y left, z up);
scalar-first quaternion x_q = [x1, x3, x5, x13] = [q0, qi, qj, qk] body -> earth. From the house frames
(NED / FRD): position (x, -y, -z), quaternion [w, x, -y, -z], body rates (p, -q, -r), moments (K, -M, -N).
Every block here is a small state machine stepped with an explicit sample time h (s); no clock, no I/O.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_continuous_are
from scipy.signal import butter

S_FLIP = np.array([1.0, -1.0, -1.0])  # NED <-> NWU, FRD <-> FLU (a rotation by pi about x)


def sgn(x):
    """sign with sign(0) = 0 (numpy semantics), scalar or array."""
    return np.sign(x)


def sqrt_sign(x):
    """|x|^(1/2) sign(x), the super-twisting term."""
    return np.sqrt(np.abs(x)) * np.sign(x)


# ---------------------------------------------------------------------------------------------------------
# H-infinity state feedback, eqs. (19)-(20) and (25)


def hinf_riccati(a: np.ndarray, b1: np.ndarray, b2: np.ndarray, q: np.ndarray, kappa: float) -> np.ndarray:
    """P > 0 solving 0 = P (B1 B1^T - kappa^-2 B2 B2^T) P - P A - A^T P - Q (eqs. 19/25, Q = C^T C + rho I).

    With B1 = B2 = B (as in the paper) this is the CARE A^T P + P A - P B R^-1 B^T P + Q = 0 with the
    (negative) scalar R = 1 / (1 - kappa^-2), solved with scipy. ValueError (one line) when no stabilising
    positive-definite solution exists (kappa too small for this Q: the H-infinity level is not achievable)."""
    if not (math.isfinite(kappa) and kappa > 0):
        raise ValueError(f"kappa must be positive, got {kappa!r}")
    if abs(kappa - 1.0) < 1e-9:
        raise ValueError("kappa = 1 makes the Riccati equation degenerate (B1 = B2); pick another value")
    if not np.allclose(b1, b2):
        raise ValueError("hinf_riccati: only B1 = B2 (the paper's case) is supported")
    m = b1.shape[1]
    r = np.eye(m) / (1.0 - kappa**-2)
    try:
        with np.errstate(all="ignore"):
            p = solve_continuous_are(a, b1, q, r)
    except (np.linalg.LinAlgError, ValueError):
        raise ValueError(f"no H-infinity solution for kappa = {kappa}: increase kappa") from None
    p = 0.5 * (p + p.T)
    closed = a - b1 @ b1.T @ p
    if (
        not np.all(np.isfinite(p))
        or np.linalg.eigvalsh(p).min() <= 0
        or np.linalg.eigvals(closed).real.max() >= 0
    ):
        raise ValueError(f"no stabilising H-infinity solution for kappa = {kappa}: increase kappa")
    return p


# ---------------------------------------------------------------------------------------------------------
# Mass estimation, eq. (16)


class SuperTwistingMassEstimator:
    """Finite-time mass estimate of the altitude channel (seed 004 eq. 16, signs of READINGS.md).

    Plant (z up): x8_dot = R33 u1 / m - g + w8. Observer:
        x8_hat_dot = R33 u1 / m_hat - g + w8_hat + eps1,   e = x8 - x8_hat
        eps1 = lam |e|^(1/2) sign(e) + eps2,   eps2_dot = alpha sign(e)
        m_hat_dot = -gamma sign(U eps1)        (U = g + x7r_ddot + K1 zeta1 - v1, eq. 15)
    w8_hat = 0 is the paper; a disturbance estimate (DitherDisturbanceEstimator) is our addition. m_hat
      is kept
    in [m_min, m_max] (kg); `clamped` tells whether the last step hit a bound."""

    def __init__(
        self, m0: float, gamma: float, lam: float, alpha: float, m_min: float, m_max: float, g: float = 9.81
    ) -> None:
        self.m0, self.gamma, self.lam, self.alpha = float(m0), float(gamma), float(lam), float(alpha)
        self.g = float(g)
        self.m_min, self.m_max = float(m_min), float(m_max)
        self.reset()

    def reset(self, x8: float = 0.0) -> None:
        self.m_hat = min(max(self.m0, self.m_min), self.m_max)
        self.x8_hat = float(x8)
        self.eps1 = 0.0
        self.eps2 = 0.0
        self.clamped = False
        self._last_prediction: tuple[float, float, float, float] | None = None  # base, h, m_hat, rest

    def step(
        self,
        h: float,
        x8: float,
        thrust_up: float,
        u_cmd: float,
        adapt: bool,
        w8_hat: float = 0.0,
        thrust_acted: float | None = None,
    ):
        """Advance one sample of h s. x8 (m/s, up), thrust_up = R33 u1 (N), u_cmd = U (m/s^2).
        thrust_acted (N, up; ours): the thrust that really acted over the interval now ending (the rotors
        lag their commands); when given, the last prediction of x8_hat is redone with it instead of the
        commanded thrust_up of the previous call (the same observer, its plant model with the motor lag)."""
        if thrust_acted is not None and self._last_prediction is not None:
            base, h0, m0, rest = self._last_prediction
            self.x8_hat = base + h0 * (float(thrust_acted) / m0 + rest)
        e = x8 - self.x8_hat
        self.eps1 = self.lam * float(sqrt_sign(e)) + self.eps2
        rest = -self.g + w8_hat + self.eps1
        self._last_prediction = (self.x8_hat, h, self.m_hat, rest)
        self.x8_hat += h * (thrust_up / self.m_hat + rest)
        self.eps2 += h * self.alpha * float(np.sign(e))
        self.clamped = False
        if adapt:
            m = self.m_hat - h * self.gamma * float(np.sign(u_cmd * self.eps1))
            if m < self.m_min or m > self.m_max:
                self.clamped = True
            self.m_hat = min(max(m, self.m_min), self.m_max)
        return self.m_hat


# ---------------------------------------------------------------------------------------------------------
# Beyond the paper: a disturbance estimate that keeps the mass estimate exact in wind


class _Biquad:
    """Direct-form II transposed second-order section (b, a from scipy.signal), one sample at a time."""

    def __init__(self, b: np.ndarray, a: np.ndarray) -> None:
        self.b = np.asarray(b, dtype=float) / a[0]
        self.a = np.asarray(a, dtype=float) / a[0]
        self.z1 = 0.0
        self.z2 = 0.0

    def __call__(self, x: float) -> float:
        b, a = self.b, self.a
        y = b[0] * x + self.z1
        self.z1 = b[1] * x - a[1] * y + self.z2
        self.z2 = b[2] * x - a[2] * y
        return y

    def reset(self) -> None:
        self.z1 = self.z2 = 0.0


class DitherDisturbanceEstimator:
    """Separates 1/m from an additive vertical disturbance w8 (the seed's own future work, section 6).

    The altitude channel y = x8_dot + g = phi / m + w8 (phi = R33 u1, N) cannot tell a mass error from a
    slowly varying w8 (why eq. 16 alone settles at m (1 - w8/g)). A small known excitation added to the
    altitude command (U += a_d sin(2 pi f_d t)) makes them separable: w8 (wind gusts, < 0.3 Hz) has no energy
    near f_d, so a recursive least-squares fit of the band-passed signals, y_bp = theta phi_bp, gives
    theta = 1/m; then w8_hat = LPF(y - theta_hat phi). phi is passed through the motor lag model
    1 / (T_m s + 1) first, and y (differenced from the measured vertical velocity) is paired with the
    thrust of the previous sample (the one that acted over the difference interval).
    Units: phi in N, y in m/s^2, w8_hat in m/s^2 (up)."""

    def __init__(
        self,
        h: float,
        m0: float,
        f_dither: float,
        motor_tau: float,
        forget_s: float,
        w_cut_hz: float,
        m_min: float,
        m_max: float,
    ) -> None:
        self.h, self.m0, self.f = float(h), float(m0), float(f_dither)
        self.motor_tau, self.forget_s, self.w_cut = float(motor_tau), float(forget_s), float(w_cut_hz)
        self.th_min, self.th_max = 1.0 / float(m_max), 1.0 / float(m_min)
        fs = 1.0 / self.h
        lo, hi = 0.5 * self.f, min(2.0 * self.f, 0.45 * fs)
        self._ba = butter(1, [lo, hi], btype="bandpass", fs=fs)
        self.reset()

    P_MAX = 1.0  # cap of the RLS covariance (1/N^2 ... (1/kg)^2 / N^2 scale), keeps the gain bounded

    def reset(self) -> None:
        self.theta = 1.0 / self.m0
        self.p_cov = 1e-2
        self.hold_steps = 0
        self.w8_hat = 0.0
        self.phi_lag = None
        self.phi_prev = None
        self.x8_prev = None
        self._fy = _Biquad(*self._ba)
        self._fp = _Biquad(*self._ba)

    @property
    def mass(self) -> float:
        return 1.0 / self.theta

    def step(self, x8: float, phi: float, g: float, m_hat: float | None = None) -> float:
        """One sample: measured vertical velocity x8 (m/s up) and the thrust commanded for the next interval
        phi = R33 u1 (N). m_hat (kg, the finite-time estimate) re-seeds theta = 1 / m_hat when a hold ends.
        Returns w8_hat (m/s^2)."""
        h = self.h
        if self.phi_lag is None:
            self.phi_lag = phi
        if self.x8_prev is not None and self.phi_prev is not None:
            y = (x8 - self.x8_prev) / h + g
            yf = self._fy(y)
            pf = self._fp(self.phi_prev)
            lam = 1.0 - h / self.forget_s
            k = self.p_cov * pf / (lam + pf * self.p_cov * pf)
            self.theta = min(max(self.theta + k * (yf - self.theta * pf), self.th_min), self.th_max)
            self.p_cov = min((self.p_cov - k * pf * self.p_cov) / lam, self.P_MAX)
            if self.hold_steps > 0:
                self.hold_steps -= 1
                if self.hold_steps == 0 and m_hat is not None:
                    self.theta = min(max(1.0 / m_hat, self.th_min), self.th_max)
            else:
                a = 1.0 - math.exp(-2.0 * math.pi * self.w_cut * h)
                self.w8_hat += a * ((y - self.theta * self.phi_prev) - self.w8_hat)
        # the thrust that acts over the next interval, through the motor lag
        if self.motor_tau > 0:
            self.phi_lag += (1.0 - math.exp(-h / self.motor_tau)) * (phi - self.phi_lag)
        else:
            self.phi_lag = phi
        self.phi_prev = self.phi_lag
        self.x8_prev = x8
        return self.w8_hat

    def hold(self, seconds: float) -> None:
        """A known mass change (payload released): hold w8_hat for `seconds` (the finite-time mass estimate
        re-converges meanwhile on the held disturbance), then re-seed theta from that estimate
          (step(m_hat=...))
        with the RLS covariance opened."""
        self.hold_steps = max(0, round(seconds / self.h))
        self.p_cov = self.P_MAX

    def dither(self, t: float, amplitude: float) -> float:
        """Excitation to add to U (m/s^2) at time t (s)."""
        return amplitude * math.sin(2.0 * math.pi * self.f * t)


class ReleaseReferencedDisturbanceObserver:
    """w8 estimate of the altitude channel with a mass reference that changes only at known releases (ours).

    Why: y = x8_dot + g = phi / m + w8 (phi = R33 u1 through the motor lag, N) cannot separate 1/m from a
    slowly varying w8 without an excitation. A delivery flight has two: (a) the take-off is flown in near-calm
    air, so the finite-time estimate (16) is unbiased when it first converges, and (b) a release is a
    known-time step of 1/m while w8 (gusts, < 0.3 Hz) stays continuous. So:

    - calibrating (from reset): w8_hat = 0 (the paper); theta_ref = 1 / m_hat of (16) once airborne
      (phi > 0.5 m_hat g) and m_hat stayed within +-conv_band (relative) for conv_s seconds.
    - tracking: w8_hat = LPF_wcut(y - theta_ref phi), a disturbance observer; it enters (15) and (16), whose
      equilibrium phi / m_hat + w8_hat = y is then the true mass however strong w8 is.
    - identifying (``release()``, told by the mission): over window_s seconds w8 is extrapolated from its
      value and slope before the release, and (theta, beta, c) is the least-squares fit of the integral form
      x8 - x8_0 + int (g - w8_extrap) = theta int phi + beta int (x8 - x8_0) + c (velocity noise is not
      differentiated; c absorbs the noise of the x8_0 sample): beta takes the drag change of the vehicle's
      own vertical speed change (it shoots up after a release into the gust). theta_ref = theta at the end,
      never below its pre-release value (a release only lowers the mass). The first sample after the
      notice still belongs to the old mass and is skipped.
    - phi is lagged like the rotors: thrust ~ w^2 and the motor lags w, so sqrt(phi) goes through the lag.

    Needs the release notice: an unnotified mass change is read as a disturbance (w8_hat = phi (1/m -
    1/m_ref), m_hat held at m_ref). Units: phi N, y and w8_hat m/s^2 (up), h s."""

    SQRT_LAG = True
    FIT_DAMPING = True

    def __init__(
        self,
        h: float,
        motor_tau: float,
        w_cut_hz: float = 2.0,
        window_s: float = 0.3,
        conv_s: float = 0.5,
        conv_band: float = 0.02,
        m_min: float = 0.01,
        m_max: float = 1e3,
        fit_damping: bool | None = None,
    ) -> None:
        self.h, self.motor_tau, self.w_cut = float(h), float(motor_tau), float(w_cut_hz)
        self.window_s, self.conv_s, self.conv_band = float(window_s), float(conv_s), float(conv_band)
        self.th_min, self.th_max = 1.0 / float(m_max), 1.0 / float(m_min)
        self.fit_damping = self.FIT_DAMPING if fit_damping is None else bool(fit_damping)
        self.reset()

    def reset(self) -> None:
        self.mode = "calibrating"
        self.theta_ref = math.nan
        self.w8_hat = 0.0
        self.w8_slope = 0.0
        self.phi_lag: float | None = None
        self.phi_prev: float | None = None
        self.x8_prev: float | None = None
        self._conv_lo = self._conv_hi = math.nan
        self._conv_t = 0.0
        self._win_left = 0
        self._win_t = 0.0
        self._w8_0 = 0.0
        self._i_phi = self._i_gw = self._i_dv = 0.0
        self._rows: list[tuple[float, float, float]] = []
        self._x8_0 = 0.0
        self._skip = False
        self.identified: list[float] = []  # masses (kg) identified at releases

    @property
    def mass_ref(self) -> float:
        """The reference mass (kg), nan while calibrating."""
        return 1.0 / self.theta_ref if math.isfinite(self.theta_ref) else math.nan

    def release(self) -> None:
        """A payload was released now: identify the new 1/m over the next window (see class doc)."""
        if self.mode == "calibrating":
            self._conv_lo = self._conv_hi = math.nan  # (16) re-converges first
            return
        self.mode = "identifying"
        self._win_left = max(1, round(self.window_s / self.h))
        self._win_t = 0.0
        self._skip = True
        self._w8_0 = self.w8_hat
        self._x8_0 = self.x8_prev if self.x8_prev is not None else 0.0
        self._i_phi = self._i_gw = self._i_dv = 0.0
        self._rows = []

    def _fit(self) -> float:
        """theta of the window by least squares on the integral-form rows (see step); without the damping
        term when fit_damping is off or the rows are degenerate."""
        rows = np.array(self._rows)
        if rows.shape[0] < 4:
            return self.theta_ref
        y, ip, idv = rows[:, 0], rows[:, 1], rows[:, 2]
        cols = [ip, idv, np.ones_like(ip)] if self.fit_damping else [ip, np.ones_like(ip)]
        a = np.column_stack(cols)
        if np.linalg.cond(a) > 1e8:
            a = np.column_stack([ip, np.ones_like(ip)])
        sol, *_ = np.linalg.lstsq(a, y, rcond=None)
        return float(sol[0])

    def _calibrate(self, m_hat: float, phi: float, g: float) -> None:
        if phi < 0.5 * m_hat * g:  # on the ground or falling: (16) sees the ground reaction
            self._conv_lo = self._conv_hi = math.nan
            return
        if not (self._conv_lo <= m_hat <= self._conv_hi):
            self._conv_lo, self._conv_hi = m_hat * (1 - self.conv_band), m_hat * (1 + self.conv_band)
            self._conv_t = 0.0
            return
        self._conv_t += self.h
        if self._conv_t >= self.conv_s:
            self.theta_ref = min(max(1.0 / m_hat, self.th_min), self.th_max)
            self.mode = "tracking"

    def step(self, x8: float, phi: float, g: float, m_hat: float, phi_acting: float | None = None) -> float:
        """One sample: measured vertical velocity x8 (m/s up), thrust commanded for the next interval
        phi = R33 u1 (N), the finite-time estimate m_hat (kg, used while calibrating). phi_acting (N, up):
        the thrust that acted over the interval now ending when the caller models it better (stsmc: the
        allocated rotor thrusts, each through the motor lag); None: phi of the previous call through the
        lag, as one rotor. Returns w8_hat."""
        h = self.h
        if self.phi_lag is None:
            self.phi_lag = phi
        if self.x8_prev is not None and self.phi_prev is not None:
            y = (x8 - self.x8_prev) / h + g
            pf = self.phi_prev if phi_acting is None else float(phi_acting)
            if self.mode == "calibrating":
                self._calibrate(m_hat, pf, g)
            elif self.mode == "identifying" and self._skip:
                self._skip = False  # this sample's interval ended at the release: the old mass
                self.w8_hat = self._w8_0
                self._x8_0 = x8  # the window starts at the release
            elif self.mode == "identifying":
                self._win_t += h
                w8_ex = self._w8_0 + self.w8_slope * self._win_t
                # integral form (velocity noise is not differentiated): x8 - x8_0 + int (g - w8_ex) =
                # theta int phi + beta int (x8 - x8_0) + c (c takes the noise of the x8_0 sample)
                self._i_phi += h * pf
                self._i_gw += h * (g - w8_ex)
                self._i_dv += h * (x8 - self._x8_0)
                self._rows.append((x8 - self._x8_0 + self._i_gw, self._i_phi, self._i_dv))
                self.w8_hat = w8_ex
                self._win_left -= 1
                if self._win_left == 0:
                    theta_old = self.theta_ref
                    # a release only ever lowers the mass: theta may not fall below its pre-release value
                    self.theta_ref = min(max(self._fit(), theta_old, self.th_min), self.th_max)
                    self.identified.append(self.mass_ref)
                    self.mode = "tracking"
            else:
                a = 1.0 - math.exp(-2.0 * math.pi * self.w_cut * h)
                w_new = self.w8_hat + a * ((y - self.theta_ref * pf) - self.w8_hat)
                b = 1.0 - math.exp(-h / 0.5)  # slope of w8_hat over ~0.5 s, for the release windows
                self.w8_slope += b * ((w_new - self.w8_hat) / h - self.w8_slope)
                self.w8_hat = w_new
        # thrust ~ w^2 and the motor lags w: lag sqrt(phi) (a thrust cut acts twice as fast as a linear lag)
        if self.motor_tau > 0 and not self.SQRT_LAG:
            self.phi_lag += (1.0 - math.exp(-h / self.motor_tau)) * (phi - self.phi_lag)
        elif self.motor_tau > 0:
            r = math.sqrt(max(self.phi_lag, 0.0))
            r += (1.0 - math.exp(-h / self.motor_tau)) * (math.sqrt(max(phi, 0.0)) - r)
            self.phi_lag = r * r
        else:
            self.phi_lag = phi
        self.phi_prev = self.phi_lag
        self.x8_prev = x8
        return self.w8_hat


# ---------------------------------------------------------------------------------------------------------
# Attitude block helpers, eqs. (26) and (30)-(34)


def x13_from_yaw(psi_r: float, x3d: float, x5d: float, iters: int = 8) -> float:
    """Solve eq. (26) for x13r: psi_r = atan2(2 (x1 x13 + x3 x5), 1 - 2 (x5^2 + x13^2)),
    x1 = sqrt(1 - x3^2 - x5^2 - x13^2) >= 0 (Newton with a numerical derivative, starting from the
    untilted solution sin(psi_r / 2) scaled into the unit ball). Radians in, quaternion component out."""
    s = math.sqrt(max(1.0 - x3d * x3d - x5d * x5d, 1e-12))
    psi_r = math.atan2(math.sin(psi_r), math.cos(psi_r))

    def yaw(z: float) -> float:
        x1 = math.sqrt(max(s * s - z * z, 0.0))
        return math.atan2(2.0 * (x1 * z + x3d * x5d), 1.0 - 2.0 * (x5d * x5d + z * z))

    z = s * math.sin(psi_r / 2.0)
    lim = s * (1.0 - 1e-9)
    for _ in range(iters):
        f = math.atan2(math.sin(yaw(z) - psi_r), math.cos(yaw(z) - psi_r))
        if abs(f) < 1e-12:
            break
        dz = 1e-7
        z2 = min(max(z + dz, -lim), lim)
        d = (math.atan2(math.sin(yaw(z2) - psi_r), math.cos(yaw(z2) - psi_r)) - f) / (
            z2 - z if z2 != z else dz
        )
        if d == 0.0 or not math.isfinite(d):
            break
        z = min(max(z - f / d, -lim), lim)
    return z


def b22(xq: np.ndarray) -> np.ndarray:
    """d/dt [x3, x5, x13] = B22 [p, q, r] (eq. 11, standard quaternion kinematics), xq = [x1, x3, x5, x13]."""
    x1, x3, x5, x13 = xq
    return 0.5 * np.array([[x1, -x13, x5], [x13, x1, -x3], [-x5, x3, x1]])


class DesiredQuaternionEstimator:
    """Estimator of the desired-quaternion dynamics x_d_dot = f5 + B23 x_Omega (eqs. 29-34), truncated at
    N = 0 (constant D0 (3) and C0 (3x3); our choice, the paper leaves N free):
        x_d_hat_dot = D0_hat + C0_hat x_Omega + alpha1 x_d_tilde + alpha2 sign(x_d_tilde)     (30), (31)
        D0_hat_dot = gamma1 (x_d_tilde + z5),  C0_hat_dot = gamma2 (x_d_tilde x_Omega^T + z5 x_Omega_d^T)
          (32)
    C0_hat is kept within ||C0_hat||_F <= c_max so that B22 - C0_hat stays invertible near hover."""

    def __init__(self, alpha1: float, alpha2: float, gamma1: float, gamma2: float, c_max: float = 0.2):
        self.alpha1, self.alpha2 = float(alpha1), float(alpha2)
        self.gamma1, self.gamma2, self.c_max = float(gamma1), float(gamma2), float(c_max)
        self.reset()

    def reset(self, xd: np.ndarray | None = None) -> None:
        self.xd_hat = np.zeros(3) if xd is None else np.array(xd, dtype=float)
        self.d0 = np.zeros(3)
        self.c0 = np.zeros((3, 3))
        self.started = xd is not None

    def f_hat(self, x_omega: np.ndarray) -> np.ndarray:
        """Estimate of x_d_dot: f5_hat + B23_hat x_Omega (no injection term)."""
        return self.d0 + self.c0 @ x_omega

    def step(
        self,
        h: float,
        xd: np.ndarray,
        x_omega: np.ndarray,
        z5: np.ndarray,
        x_omega_d: np.ndarray,
        adapt: bool,
    ):
        if not self.started:
            self.reset(xd)
        xt = xd - self.xd_hat
        self.xd_hat = self.xd_hat + h * (self.f_hat(x_omega) + self.alpha1 * xt + self.alpha2 * np.sign(xt))
        if adapt:
            self.d0 = self.d0 + h * self.gamma1 * (xt + z5)
            c0 = self.c0 + h * self.gamma2 * (np.outer(xt, x_omega) + np.outer(z5, x_omega_d))
            n = np.linalg.norm(c0)
            self.c0 = c0 if n <= self.c_max else c0 * (self.c_max / n)
        return xt
