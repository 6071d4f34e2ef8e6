"""Cross-check of DTACController on a reference plant written here from seed 000's equations, not vehicle_sim.

The plant is seed 000 (1)-(2) in the form the paper takes from Fossen: eta_dot = J(eta) nu and
M nu_dot + C(nu) nu + D(nu) nu + g(eta) = tau, with a diagonal M (seed-uuv's body (85)+(87) plus its added
mass), C(nu) the Coriolis matrix of a diagonal M, linear plus quadratic diagonal damping, and the restoring
vector of a neutrally buoyant body with its CG below CO. The 10 kg sample of section 7 arrives as a point mass
at (0.6, 0, 0.25) m: its weight and moment about CO, and the inertia of (86) (diagonal, as the paper writes
it). The control is held between samples (zero-order hold) and the plant is integrated by RK4 at h/20, as
section 7.1 couples the law to an ODE solver. The controller sees the true state (no noise) and runs with the
case-study gains (90), h = 0.2 s, M_lo of (85), U_i = 0.

The figures the response is checked against are computed here, not by any simulator:
- statics: after the transient the thrust carries the sample, Delta tau_M = +m g x_p = +58.86 N m (the
  weight's moment about CO is r_p x (0, 0, m g) = (0, -m g x_p, 0)) and, on average, Delta tau_Z = -m g;
- kinematics: the error peak lies between the open-loop drift until the first sample after the event (the law
  cannot act before it measures) and the drift over that time plus two samples;
- a one-DOF loop written from the law's fallback form (READINGS.md: tau = -(1/h) M_lo (w + s) - p_hat) on a
  one-DOF plant, and its linearised poles: the first second after the event, the pitch settling time and the
  heave oscillation (M_z / M_lo,z = 3.3 puts a complex pole pair outside the unit circle).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control.dtac import DTACController
from autopilot.types import Reference

G = 9.81
M_BODY = np.array([80.0, 80.0, 80.0, 6.25, 11.25, 10.0])  # (85) + (87): the body with the 20 kg equipment
M_ADDED = np.array([38.0, 42.0, 110.0, 4.5, 6.6, 6.0])  # seed-uuv's added mass (its vehicle file's choice)
D_LIN = np.array([60.0, 80.0, 100.0, 10.0, 15.0, 12.0])
D_QUAD = np.array([300.0, 400.0, 450.0, 20.0, 30.0, 25.0])
ZG_W = 0.0775 * 80.0 * G  # CG 7.75 cm below CO, W = B = 80 kgf (neutral)
SAMPLE_KG, SAMPLE_R = 10.0, np.array([0.6, 0.0, 0.25])
SAMPLE_M = np.array([10.0, 10.0, 10.0, 0.625, 4.225, 3.6])  # (86) = 10 kg (y^2+z^2, x^2+z^2, x^2+y^2)
SAMPLE_MA = np.array([6.3, 15.4, 0.115, 0.115, 0.261, 0.276])  # (88)


def _rot(phi: float, th: float, psi: float) -> np.ndarray:
    """Body -> NED rotation, ZYX Euler (written here, not taken from common.frames)."""
    cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(
        [
            [cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
            [sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf],
            [-st, ct * sf, ct * cf],
        ]
    )


def _eta_dot(eta: np.ndarray, nu: np.ndarray) -> np.ndarray:
    phi, th = eta[3], eta[4]
    t = np.array(
        [
            [1.0, math.sin(phi) * math.tan(th), math.cos(phi) * math.tan(th)],
            [0.0, math.cos(phi), -math.sin(phi)],
            [0.0, math.sin(phi) / math.cos(th), math.cos(phi) / math.cos(th)],
        ]
    )
    return np.concatenate([_rot(*eta[3:]) @ nu[:3], t @ nu[3:]])


def _nu_dot(eta, nu, tau, loaded: bool) -> np.ndarray:
    m = M_BODY + M_ADDED + ((SAMPLE_M + SAMPLE_MA) if loaded else 0.0)
    v, w = nu[:3], nu[3:]
    mv, mw = m[:3] * v, m[3:] * w
    coriolis = np.concatenate([np.cross(w, mv), np.cross(w, mw) + np.cross(v, mv)])  # C(nu) nu, diagonal M
    damping = D_LIN * nu + D_QUAD * np.abs(nu) * nu
    phi, th = eta[3], eta[4]
    g = np.array([0, 0, 0, ZG_W * math.cos(th) * math.sin(phi), ZG_W * math.sin(th), 0.0])
    ext = np.zeros(6)
    if loaded:  # the sample's weight (NED down) in the body frame and its moment about CO
        f = _rot(*eta[3:]).T @ np.array([0.0, 0.0, SAMPLE_KG * G])
        ext = np.concatenate([f, np.cross(SAMPLE_R, f)])
    return (tau + ext + coriolis - damping - g) / m


def _run(h: float, t_event: float, t_end: float, sub: int = 20):
    ctl = DTACController(None, h=h)  # vehicle None: the case study's gains and M_lo
    eta = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    nu = np.zeros(6)
    ref = Reference(eta.copy())
    dt = h / sub
    ts, es, taus = [], [], []
    n = 0
    while n * h < t_end - 1e-9:
        t = n * h
        tau = ctl.update(t, eta, nu, ref)
        for k in range(sub):
            tk = t + k * dt
            loaded = tk + 0.5 * dt >= t_event

            def f(x, tau=tau, loaded=loaded):
                return np.concatenate([_eta_dot(x[:6], x[6:]), _nu_dot(x[:6], x[6:], tau, loaded)])

            x = np.concatenate([eta, nu])
            k1 = f(x)
            k2 = f(x + 0.5 * dt * k1)
            k3 = f(x + 0.5 * dt * k2)
            k4 = f(x + dt * k3)
            x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            eta, nu = x[:6], x[6:]
            ts.append(tk + dt)
            es.append(eta - ref.eta_r)
            taus.append(tau)
        n += 1
    return ctl, np.array(ts), np.array(es), np.array(taus)


def _scalar_loop(m, m_lo, d_lin, d_quad, k_restore, force, h=0.2, kp=5.0, t_event=10.03, t_end=12.0, sub=200):
    """One DOF, written from the law's fallback form (READINGS.md: tau = -(1/h) M_lo (w + s) - p_hat, U_i = 0)
    with the prediction (19): w = v + Kp e, s = Kp (e_n+1 - e) = Kp h v, p_hat = M_lo (v_n - v_n-1)/h -
    tau_n-1; plant m v' = tau + F - d_lin v - d_quad |v| v - k_restore e, Euler-integrated at h/sub. Returns
    (t, e) at the fine steps."""
    e = v = tau_prev = 0.0
    v_prev = None
    dt = h / sub
    ts, es = [], []
    for n in range(round(t_end / h)):
        p_hat = 0.0 if v_prev is None else m_lo * (v - v_prev) / h - tau_prev
        tau = -(m_lo / h) * ((v + kp * e) + kp * h * v) - p_hat
        v_prev, tau_prev = v, tau
        for k in range(sub):
            t = n * h + k * dt
            f = force if t + 0.5 * dt >= t_event else 0.0
            acc = (tau + f - d_lin * v - d_quad * abs(v) * v - k_restore * e) / m
            e, v = e + v * dt + 0.5 * acc * dt * dt, v + acc * dt
            ts.append(t + dt)
            es.append(e)
    return np.array(ts), np.array(es)


def _fallback_poles(m, m_lo, d_lin, k_restore, h=0.2, kp=5.0):
    """|poles| of the same loop linearised (exact zero-order-hold step of m v' = tau - d v - k e), state
    (e, v, v_n-1, tau_n-1)."""
    a = np.array([[0.0, 1.0], [-k_restore / m, -d_lin / m]])
    # exact ZOH by the series of exp([[A h, B h], [0, 0]]), 30 terms: plenty at |A h| < 1
    z = np.zeros((3, 3))
    z[:2, :2], z[:2, 2] = a * h, np.array([0.0, h / m])
    ex, term = np.eye(3), np.eye(3)
    for k in range(1, 30):
        term = term @ z / k
        ex = ex + term
    ad, bd = ex[:2, :2], ex[:2, 2]
    gain = np.array([-(m_lo / h) * kp, -(m_lo / h) * (1 + h * kp) - m_lo / h, m_lo / h, 1.0])
    t = np.zeros((4, 4))
    t[:2, :2] = ad
    t[:2, :] += np.outer(bd, gain)
    t[2, 1] = 1.0
    t[3, :] = gain
    return np.abs(np.linalg.eigvals(t))


M_TOTAL = M_BODY + M_ADDED + SAMPLE_M + SAMPLE_MA  # after the pick-up


@pytest.fixture(scope="module")
def pickup():
    return _run(h=0.2, t_event=10.03, t_end=40.0)


def test_reference_plant_holds_at_rest_before_the_event(pickup):
    _ctl, t, e, tau = pickup
    before = t < 10.0
    assert np.abs(e[before]).max() < 1e-9 and np.abs(tau[before]).max() < 1e-6


def test_pitch_carries_the_sample_and_settles(pickup):
    """Statics: the pitch thrust change equals the weight's moment about CO, m g x_p = 58.86 N m, within 1 %
    (at < 1 mrad residual attitude the weight's direction changes by < 0.1 %). Settling: the linearised
    pitch loop's slowest pole is 0.877 per sample (computed here), so 0.1 rad decays below 1 mrad within
    ln(0.01)/ln(0.877) = 35 samples = 7 s: checked from 8 s after the event."""
    _ctl, t, e, tau = pickup
    assert _fallback_poles(M_TOTAL[4], 10.0, D_LIN[4], ZG_W).max() == pytest.approx(0.877, abs=0.005)
    d = tau[t > 18.03].mean(axis=0) - tau[t < 10.0].mean(axis=0)
    assert d[4] == pytest.approx(SAMPLE_KG * G * SAMPLE_R[0], rel=0.01)
    assert np.abs(e[t > 18.03, 3:]).max() < 1e-3


def test_first_second_matches_the_scalar_loop(pickup):
    """The 6-DOF controller on the 6-DOF plant against the one-DOF loop written above from the law's fallback
    form, for the first 1.2 s after the event (before the cross-couplings matter): heave within 1 mm of the
    scalar loop's, pitch within 10 mrad (the scalar loop's restoring moment is linear); peaks within 5 % and
    10 %. Both peaks lie between 1/2 a delta^2 (the drift until the first sample after the event, 0.17 s:
    the law cannot act before it measures) and 1/2 a (delta + 2h)^2, a = F / M_total."""
    _ctl, t, e, _tau = pickup
    w = (t >= 10.0) & (t <= 11.2)
    cases = ((2, SAMPLE_KG * G, 1e-3, 0.05), (4, -SAMPLE_KG * G * SAMPLE_R[0], 0.01, 0.10))
    for dof, force, tol, ptol in cases:
        ts, es = _scalar_loop(M_TOTAL[dof], (60.0, 10.0)[dof // 4], D_LIN[dof], D_QUAD[dof],
                              ZG_W if dof == 4 else 0.0, force, t_end=11.4)  # fmt: skip
        ref = np.interp(t[w], ts, es)
        assert np.abs(e[w, dof] - ref).max() < tol, dof
        peak = np.abs(e[w, dof]).max()
        assert peak == pytest.approx(np.abs(ref).max(), rel=ptol), dof
        a = abs(force) / M_TOTAL[dof]
        assert 0.5 * a * 0.17**2 <= peak <= 0.5 * a * (0.17 + 0.4) ** 2, dof


def test_heave_oscillates_where_the_linear_loop_is_unstable(pickup):
    """Heave: M_z / M_lo,z = 200 / 60 = 3.3 with seed-uuv's added mass; the linearised fallback loop then has
    a complex pole pair outside the unit circle (computed here: |z| > 1; at 1.5 it is 0.63), so the heave
    error does not settle: an oscillation of a few mm to cm, bounded by the quadratic damping. On average the
    thrust still carries the weight (98.1 N within 3 % over the last 20 s)."""
    _ctl, t, e, tau = pickup
    assert _fallback_poles(M_TOTAL[2], 60.0, D_LIN[2], 0.0).max() > 1.0
    assert _fallback_poles(1.5 * 60.0, 60.0, D_LIN[2], 0.0).max() < 0.7
    late = t > 20.0
    assert np.abs(e[late, 2]).max() > 3e-3
    assert np.abs(e[late, 2]).max() < 0.05
    assert tau[late, 2].mean() - tau[t < 10.0, 2].mean() == pytest.approx(-SAMPLE_KG * G, rel=0.03)


def test_the_fallback_is_taken_after_the_event(pickup):
    """With h Kp = h K*_v = I every sample after the event takes the fallback (72) and the U_i stay at 0
    (READINGS.md), on this plant too (before it the vehicle rests exactly on the reference: disc = 0)."""
    ctl, _t, _e, _tau = pickup
    assert ctl.n_fallback >= ctl.n_steps - 51 and np.abs(ctl.u).max() < 1e-12  # round-off only
