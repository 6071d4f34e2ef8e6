"""Quadrotor (multicopter) rigid-body dynamics in unit quaternions, one numba-compiled fixed-step RK4 loop.

Model: seed 004 (Arellano-Muro et al. 2024) eqs. (5)-(8), written in the house frames (DESIGN.md): earth NED,
body FRD about the CG, scalar-first quaternion q (body -> NED). The paper's frames are z-up; the equations
are the same physics:

    p_dot = R(q) v                                      (NED m/s)
    q_dot = 1/2 q (x) [0, Omega]                        eq. (8), renormalised every step
    m (v_dot + Omega x v) = F_prop + F_aero + F_hub + R^T (m g e3 + F_ground + F_ext)   eq. (5)/(7)
    I Omega_dot + Omega x I Omega = T_prop + T_aero + T_gyro + T_ground + T_ext         eq. (5)/(7)

- Rotor i (eq. 6): thrust F_i = kT w_i^2 along body -z (up) at r_i; drag torque -spin_i kQ w_i^2 about body z
  (spin_i = +1 for CW seen from above). T_prop = sum r_i x (0, 0, -F_i) + drag torques; in the paper's plus
  layout that is [d(F4 - F2), d(F3 - F1), c sum (-1)^i F_i] with c = kQ/kT.
- Gyroscopic moment (eq. 6): T_gyro = -Omega x (0, 0, JR sum spin_i w_i) (rotor angular momentum along
  body z).
  The reaction torque of accelerating rotors (JR w_i_dot) is left out, as in the paper.
- Aerodynamics (eq. 6): A_j = -1/2 rho C_j |W_j| W_j per axis, W = [Omega; v] - Omega_air the air-relative
  velocity, Omega_air = [angular wind (body, rad/s); R^T wind_ned]. Hub (H-) force of the rotors in
  translation: F_hub = -k_h (sum w_i) [W_u, W_v, 0] (a blade-flapping/induced-drag term the paper names).
- Motor dynamics: w_i_dot = (w_max clip(c_i, 0, 1) - w_i) / T_m (first order); T_m = 0 -> w_i = set-point.
- Ground (not in the paper): the plane z_NED = z_ground (default 0). Penetration s = z - z_ground > 0 gives a
  normal force N = max(0, k s + c z_dot) upwards at the CG (c = 2 zeta sqrt(k m)), regularised Coulomb
  friction -mu N v_h / sqrt(|v_h|^2 + 0.05^2) on the horizontal earth velocity, a levelling torque
  0.2 m * N * (e3 x R^T e3) and an angular damping -0.05 m * N * Omega (legs and feet, not modelled one
    by one).

Inputs (commands, wind, disturbances) are held over each RK4 call; a wind given as a function of time is
  sampled
at the midpoint of chunks of at most `wind_dt` seconds (0.01 s by default).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numba import njit

from common.frames import euler_to_quat
from vehicle_sim.physics.dynamics import RigidBodyPlant, _rigid_kinematics
from vehicle_sim.physics.dynamics import finite_vector as _finite
from vehicles.multicopter import MulticopterModel, PayloadSpec

NX = 13

# Packed parameters bp (see _pack):
(
    BP_MASS,
    BP_I,
    BP_IINV,
    BP_G,
    BP_RHO,
    BP_KT,
    BP_KQ,
    BP_JR,
    BP_WMAX,
    BP_TM,
    BP_CA,
    BP_CR,
    BP_KH,
    BP_GK,
    BP_GC,
    BP_MU,
    BP_WIND,
    BP_FEXT,
    BP_TEXT,
    BP_ZG,
    BP_LEN,
) = (0, 1, 10, 19, 20, 21, 22, 23, 24, 25, 26, 29, 32, 33, 34, 35, 36, 42, 45, 48, 49)


@njit(cache=True, fastmath=False)
def _deriv(y, c, bp, rp, dy, fout):
    """dy = f(y). y = [p(3) NED, q(4), v(3) body, Omega(3) body, w(n) rotor speeds]. fout: rotor thrusts
    (N)."""
    # long: the compiled right-hand side of the RK4 loop, kept whole for speed (one numba function, no calls)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rigid_kinematics(y, dy)
    u, v, w = y[7], y[8], y[9]
    p, q, r = y[10], y[11], y[12]
    vn, ve, vd = dy[0], dy[1], dy[2]
    mass = bp[BP_MASS]
    kt, kq, wmax, tm = bp[BP_KT], bp[BP_KQ], bp[BP_WMAX], bp[BP_TM]
    # rotors
    fx, fy, fz = 0.0, 0.0, 0.0
    tx, ty, tz = 0.0, 0.0, 0.0
    hr = 0.0
    wsum = 0.0
    n = rp.shape[0]
    for i in range(n):
        wi = y[NX + i]
        if wi < 0.0:
            wi = 0.0
        f = kt * wi * wi
        fout[i] = f
        rx, ry = rp[i, 0], rp[i, 1]
        spin = rp[i, 3]
        # r x (0, 0, -f)
        tx += -ry * f
        ty += rx * f
        fz -= f
        tz += -spin * kq * wi * wi
        hr += spin * wi
        wsum += wi
        ci = c[i]
        if ci < 0.0:
            ci = 0.0
        elif ci > 1.0:
            ci = 1.0
        if tm > 0.0:
            dy[NX + i] = (wmax * ci - y[NX + i]) / tm
        else:
            dy[NX + i] = 0.0
    # gyroscopic: -Omega x (0, 0, JR hr)
    hz = bp[BP_JR] * hr
    tx += -q * hz
    ty += p * hz
    # air-relative velocity (body)
    wn, we, wd = bp[BP_WIND], bp[BP_WIND + 1], bp[BP_WIND + 2]
    wu = u - (r00 * wn + r10 * we + r20 * wd)
    wv = v - (r01 * wn + r11 * we + r21 * wd)
    ww = w - (r02 * wn + r12 * we + r22 * wd)
    wp = p - bp[BP_WIND + 3]
    wq = q - bp[BP_WIND + 4]
    wr = r - bp[BP_WIND + 5]
    hq = 0.5 * bp[BP_RHO]
    fx -= hq * bp[BP_CA] * abs(wu) * wu + bp[BP_KH] * wsum * wu
    fy -= hq * bp[BP_CA + 1] * abs(wv) * wv + bp[BP_KH] * wsum * wv
    fz -= hq * bp[BP_CA + 2] * abs(ww) * ww
    tx -= hq * bp[BP_CR] * abs(wp) * wp
    ty -= hq * bp[BP_CR + 1] * abs(wq) * wq
    tz -= hq * bp[BP_CR + 2] * abs(wr) * wr
    # earth-frame forces: gravity, external, ground
    en = bp[BP_FEXT]
    ee = bp[BP_FEXT + 1]
    ed = bp[BP_FEXT + 2] + mass * bp[BP_G]
    pen = y[2] - bp[BP_ZG]
    if pen > 0.0:
        nf = bp[BP_GK] * pen + bp[BP_GC] * vd
        if nf > 0.0:
            ed -= nf
            vh = math.sqrt(vn * vn + ve * ve + 0.0025)
            en -= bp[BP_MU] * nf * vn / vh
            ee -= bp[BP_MU] * nf * ve / vh
            # levelling torque 0.2 N (e3 x g_b), g_b = R^T e3 = (r20, r21, r22); angular damping
            tx += 0.2 * nf * (-r21) - 0.05 * nf * p
            ty += 0.2 * nf * r20 - 0.05 * nf * q
            tz -= 0.05 * nf * r
    fx += r00 * en + r10 * ee + r20 * ed
    fy += r01 * en + r11 * ee + r21 * ed
    fz += r02 * en + r12 * ee + r22 * ed
    dy[7] = fx / mass - (q * w - r * v)
    dy[8] = fy / mass - (r * u - p * w)
    dy[9] = fz / mass - (p * v - q * u)
    # rotational: I Omega_dot = T - Omega x I Omega
    ib = BP_I
    iwx = bp[ib] * p + bp[ib + 1] * q + bp[ib + 2] * r
    iwy = bp[ib + 3] * p + bp[ib + 4] * q + bp[ib + 5] * r
    iwz = bp[ib + 6] * p + bp[ib + 7] * q + bp[ib + 8] * r
    tx += bp[BP_TEXT] - (q * iwz - r * iwy)
    ty += bp[BP_TEXT + 1] - (r * iwx - p * iwz)
    tz += bp[BP_TEXT + 2] - (p * iwy - q * iwx)
    ii = BP_IINV
    dy[10] = bp[ii] * tx + bp[ii + 1] * ty + bp[ii + 2] * tz
    dy[11] = bp[ii + 3] * tx + bp[ii + 4] * ty + bp[ii + 5] * tz
    dy[12] = bp[ii + 6] * tx + bp[ii + 7] * ty + bp[ii + 8] * tz


@njit(cache=True, fastmath=False)
def _run(y, c, nsteps, dt, bp, rp, fout):
    """Advance y in place by nsteps RK4 steps of dt seconds (inputs held)."""
    n = y.shape[0]
    nr = n - NX
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    yt = np.empty(n)
    for _ in range(nsteps):
        if bp[BP_TM] <= 0.0:
            for i in range(nr):
                ci = min(max(c[i], 0.0), 1.0)
                y[NX + i] = bp[BP_WMAX] * ci
        _deriv(y, c, bp, rp, k1, fout)
        for j in range(n):
            yt[j] = y[j] + 0.5 * dt * k1[j]
        _deriv(yt, c, bp, rp, k2, fout)
        for j in range(n):
            yt[j] = y[j] + 0.5 * dt * k2[j]
        _deriv(yt, c, bp, rp, k3, fout)
        for j in range(n):
            yt[j] = y[j] + dt * k3[j]
        _deriv(yt, c, bp, rp, k4, fout)
        for j in range(n):
            y[j] += dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        nq = math.sqrt(y[3] * y[3] + y[4] * y[4] + y[5] * y[5] + y[6] * y[6])
        for j in range(3, 7):
            y[j] /= nq
        for i in range(nr):
            if y[NX + i] < 0.0:
                y[NX + i] = 0.0


# ---------------------------------------------------------------------------------------------------------
# Wind models: callables t (s) -> 6-vector [wind velocity NED (3, m/s); angular air velocity body FRD (3,
#   rad/s)]

WindFunc = Callable[[float], np.ndarray]


def paper_wind(t: float, scale: float = 1.0) -> np.ndarray:
    """Seed 004 section 5 Omega_air(t), read from the garbled extraction (signs lost; this reading is ours):
    paper components [p, q, r, u, v, w] (its z-up body) =
    [10 cos(0.2t), 10 cos(0.2t - 0.3 pi), 10 cos(0.2t - 0.6 pi), 10 cos(0.2t - 0.9 pi) e^(-0.5 t),
     10 e^(-(t-7)^2/8) - 15 e^(-(t-16)^2/8), 10 e^(-(t-7)^2/8) - 15 e^(-(t-16)^2/8)].
    Mapped to the house frames (y and z flip from z-up to FRD/NED; the linear part read as earth-fixed wind):
    NED wind = [c4, -c5, -c6], angular (FRD) = [c1, -c2, -c3]; times `scale`."""
    c1 = 10.0 * math.cos(0.2 * t)
    c2 = 10.0 * math.cos(0.2 * t - 0.3 * math.pi)
    c3 = 10.0 * math.cos(0.2 * t - 0.6 * math.pi)
    c4 = 10.0 * math.cos(0.2 * t - 0.9 * math.pi) * math.exp(-0.5 * t)
    gust = 10.0 * math.exp(-((t - 7.0) ** 2) / 8.0) - 15.0 * math.exp(-((t - 16.0) ** 2) / 8.0)
    return scale * np.array([c4, -gust, -gust, c1, -c2, -c3])


class ConstantWind:
    """Steady wind: NED velocity (m/s) and optional angular air velocity (body, rad/s)."""

    def __init__(self, ned: np.ndarray | list[float], angular: np.ndarray | list[float] | None = None):
        self._v = np.concatenate(
            [
                _finite(ned, 3, "wind ned"),
                np.zeros(3) if angular is None else _finite(angular, 3, "angular wind"),
            ]
        )

    def __call__(self, t: float) -> np.ndarray:
        return self._v.copy()


class DrydenWind:
    """Dryden-like turbulence on a mean wind, seedable and reproducible: each NED axis is a first-order
    Gauss-Markov process (the first-order Dryden form for the longitudinal gust, MIL-F-8785C),
    x_{k+1} = a x_k + sigma sqrt(1 - a^2) n_k, a = exp(-V dt / L), advanced on a fixed grid of dt seconds.
    sigma (m/s, 3), length_scale L (m, 3), airspeed V (m/s) sets the time constant L / V. Calls must come with
    non-decreasing t (the process is generated forward); an earlier t returns the value at the last grid
      point."""

    def __init__(
        self,
        mean_ned: np.ndarray | list[float] = (0.0, 0.0, 0.0),
        sigma: np.ndarray | list[float] = (1.0, 1.0, 0.5),
        length_scale: np.ndarray | list[float] = (200.0, 200.0, 50.0),
        airspeed: float = 5.0,
        seed: int = 0,
        dt: float = 0.01,
    ) -> None:
        self._mean = _finite(mean_ned, 3, "mean_ned")
        self._sigma = _finite(sigma, 3, "sigma")
        ls = _finite(length_scale, 3, "length_scale")
        if np.any(self._sigma < 0) or np.any(ls <= 0) or not (airspeed > 0) or not (dt > 0):
            raise ValueError("DrydenWind: sigma >= 0, length_scale > 0, airspeed > 0, dt > 0")
        self._a = np.exp(-airspeed * dt / ls)
        self._b = self._sigma * np.sqrt(1.0 - self._a**2)
        self._rng = np.random.default_rng(seed)
        self._x = self._sigma * self._rng.standard_normal(3)
        self._dt = dt
        self._k = 0

    def __call__(self, t: float) -> np.ndarray:
        k = math.floor(t / self._dt + 1e-9)
        while self._k < k:
            self._x = self._a * self._x + self._b * self._rng.standard_normal(3)
            self._k += 1
        return np.concatenate([self._mean + self._x, np.zeros(3)])


# ---------------------------------------------------------------------------------------------------------
# Plant


class MulticopterPlant(RigidBodyPlant):
    """Simulated multicopter: state, inputs, payloads and the compiled integrator.

    State x (13) = [p_n (3, NED m), q (4, scalar-first body FRD -> NED), nu (6, body FRD: u v w m/s,
    p q r rad/s)]; plus the rotor speeds (rad/s, rotor_speeds()). Time t in s. Same method names as
    vehicle_sim.physics.dynamics.Plant where they mean the same thing.
    """

    def __init__(
        self,
        model: MulticopterModel,
        physics_rate_hz: float = 1000.0,
        wind: WindFunc | None = None,
        wind_dt: float = 0.01,
        z_ground: float = 0.0,
    ) -> None:
        if not (math.isfinite(physics_rate_hz) and physics_rate_hz > 0):
            raise ValueError(f"physics_rate_hz must be positive and finite, got {physics_rate_hz!r}")
        if not (math.isfinite(wind_dt) and wind_dt > 0):
            raise ValueError(f"wind_dt must be positive, got {wind_dt!r}")
        self.physics_rate_hz = float(physics_rate_hz)
        self.dt = 1.0 / self.physics_rate_hz
        self.wind_dt = float(wind_dt)
        self._model = model
        self._attached: list[PayloadSpec] = list(model.payloads)
        self._bp = np.zeros(BP_LEN)
        self._bp[BP_ZG] = float(z_ground)
        self._wind: WindFunc | None = wind
        self._load_params()
        self._fout = np.zeros(self.n_rotors)
        self.reset()
        self.state_ok()  # its compiled check loaded (or compiled) now, not in the first tick

    # -- parameters -------------------------------------------------------------------------------------
    def _load_params(self) -> None:
        m = self._model
        bp = self._bp
        mass = self.mass_kg
        inertia = m.inertia_at(mass)
        bp[BP_MASS] = mass
        bp[BP_I : BP_I + 9] = inertia.reshape(9)
        bp[BP_IINV : BP_IINV + 9] = np.linalg.inv(inertia).reshape(9)
        bp[BP_G], bp[BP_RHO] = m.g, m.rho_kg_m3
        bp[BP_KT], bp[BP_KQ], bp[BP_JR] = m.thrust_coeff, m.drag_coeff, m.rotor_inertia
        bp[BP_WMAX], bp[BP_TM] = m.omega_max, m.motor_time_constant_s
        bp[BP_CA : BP_CA + 3] = m.drag_area
        bp[BP_CR : BP_CR + 3] = m.rot_drag_coeff
        bp[BP_KH] = m.hub_force_coeff
        bp[BP_GK] = m.ground_stiffness
        bp[BP_GC] = 2.0 * m.ground_damping_ratio * math.sqrt(m.ground_stiffness * mass)
        bp[BP_MU] = m.friction_mu
        rp = np.zeros((m.n_rotors, 4))
        for i, r in enumerate(m.rotors):
            rp[i, :3] = r.position
            rp[i, 3] = r.spin
        self._rp = rp
        self.n_rotors = m.n_rotors

    @property
    def model(self) -> MulticopterModel:
        return self._model

    @property
    def vehicle(self) -> MulticopterModel:
        return self._model

    @property
    def mass_kg(self) -> float:
        """Current total mass: vehicle plus attached payloads (kg)."""
        return self._model.mass_kg + sum(p.mass_kg for p in self._attached)

    @property
    def inertia(self) -> np.ndarray:
        return self._bp[BP_I : BP_I + 9].reshape(3, 3).copy()

    def attached_payloads(self) -> list[PayloadSpec]:
        return list(self._attached)

    def release_payload(self, name: str | None = None) -> PayloadSpec:
        """Drop the next payload (file order) or the one called `name`; mass (and inertia, if the file
        says so)
        change at once, state kept. ValueError, state unchanged, when no such payload is attached."""
        if not self._attached:
            raise ValueError("release_payload: no payload left to release")
        if name is None:
            idx = 0
        else:
            names = [p.name for p in self._attached]
            if name not in names:
                raise ValueError(f"release_payload: payload {name!r} not attached; attached: {names}")
            idx = names.index(name)
        p = self._attached.pop(idx)
        self._load_params()
        return p

    def set_vehicle(self, model: MulticopterModel) -> None:
        """Swap the description (keeps state, time and attached payload names that exist in the new model)."""
        if model.n_rotors != self.n_rotors:
            raise ValueError(f"set_vehicle: rotor count must stay {self.n_rotors}, got {model.n_rotors}")
        names = {p.name for p in self._attached}
        self._model = model
        self._attached = [p for p in model.payloads if p.name in names]
        self._load_params()

    # -- state (t, x, set_state, thruster_commands: RigidBodyPlant) -------------------------------------
    def reset(
        self,
        eta0: np.ndarray | None = None,
        nu0: np.ndarray | None = None,
        t0: float = 0.0,
        hover: bool = False,
    ) -> None:
        """eta0 (6: x y z NED m, phi theta psi rad ZYX), nu0 (6, body); rotors at rest, or spinning at the
        hover speed of the current mass (and commanded to it) when hover=True; t = t0."""
        eta = np.zeros(6) if eta0 is None else _finite(eta0, 6, "eta0")
        nu = np.zeros(6) if nu0 is None else _finite(nu0, 6, "nu0")
        y = np.zeros(NX + self.n_rotors)
        y[0:3] = eta[:3]
        y[3:7] = euler_to_quat(*eta[3:])
        y[7:13] = nu
        self._c = np.zeros(self.n_rotors)
        if hover:
            self._c[:] = self.hover_command()
            y[NX:] = self._c * self._model.omega_max
        self._y = y
        self._steps = 0
        self._t0 = float(t0)
        self._update_wind(self.t)

    def settle_on_ground(self) -> None:
        """Put the CG at its static rest on the ground (penetration m g / k of the contact spring), level and
        still, so a start on the ground has no drop transient."""
        self._y[2] = self._bp[BP_ZG] + self.mass_kg * self._model.g / self._model.ground_stiffness
        self._y[7:13] = 0.0

    def hover_command(self, mass_kg: float | None = None) -> float:
        """Normalised command that holds mass_kg (default: current mass) with equal rotor thrusts."""
        m = self.mass_kg if mass_kg is None else float(mass_kg)
        f = m * self._model.g / self.n_rotors
        return math.sqrt(f / self._model.thrust_coeff) / self._model.omega_max

    # -- inputs -----------------------------------------------------------------------------------------
    def set_thruster_commands(self, c: np.ndarray) -> None:
        """Normalised rotor commands (n; RawCommand / 8191): clipped to [-1, 1], and values < 0 stop the
        rotor (motors do not reverse). NaN/inf or a wrong length raise ValueError, commands unchanged."""
        self._c = np.clip(_finite(c, self.n_rotors, "rotor commands"), -1.0, 1.0)

    def set_wind(self, wind: WindFunc | np.ndarray | list[float] | None) -> None:
        """Wind: None (calm), a 3-vector NED (m/s) or 6-vector [NED m/s, angular body rad/s], or a callable
        t -> 6-vector (paper_wind, DrydenWind, ...)."""
        if wind is None or callable(wind):
            self._wind = wind
        else:
            arr = np.asarray(wind, dtype=float).reshape(-1)
            self._wind = ConstantWind(arr[:3], arr[3:] if arr.size == 6 else None)
        self._update_wind(self.t)

    def set_environment(
        self, force_ext_ned: np.ndarray | None = None, torque_ext_body: np.ndarray | None = None
    ) -> None:
        """External disturbance force (NED, N) and torque (body, N m); None leaves a value as is."""
        if force_ext_ned is not None:
            self._bp[BP_FEXT : BP_FEXT + 3] = _finite(force_ext_ned, 3, "force_ext_ned")
        if torque_ext_body is not None:
            self._bp[BP_TEXT : BP_TEXT + 3] = _finite(torque_ext_body, 3, "torque_ext_body")

    def wind_now(self) -> np.ndarray:
        """Wind in use (6: NED m/s, angular body rad/s)."""
        return self._bp[BP_WIND : BP_WIND + 6].copy()

    def _update_wind(self, t: float) -> None:
        if self._wind is None:
            self._bp[BP_WIND : BP_WIND + 6] = 0.0
            return
        wv = np.asarray(self._wind(t), dtype=float).reshape(-1)
        if wv.shape != (6,) or not np.all(np.isfinite(wv)):
            raise ValueError(f"wind function must return 6 finite values, got {wv}")
        self._bp[BP_WIND : BP_WIND + 6] = wv

    # -- integration ------------------------------------------------------------------------------------
    def advance(self, duration_s: float) -> None:
        """Integrate round(duration_s * rate) RK4 substeps with commands held (ZOH); a time-varying wind is
        re-sampled every wind_dt seconds (at the chunk midpoint)."""
        if not (math.isfinite(duration_s) and duration_s >= 0):
            raise ValueError(f"duration_s must be finite and >= 0, got {duration_s!r}")
        n = round(duration_s * self.physics_rate_hz)
        chunk = n if self._wind is None else max(1, round(self.wind_dt * self.physics_rate_hz))
        while n > 0:
            k = min(n, chunk)
            if self._wind is not None:
                self._update_wind(self.t + 0.5 * k * self.dt)
            _run(self._y, self._c, k, self.dt, self._bp, self._rp, self._fout)
            self._steps += k
            n -= k

    def _eval(self) -> np.ndarray:
        dy = np.zeros_like(self._y)
        _deriv(self._y, self._c, self._bp, self._rp, dy, self._fout)
        return dy

    # -- outputs (eta, nu, quaternion, rotation, nu_dot: RigidBodyPlant) --------------------------------
    def velocity_ned(self) -> np.ndarray:
        return self.rotation() @ self._y[7:10]

    def specific_force_body(self) -> np.ndarray:
        """Accelerometer at the CG (FRD, m/s^2): a - g, a = v_dot + Omega x v; hovering [0, 0, -g]."""
        nd = self.nu_dot()
        v, w = self._y[7:10], self._y[10:13]
        g_b = self.rotation().T @ np.array([0.0, 0.0, self._model.g])
        return nd[:3] + np.cross(w, v) - g_b

    def rotor_speeds(self) -> np.ndarray:
        """Rotor speeds (rad/s, >= 0): what the ESCs report as rpm * 2 pi / 60."""
        return self._y[NX:].copy()

    def rotor_rpm(self) -> np.ndarray:
        """Rotor speeds in rpm (>= 0): the esc.Status rpm of each ESC."""
        return self._y[NX:] * (60.0 / (2.0 * math.pi))

    def thruster_states(self) -> np.ndarray:
        """Rotor speeds normalised by omega_max (the lagged command), like Plant.thruster_states."""
        return self._y[NX:] / self._model.omega_max

    def thruster_forces(self) -> np.ndarray:
        """Rotor thrusts (N) at the current state."""
        self._eval()
        return self._fout.copy()

    def tau_thrusters(self) -> np.ndarray:
        """[X Y Z K M N] of the rotors alone (thrust and drag torques, body FRD, N / N m)."""
        a = self._model.mixer_matrix() @ self.thruster_forces()
        return np.array([0.0, 0.0, -a[0], a[1], a[2], a[3]])

    def on_ground(self) -> bool:
        """True while the CG is at or below the ground plane (in contact)."""
        return bool(self._y[2] >= self._bp[BP_ZG])

    def kinetic_energy(self) -> float:
        """1/2 m v'v + 1/2 Omega' I Omega (J), rotors excluded."""
        v, w = self._y[7:10], self._y[10:13]
        return 0.5 * self.mass_kg * float(v @ v) + 0.5 * float(w @ self.inertia @ w)
