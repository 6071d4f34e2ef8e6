"""The seed-004 controller (autopilot.control.stsmc): equations on hand-computed cases, then the in-process
seed-004 delivery (hil.papers.seed004) in calm air and in the paper's wind. The closed-loop runs are shared
(module fixtures), ~1-3 s each."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from autopilot.allocation.quad_mixer import QuadMixer
from autopilot.control.quad_pid import QuadPIDController
from autopilot.control.registry import make_controller
from autopilot.control.stsmc import C1TC1, STSMCController
from autopilot.control.stsmc_parts import SuperTwistingMassEstimator, b22, hinf_riccati, x13_from_yaw
from autopilot.types import Reference
from common.frames import euler_to_quat
from hil.papers.seed004 import RELEASE_TIMES, delivery_reference, run_delivery
from vehicle_sim.physics.multicopter import MulticopterPlant, paper_wind
from vehicles.multicopter import load_multicopter

QUAD = load_multicopter("quad-x")
G = 9.81


def hover_ref(z: float = -5.0, psi: float = 0.0) -> Reference:
    return Reference(np.array([0.0, 0.0, z, 0.0, 0.0, psi]))


# -- H-infinity parts -----------------------------------------------------------------------------------


def test_riccati_19_reproduces_the_papers_p1():
    c = STSMCController(QUAD)
    assert c.p1 == pytest.approx(np.array([[2.3853, 0.1143], [0.1143, 0.3723]]), abs=1e-3)


def test_riccati_25_solution_satisfies_the_equation_and_small_kappa_is_refused():
    c = STSMCController(QUAD)
    p, k = c.p21, c.get_param("STS_KAPPA21")
    a = np.zeros((4, 4))
    a[0, 2] = a[1, 3] = 1.0
    a[2, 0] = a[3, 1] = -4.0
    a[2, 2] = a[3, 3] = -3.0
    b = np.zeros((4, 2))
    b[2, 0] = b[3, 1] = 1.0
    q = np.diag([1.1, 1.1, 0.1, 0.1])
    res = p @ ((1 - k**-2) * b @ b.T) @ p - p @ a - a.T @ p - q
    assert np.abs(res).max() < 1e-8
    assert np.linalg.eigvalsh(p).min() > 0
    with pytest.raises(ValueError, match="kappa"):
        c.set_param("STS_KAPPA21", 0.1961)  # the paper's value: no solution with C21 = [I 0]
    assert c.get_param("STS_KAPPA21") == pytest.approx(0.35)
    with pytest.raises(ValueError):
        hinf_riccati(a[:2, :2], b[2:, :1], b[2:, :1], C1TC1, 1.0)


# -- altitude law (15) and the estimator (16) ----------------------------------------------------------


@pytest.mark.parametrize("phi", [0.0, 0.3])
def test_altitude_law_15_by_hand(phi):
    """Level or rolled, 0.4 m below the reference, sinking at 0.2 m/s: U = g + K1 zeta1 + B^T P1 zeta1,
    u1 = m_hat U / R33 with R33 = cos(phi); tau_Z = -u1."""
    c = STSMCController(QUAD)
    eta = np.array([0.0, 0.0, -4.6, phi, 0.0, 0.0])
    w_body = 0.2 * np.array([0.0, math.sin(phi), math.cos(phi)])  # 0.2 m/s down in NED
    tau = c.update(0.0, eta, np.concatenate([w_body, np.zeros(3)]), hover_ref(-5.0))
    z1, z2 = 0.4, 0.2  # x7r - x7 (up), x7r_dot - x8
    p1 = c.p1
    u = G + 9 * z1 + 6 * z2 + (p1[1, 0] * z1 + p1[1, 1] * z2)
    assert -tau[2] == pytest.approx(2.45 * u / math.cos(phi), rel=1e-9)


def test_mass_estimator_signs_converge_and_absorb_a_disturbance():
    """The altitude channel alone (READINGS.md): x8_dot = R33 u1/m - g + w8 under law (15) and (16).
    Calm: m_hat reaches 9.46 kg from 2.45 kg (within 5 % in < 3 s). With w8 = +0.5 m/s^2 it settles at
    m (1 - w8 / g)."""

    def run(w8: float) -> tuple[float, float]:
        est = SuperTwistingMassEstimator(2.45, 2.5, 8.0, 30.0, 0.5, 20.0)
        m, h, x7, x8, t_in = 9.46, 0.001, 0.0, 0.0, math.inf
        for k in range(8000):
            z1, z2 = 0.0 - x7, 0.0 - x8
            u = G + 9 * z1 + 6 * z2 + 0.1143 * z1 + 0.3723 * z2
            u1 = est.m_hat * u
            est.step(h, x8, u1, u, adapt=True)
            x8 += h * (u1 / m - G + w8)
            x7 += h * x8
            if abs(est.m_hat - m) / m > 0.05:
                t_in = math.inf
            elif t_in == math.inf:
                t_in = k * h
        return est.m_hat, t_in

    m_calm, t_calm = run(0.0)
    assert m_calm == pytest.approx(9.46, rel=0.01) and t_calm < 3.0
    m_wind, _ = run(0.5)
    assert m_wind == pytest.approx(9.46 * (1 - 0.5 / G), rel=0.01)


def test_mass_estimate_is_clamped_with_a_status_message():
    c = STSMCController(QUAD)
    c.set_param("STS_MMIN", 2.0)
    c.set_param("STS_M0", 2.1)
    c.reset()
    eta = np.array([0.0, 0.0, -5.0, 0, 0, 0])
    for k in range(50):  # accelerating upwards at 5 m/s^2 on hover thrust (U > 0): m_hat is driven down
        c.update(k * c.h, eta, np.array([0, 0, -0.02 * k, 0, 0, 0]), hover_ref())
    assert c.m_hat == pytest.approx(2.0)
    msgs = c.pop_status()
    assert len(msgs) == 1 and "clamped" in msgs[0]
    assert c.pop_status() == []


def test_mass_bounds_must_stay_ordered():
    c = STSMCController(QUAD)
    with pytest.raises(ValueError, match="STS_MMIN"):
        c.set_param("STS_MMIN", c.get_param("STS_MMAX") + 1)


# -- attitude block ------------------------------------------------------------------------------------


@pytest.mark.parametrize("psi", [0.0, 0.7, -2.5, 3.1])
def test_x13_from_yaw_solves_26(psi):
    for x3d, x5d in ((0.0, 0.0), (0.08, -0.05)):
        z = x13_from_yaw(psi, x3d, x5d)
        x1 = math.sqrt(1 - x3d**2 - x5d**2 - z**2)
        got = math.atan2(2 * (x1 * z + x3d * x5d), 1 - 2 * (x5d**2 + z**2))
        assert math.atan2(math.sin(got - psi), math.cos(got - psi)) == pytest.approx(0.0, abs=1e-9)
    assert x13_from_yaw(psi, 0.0, 0.0) == pytest.approx(math.sin(psi / 2), abs=1e-9)


def test_b22_is_the_quaternion_kinematics():
    q = euler_to_quat(0.2, -0.1, 0.5)
    w = np.array([0.3, -0.2, 0.4])
    dt = 1e-7
    qw = np.concatenate([[-(q[1:] @ w) / 2], 0.5 * (q[0] * w + np.cross(q[1:], w))])
    assert b22(q) @ w == pytest.approx(qw[1:], abs=1e-12)
    assert dt > 0


def _steps(c, eta, nu, ref, n=3):
    tau = None
    for k in range(n):
        tau = c.update(k * c.h, eta, nu, ref)
    return tau


def test_signs_in_house_frames():
    """At the reference: thrust = m_hat g, no moment. North of the reference: nose up (M > 0, tilting back).
    Yaw reference to the right (psi_r > 0): N > 0. East of the reference: roll left (K < 0)."""
    c = STSMCController(QUAD)
    tau = c.update(0.0, np.array([0, 0, -5.0, 0, 0, 0]), np.zeros(6), hover_ref())
    assert tau == pytest.approx([0, 0, -2.45 * G, 0, 0, 0], abs=1e-9)
    c.reset()
    assert _steps(c, np.array([0.5, 0, -5.0, 0, 0, 0]), np.zeros(6), hover_ref())[4] > 0
    c.reset()
    assert _steps(c, np.array([0, 0.5, -5.0, 0, 0, 0]), np.zeros(6), hover_ref())[3] < 0
    c.reset()
    assert _steps(c, np.array([0, 0, -5.0, 0, 0, 0]), np.zeros(6), hover_ref(psi=0.3))[5] > 0


def test_bad_input_raises_and_leaves_the_state_alone():
    a, b = STSMCController(QUAD), STSMCController(QUAD)
    eta, nu = np.array([0.1, 0.0, -4.9, 0, 0, 0]), np.zeros(6)
    a.update(0.0, eta, nu, hover_ref())
    b.update(0.0, eta, nu, hover_ref())
    for bad in ([np.nan, 0, 0, 0, 0, 0], [0.0] * 5):
        with pytest.raises(ValueError):
            a.update(a.h, bad, nu, hover_ref())
    with pytest.raises(ValueError):
        a.update(a.h, eta, nu, Reference(np.array([0, 0, np.inf, 0, 0, 0])))
    assert a.update(a.h, eta, nu, hover_ref()) == pytest.approx(b.update(b.h, eta, nu, hover_ref()))
    with pytest.raises(ValueError):
        a.set_param("STS_GAMMA", -1.0)


def test_registry_builds_both_quad_controllers():
    assert isinstance(make_controller("stsmc", QUAD), STSMCController)
    assert isinstance(make_controller("quad_pid", QUAD), QuadPIDController)


def test_mixer_keeps_thrust_and_gives_up_yaw_first():
    mix = QuadMixer(QUAD)
    f, s = mix.thrusts(np.array([0, 0, -40.0, 0.5, -0.3, 0.02]))
    assert s == 1.0 and f.sum() == pytest.approx(40.0)
    assert QUAD.mixer_matrix() @ f == pytest.approx([40.0, 0.5, -0.3, 0.02])
    f, s = mix.thrusts(np.array([0, 0, -40.0, 0.0, 0.0, 5.0]))  # far beyond the yaw authority
    assert s < 1.0 and f.sum() == pytest.approx(40.0) and np.all(f >= 0)
    with pytest.raises(ValueError):
        mix.thrusts(np.array([0, 0, np.nan, 0, 0, 0]))


def test_quad_pid_takes_off_and_holds_a_point():
    c = QuadPIDController(QUAD)
    c.set_param("QP_MASS", 2.45)
    plant = MulticopterPlant(QUAD)
    for _ in range(3):
        plant.release_payload()
    plant.reset()
    mix = QuadMixer(QUAD)
    ref = Reference(np.array([1.0, -1.0, -3.0, 0.0, 0.0, 0.5]))
    for k in range(int(8.0 / c.h)):
        plant.set_thruster_commands(mix.commands(c.update(k * c.h, plant.eta(), plant.nu(), ref)))
        plant.advance(c.h)
    assert plant.eta()[:3] == pytest.approx([1.0, -1.0, -3.0], abs=0.05)
    assert plant.eta()[5] == pytest.approx(0.5, abs=0.02)


# -- the seed-004 delivery in-process ------------------------------------------------------------------

WINDOWS = [
    (RELEASE_TIMES[0] + 2, RELEASE_TIMES[1] - 0.01),
    (RELEASE_TIMES[1] + 2, RELEASE_TIMES[2] - 0.01),
    (RELEASE_TIMES[2] + 2, 24.0),
]


def _run(wind=None, **params):
    c = STSMCController(QUAD)
    for k, v in params.items():
        c.set_param(k, v)
    return run_delivery(c, QUAD, wind=wind)


@pytest.fixture(scope="module")
def calm_adaptive():
    return _run(STS_M0=9.46)


@pytest.fixture(scope="module")
def calm_fixed():
    return _run(STS_M0=9.46, STS_ADAPT=0)


@pytest.fixture(scope="module")
def wind_plain():
    return _run(paper_wind)


@pytest.fixture(scope="module")
def wind_fixed():
    return _run(paper_wind, STS_DIST=1)


def test_reference_passes_the_checkpoints():
    for t, cp in (
        (4.0, (0, 0, -5)),
        (8.0, (1, 0, -5)),
        (12.0, (1, 1, -5)),
        (16.0, (0, 1, -5)),
        (20.0, (0, 0, -5)),
    ):
        assert delivery_reference(t).eta_r[:3] == pytest.approx(cp, abs=1e-12)


def test_calm_mass_estimate_within_5_percent_within_2_s_of_each_release(calm_adaptive):
    times = calm_adaptive.convergence_times(0.05)
    assert all(t < 2.0 for t in times), times
    assert calm_adaptive.max_mass_error(WINDOWS) < 0.05


def test_adaptive_tracking_beats_adaptation_off(calm_adaptive, calm_fixed):
    a, f = calm_adaptive.rmse(), calm_fixed.rmse()
    assert a["z"] < 0.5 * f["z"]
    assert math.hypot(a["x"], a["y"]) < math.hypot(f["x"], f["y"])
    assert np.all(np.abs(calm_adaptive.eta[:, 3:5]) < 0.3)  # no attitude excursion


def test_paper_wind_biases_the_plain_estimate_like_m_times_1_minus_w8_over_g(wind_plain):
    """The lumped estimator absorbs w8: in the 15-18 s downdraft the estimate is > 10 % off, and close to
    m (1 - w8 / g) instead."""
    sel = (wind_plain.t >= WINDOWS[1][0]) & (wind_plain.t <= WINDOWS[1][1])
    m, mh, w8 = wind_plain.m_true[sel], wind_plain.m_hat[sel], wind_plain.w8_true[sel]
    assert np.max(np.abs(mh - m) / m) > 0.10
    biased = m * (1 - w8 / G)
    assert np.max(np.abs(mh - biased) / m) < 0.5 * np.max(np.abs(mh - m) / m)


def test_disturbance_estimate_keeps_the_mass_within_5_percent_in_the_paper_wind(wind_plain, wind_fixed):
    """Beyond the paper: the release-referenced disturbance observer (STS_DIST = 1) brings the worst mass
    error in the paper's wind from 18 % (plain (16)) to < 5 %, converging within 2 s of each release."""
    plain, fixed = wind_plain.max_mass_error(WINDOWS), wind_fixed.max_mass_error(WINDOWS)
    assert plain > 0.15
    assert fixed < 0.05, fixed
    assert all(t < 2.0 for t in wind_fixed.convergence_times(0.05)), wind_fixed.convergence_times(0.05)
    # the observer's w8_hat follows the true vertical aerodynamic acceleration in the downdraft
    sel = (wind_fixed.t > 15.0) & (wind_fixed.t < 17.5)
    assert np.max(np.abs(wind_fixed.w8_hat[sel] - wind_fixed.w8_true[sel])) < 0.25


def test_release_observer_identifies_the_new_mass_under_a_steady_disturbance():
    """Altitude channel alone (z up, x8_dot = phi / m + w8 - g): hover at 7.96 kg under w8 = -1.5 m/s^2,
    release to 4.50 kg. Plain (16) would settle at m (1 - w8/g) = 5.19 kg; the observer identifies 4.50."""
    from autopilot.control.stsmc_parts import ReleaseReferencedDisturbanceObserver, SuperTwistingMassEstimator

    h, g, w8 = 0.004, 9.81, -1.5
    est = SuperTwistingMassEstimator(2.45, 2.5, 8.0, 30.0, 1.0, 15.0, g)
    dob = ReleaseReferencedDisturbanceObserver(h, 0.0, m_min=1.0, m_max=15.0)
    m, x8, z = 7.96, 0.0, 0.0
    for k in range(int(16.0 / h)):
        t = k * h
        if abs(t - 10.0) < h / 2:
            m = 4.50
            dob.release()
        w8_now = w8 if t >= 4.0 else 0.0  # calm take-off, then the steady downdraft
        u_cmd = g - dob.w8_hat + 9.0 * (0.0 - z) + 6.0 * (0.0 - x8)
        phi = est.m_hat * u_cmd
        est.step(h, x8, phi, u_cmd, True, dob.w8_hat)
        dob.step(x8, phi, g, est.m_hat)
        x8 += h * (phi / m + w8_now - g)
        z += h * x8
        if abs(t - 9.9) < h / 2:
            assert dob.mode == "tracking" and dob.mass_ref == pytest.approx(7.96, rel=0.01)
            assert est.m_hat == pytest.approx(7.96, rel=0.02) and dob.w8_hat == pytest.approx(w8, abs=0.05)
    assert dob.identified and dob.identified[-1] == pytest.approx(4.50, rel=0.01)
    assert est.m_hat == pytest.approx(4.50, rel=0.02)


@pytest.mark.parametrize(
    ("label", "psi0_deg", "psi_deg"),
    [
        ("ramp through +-180", 90.0, lambda t: 90.0 + 180.0 * min(max((t - 4.0) / 6.0, 0.0), 1.0)),
        ("U-turn", 0.0, lambda t: 0.0 if t < 4.0 else 179.0),
    ],
)
def test_yaw_reference_crossing_180_deg_neither_tumbles_nor_turns_the_long_way(label, psi0_deg, psi_deg):
    """quad-ap's report: a yaw reference wrapping from +180 to -180 deg made stsmc tumble (roll 91 deg). The
    controller now keeps the quaternion continuous, picks the root of (26) nearest the current attitude and
    works in a yaw frame re-centred near the yaw (the vector-part error loses its yaw gain at 180 deg)."""
    c = STSMCController(QUAD)
    plant = MulticopterPlant(QUAD)
    for _ in range(3):
        plant.release_payload()
    plant.reset(eta0=[0, 0, -5, 0, 0, math.radians(psi0_deg)], hover=True)
    mix = QuadMixer(QUAD)
    worst_tilt, worst_yaw = 0.0, 0.0
    for k in range(int(12.0 / c.h)):
        t = k * c.h
        psi_r = math.atan2(math.sin(math.radians(psi_deg(t))), math.cos(math.radians(psi_deg(t))))
        ref = Reference(np.array([0.0, 0.0, -5.0, 0.0, 0.0, psi_r]))
        plant.set_thruster_commands(mix.commands(c.update(t, plant.eta(), plant.nu(), ref)))
        c.rotor_momentum = mix.rotor_momentum()
        plant.advance(c.h)
        e = plant.eta()
        worst_tilt = max(worst_tilt, abs(e[3]), abs(e[4]))
        if label.startswith("ramp") and t > 5.0:
            worst_yaw = max(worst_yaw, abs(math.atan2(math.sin(psi_r - e[5]), math.cos(psi_r - e[5]))))
    assert worst_tilt < math.radians(10.0)  # it used to tumble
    assert worst_yaw < math.radians(15.0)  # no 180 deg excursion (measured 6 deg lag on the 30 deg/s ramp)
    assert abs(math.atan2(math.sin(psi_r - plant.eta()[5]), math.cos(psi_r - plant.eta()[5]))) < math.radians(
        3
    )
    assert plant.eta()[:3] == pytest.approx([0.0, 0.0, -5.0], abs=0.1)


def _trapezoid_leg_reference(t: float) -> Reference:
    """Climb to CP0 (5 m) as delivery_reference, then from t = 6 s a 1 m leg north with a trapezoidal
    velocity (1.5 m/s^2 steps, 0.5 m/s cruise): the acceleration steps a mission's AirGuidance flies."""
    r = delivery_reference(min(t, 5.0))
    a_max, v_max, s = 1.5, 0.5, t - 6.0
    ta = v_max / a_max
    tc = 1.0 / v_max - ta
    if s <= 0.0:
        x, v, a = 0.0, 0.0, 0.0
    elif s < ta:
        x, v, a = 0.5 * a_max * s * s, a_max * s, a_max
    elif s < ta + tc:
        x, v, a = 0.5 * a_max * ta * ta + v_max * (s - ta), v_max, 0.0
    elif s < 2 * ta + tc:
        u = s - ta - tc
        x, v, a = 0.5 * a_max * ta * ta + v_max * (tc + u) - 0.5 * a_max * u * u, v_max - a_max * u, -a_max
    else:
        x, v, a = 1.0, 0.0, 0.0
    eta, d1, d2 = r.eta_r.copy(), r.eta_r_dot.copy(), r.eta_r_ddot.copy()
    eta[0], d1[0], d2[0] = x, v, a
    return Reference(eta, d1, d2)


@pytest.mark.parametrize(("span", "steady"), [(8.0, False), (1.0, True)])
def test_theta6_projection_keeps_the_rate_loop_out_of_a_limit_cycle_on_acceleration_steps(span, steady):
    """The HIL finding of issue 6 in-process: with theta6 allowed 9x its nominal (the old bound) a leg with
    1.5 m/s^2 acceleration steps drives (38) to the bound and the pitch loop into a limit cycle (measured
    24 deg std); the default projection (STS_TH6SPAN = 1: 0..2x nominal) holds the hover after the leg
    (0.3 deg std, on the waypoint within 3 cm)."""
    c = STSMCController(QUAD, disturbance_estimate=True)
    c.set_param("STS_TH6SPAN", span)
    log = run_delivery(c, QUAD, duration_s=12.0, releases=(), reference=_trapezoid_leg_reference)
    hold = (log.t > 9.0) & (log.t < 12.0)
    pitch_std_deg = math.degrees(float(np.std(log.eta[hold, 4])))
    x_err = float(np.max(np.abs(log.eta[hold, 0] - 1.0)))
    nom = c.theta6_nominal(c.m_hat)
    assert np.all(np.abs(c.theta6 - nom) <= span * np.abs(nom) + 1e-6)
    if steady:
        assert pitch_std_deg < 1.0 and x_err < 0.1, (pitch_std_deg, x_err)
    else:
        assert pitch_std_deg > 5.0, pitch_std_deg


def test_mass_estimator_redoes_its_prediction_with_the_thrust_that_acted():
    """thrust_acted equal to the previous call's commanded thrust changes nothing; a lower acted thrust is
    seen as such (x8_hat predicted lower, so the same measurement reads as more lift than expected)."""
    a = SuperTwistingMassEstimator(5.0, 2.5, 8.0, 30.0, 1.0, 20.0)
    b = SuperTwistingMassEstimator(5.0, 2.5, 8.0, 30.0, 1.0, 20.0)
    thrusts = [49.0, 50.0, 51.0, 49.5, 50.5]
    for k, f in enumerate(thrusts):
        a.step(0.004, 0.001 * k, f, 9.8, True)
        b.step(0.004, 0.001 * k, f, 9.8, True, thrust_acted=thrusts[k - 1] if k else None)
    assert (a.x8_hat, a.m_hat, a.eps1) == pytest.approx((b.x8_hat, b.m_hat, b.eps1), abs=1e-12)
    d = SuperTwistingMassEstimator(5.0, 2.5, 8.0, 30.0, 1.0, 20.0)
    e = SuperTwistingMassEstimator(5.0, 2.5, 8.0, 30.0, 1.0, 20.0)
    for est, acted in ((d, None), (e, 45.0)):
        est.step(0.004, 0.0, 50.0, 9.8, True)
        est.step(0.004, 0.0, 50.0, 9.8, True, thrust_acted=acted)
    assert e.eps1 > d.eps1


def test_acting_thrust_lags_each_rotor_and_dips_on_a_differential_step():
    """The per-rotor model of the thrust that acted: steady [6, 6, 6, 6] N -> 24 N; a differential step to
    [10, 10, 2, 2] (same sum) dips the summed thrust (w^2 of lagged rotor speeds) and recovers within 0.1 s;
    nothing told -> None (the observer falls back to the lagged u1)."""
    c = STSMCController(QUAD, disturbance_estimate=True)
    c._r33_prev = 1.0
    assert c._acting_thrust() is None
    for _ in range(50):
        c.rotor_thrusts = np.full(4, 6.0)
        steady = c._acting_thrust()
    assert steady == pytest.approx(24.0, rel=1e-6)
    seq = []
    for _ in range(25):
        c.rotor_thrusts = np.array([10.0, 10.0, 2.0, 2.0])
        seq.append(c._acting_thrust())
    assert min(seq) < 23.5 and seq[-1] == pytest.approx(24.0, abs=0.1)


def test_mass_bounds_come_from_the_airframe_not_the_payload_list():
    """STS_MMAX = max thrust / g (quad-x: 4 x 50 N / 9.81 = 20.4 kg), the same with the payload list emptied:
    the law is not told the load (seed 004 calls it unknown)."""
    m = load_multicopter("quad-x")
    c = STSMCController(m)
    assert np.isclose(c.get_param("STS_MMAX"), m.max_rotor_thrust_n * m.n_rotors / m.g)
    assert np.isclose(c.get_param("STS_MMAX"), 200.0 / 9.81, rtol=1e-3)
    bare = STSMCController(dataclasses.replace(m, payloads=[]))
    assert bare.get_param("STS_MMAX") == c.get_param("STS_MMAX")
    assert bare.get_param("STS_MMIN") == c.get_param("STS_MMIN") == 0.5 * m.mass_kg
