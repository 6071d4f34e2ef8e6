"""`quad_pid`: baseline cascaded PID for a multicopter (the comparison for `stsmc`).

Cascade (house frames: earth NED, body FRD; Lee, Leok and McClamroch 2010 for the attitude error):
    position (NED): a_cmd = p_r_ddot + Kp (p_r - p) + Kd (v_r - v) + Ki int(p_r - p) dt   (integral on z
      and xy,
                    only while |e| < (0.3, 0.3, 1.0) m, and while the mixer is not saturated)
    force:          F = m (a_cmd - g e3),  thrust T = -F . b3 (b3 = R e3, body z in NED), T >= 0
    attitude:       b3_d = -F / |F| (tilt limited to QP_TILT), heading psi_r -> R_d;
                    e_R = 1/2 vee(R_d^T R - R^T R_d), w_d = -Katt e_R  (rad/s, limited)
    rates:          tau = I (Kw (w_d - w) + Kwi int(w_d - w) dt) + w x I w                 (N m, body FRD)
tau = [0, 0, -T, K, M, N]. m is the QP_MASS parameter (default: the vehicle's take-off mass, payloads
  included);
the z integral absorbs a mass error (slowly: that is what stsmc's estimator is for).
Default gains: position wn 1.5 rad/s (xy) and 2 rad/s (z), zeta 1, Ki = 0.1 wn^3; attitude 6 / 3 rad/s
  per rad;
rates 20 / 8 1/s, Kwi 5 / 2 1/s^2; tuned on quad-x with vehicle_sim.physics.multicopter
(tests/autopilot/control/test_stsmc.py).
Sample time h = 0.004 s.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.control.base import Controller
from autopilot.types import ParamSpec, Reference
from common.frames import rot_nb

E3 = np.array([0.0, 0.0, 1.0])
IMAX_POS = 3.0  # m/s^2, clamp of the position-integral contribution
IMAX_RATE = 5.0  # rad/s^2, clamp of the rate-integral contribution
IZONE = np.array([0.3, 0.3, 1.0])  # m: errors are integrated only inside this zone


def _vee(m: np.ndarray) -> np.ndarray:
    return np.array([m[2, 1], m[0, 2], m[1, 0]])


class QuadPIDController(Controller):
    """Cascaded PID for a vehicles.multicopter.MulticopterModel (mass_kg, inertia, g; payloads)."""

    name = "quad_pid"

    def __init__(self, vehicle, h: float = 0.004) -> None:
        super().__init__()
        self.h = float(h)
        self.g = float(getattr(vehicle, "g", 9.81))
        self.vehicle = vehicle
        m_to = float(getattr(vehicle, "total_mass_kg", vehicle.mass_kg))
        self.inertia = np.asarray(vehicle.inertia, dtype=float).reshape(3, 3)
        self.m_file = float(vehicle.mass_kg)
        self._add_params(
            [
                ParamSpec("QP_MASS", m_to, 0.01, 1000.0, "kg", "mass used by the force law"),
                ParamSpec("QP_WN_XY", 1.5, 0.1, 10.0, "rad/s", "position bandwidth xy"),
                ParamSpec("QP_WN_Z", 2.0, 0.1, 10.0, "rad/s", "position bandwidth z"),
                ParamSpec("QP_ZETA", 1.0, 0.3, 3.0, "", "position damping ratio"),
                ParamSpec("QP_KI_F", 0.1, 0.0, 2.0, "", "Ki = QP_KI_F wn^3"),
                ParamSpec("QP_KATT_XY", 6.0, 0.1, 50.0, "1/s", "attitude gain roll/pitch"),
                ParamSpec("QP_KATT_Z", 3.0, 0.1, 50.0, "1/s", "attitude gain yaw"),
                ParamSpec("QP_KW_XY", 20.0, 0.1, 200.0, "1/s", "rate gain roll/pitch"),
                ParamSpec("QP_KW_Z", 8.0, 0.1, 200.0, "1/s", "rate gain yaw"),
                ParamSpec("QP_KWI_XY", 5.0, 0.0, 200.0, "1/s^2", "rate integral roll/pitch"),
                ParamSpec("QP_KWI_Z", 2.0, 0.0, 200.0, "1/s^2", "rate integral yaw"),
                ParamSpec("QP_TILT", 0.6, 0.05, 1.2, "rad", "max tilt"),
            ]
        )
        self.reset()

    def reset(self) -> None:
        self.int_pos = np.zeros(3)
        self.int_rate = np.zeros(3)
        self.tau = np.zeros(6)
        self.t_last: float | None = None
        self.err = np.zeros(4)
        self.saturated = False

    def notify_saturation(self, scale: float) -> None:
        self.saturated = bool(scale < 1.0 - 1e-9)

    def _inertia_now(self) -> np.ndarray:
        if getattr(self.vehicle, "inertia_scales_with_mass", False):
            return self.inertia * (self._values["QP_MASS"] / self.m_file)
        return self.inertia

    def update(self, t: float, eta: np.ndarray, nu: np.ndarray, ref: Reference) -> np.ndarray:
        eta, nu = self._checked_state(t, eta, nu, ref)
        if self._in_hold(t):
            return self.tau.copy()
        dt = self._elapsed(t)
        v = self._values
        r = rot_nb(eta[3], eta[4], eta[5])
        vel = r @ nu[:3]
        w = nu[3:]
        wn = np.array([v["QP_WN_XY"], v["QP_WN_XY"], v["QP_WN_Z"]])
        kp, kd, ki = wn**2, 2.0 * v["QP_ZETA"] * wn, v["QP_KI_F"] * wn**3
        ep = ref.eta_r[:3] - eta[:3]
        ev = ref.eta_r_dot[:3] - vel
        if dt > 0 and not self.saturated:
            lim = IMAX_POS / np.maximum(ki, 1e-9)
            ep_i = np.where(np.abs(ep) <= IZONE, ep, 0.0)  # no wind-up on large set-point steps
            self.int_pos = np.clip(self.int_pos + ep_i * dt, -lim, lim)
        a_cmd = ref.eta_r_ddot[:3] + kp * ep + kd * ev + ki * self.int_pos
        f = v["QP_MASS"] * (a_cmd - self.g * E3)
        # tilt limit: keep the vertical part, shrink the horizontal one
        fz_up = max(-f[2], 0.1 * v["QP_MASS"] * self.g)
        fh = f[:2]
        hmax = fz_up * math.tan(v["QP_TILT"])
        nh = float(np.linalg.norm(fh))
        if nh > hmax:
            fh = fh * (hmax / nh)
        f = np.array([fh[0], fh[1], -fz_up])
        b3 = r[:, 2]
        thrust = max(float(-f @ b3), 0.0)
        b3d = -f / np.linalg.norm(f)
        psi = ref.eta_r[5]
        c = np.array([math.cos(psi), math.sin(psi), 0.0])
        b2d = np.cross(b3d, c)
        b2d /= np.linalg.norm(b2d)
        b1d = np.cross(b2d, b3d)
        rd = np.column_stack([b1d, b2d, b3d])
        e_r = 0.5 * _vee(rd.T @ r - r.T @ rd)
        katt = np.array([v["QP_KATT_XY"], v["QP_KATT_XY"], v["QP_KATT_Z"]])
        w_d = np.clip(-katt * e_r, -4.0, 4.0)
        ew = w_d - w
        kwi = np.array([v["QP_KWI_XY"], v["QP_KWI_XY"], v["QP_KWI_Z"]])
        if dt > 0:
            lim = IMAX_RATE / np.maximum(kwi, 1e-9)
            self.int_rate = np.clip(self.int_rate + ew * dt, -lim, lim)
        kw = np.array([v["QP_KW_XY"], v["QP_KW_XY"], v["QP_KW_Z"]])
        inertia = self._inertia_now()
        mom = inertia @ (kw * ew + kwi * self.int_rate) + np.cross(w, inertia @ w)
        self.tau = np.array([0.0, 0.0, -thrust, mom[0], mom[1], mom[2]])
        self.t_last = float(t)
        dpsi = math.atan2(math.sin(psi - eta[5]), math.cos(psi - eta[5]))
        self.err = np.array([ep[0], ep[1], ep[2], dpsi])
        return self.tau.copy()

    def telemetry(self) -> dict[str, float]:
        return {
            "qp_ex": float(self.err[0]),
            "qp_ey": float(self.err[1]),
            "qp_ez": float(self.err[2]),
            "qp_epsi": float(self.err[3]),
            "qp_iz": float(self.int_pos[2]),
            "qp_thrust": float(-self.tau[2]),
            "qp_sat": 1.0 if self.saturated else 0.0,
        }
