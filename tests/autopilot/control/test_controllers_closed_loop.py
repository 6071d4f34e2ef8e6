"""Short in-process closed loops of the seeds' controllers with vehicle_sim.physics.dynamics.Plant (true
state, or
with Gaussian measurement noise): dtac on seed-uuv (a payload pick-up), backstepping on auv-6dof (sine path
with a constant disturbance), l1 and ansf on ac-rov (depth ramp 0 -> 0.8 m in 40 s and a buoyancy change)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from autopilot.allocation.thrusters import ThrustAllocator
from autopilot.control.ansf import ANSFController
from autopilot.control.backstepping import BacksteppingController
from autopilot.control.dtac import DTACController
from autopilot.control.l1 import L1Controller
from autopilot.types import Reference
from common.frames import wrap_angle
from vehicle_sim.physics.dynamics import Plant
from vehicles.model import load_vehicle


def _run(ctl, veh, duration, ref_fn, eta0, events=(), noise=None, seed=0):
    """Closed loop at the controller's own h; returns (t (N,), error eta - eta_r (N, 6)) after each step."""
    plant = Plant(veh)
    plant.reset(eta0)
    alloc = ThrustAllocator(veh)
    rng = np.random.default_rng(seed)
    h, t = ctl.h, 0.0
    ts, errs = [], []
    pending = sorted(events, key=lambda e: e[0])
    while t < duration - 1e-9:
        while pending and t >= pending[0][0] - 1e-9:
            pending.pop(0)[1](plant)
        eta, nu = plant.eta(), plant.nu()
        if noise is not None:
            eta = eta + rng.normal(0.0, 1.0, 6) * noise[0]
            nu = nu + rng.normal(0.0, 1.0, 6) * noise[1]
        tau = ctl.update(t, eta, nu, ref_fn(t))
        f, s = alloc.allocate_with_scale(tau)
        ctl.notify_saturation(s)
        plant.set_thruster_commands(alloc.commands(f))
        plant.advance(h)
        t += h
        e = plant.eta() - ref_fn(t).eta_r
        e[3:] = wrap_angle(e[3:])
        ts.append(t)
        errs.append(e)
    return np.array(ts), np.array(errs)


# ------------------------------------------------------------------------------------------------ dtac
def _cruise(t):
    """North at 0.25 m/s (seed 000's cruise), smooth start over 4 s, 1 m deep, heading north."""
    v = 0.25
    if t < 4.0:
        x, xd, xdd = v * t * t / 8.0, v * t / 4.0, v / 4.0
    else:
        x, xd, xdd = v * 2.0 + v * (t - 4.0), v, 0.0
    return Reference([x, 0, 1.0, 0, 0, 0], [xd, 0, 0, 0, 0, 0], [xdd, 0, 0, 0, 0, 0])


@pytest.fixture(scope="module")
def uuv_ideal():
    """seed-uuv with the paper's ideal thrusters (seed 000 section 2 treats thruster dynamics as
    parasitic)."""
    v = load_vehicle("seed-uuv")
    return v.copy(thrusters=[replace(t, time_constant_s=0.0, rate_limit_per_s=1e9) for t in v.thrusters])


def _pick_up(plant):  # 10 kgf sample at A' (seed 000 section 7)
    plant.set_vehicle(plant.vehicle.copy(mass_kg=plant.vehicle.mass_kg + 10.0))


@pytest.mark.parametrize("grad", [0.0, 1.0])
def test_dtac_case_study_pick_up(uuv_ideal, grad):
    """Case-study gains, U_i = 0. Measured (true state): errors 0.3 mm before the pick-up at t = 20 s, 33 mm
    during the 5 s after it, 15 mm after; the fallback (72) is taken on every step (dt_fbrate = 1), so U_i
    stay 0 with the paper's gradient and move only with DT_GRAD = 1."""
    c = DTACController(uuv_ideal)
    c.set_param("DT_GRAD", grad)
    t, e = _run(c, uuv_ideal, 40.0, _cruise, np.array([0, 0, 1.0, 0, 0, 0]), [(20.0, _pick_up)])
    ae = np.abs(e)
    assert ae[(t > 5) & (t < 20), :3].max() < 0.005
    assert ae[(t > 20) & (t < 25), :3].max() < 0.06
    assert ae[t > 25, :3].max() < 0.03 and ae[t > 25, 3:].max() < 0.01
    assert c.telemetry()["dt_fbrate"] == 1.0
    if grad == 0.0:
        assert c.telemetry()["Unorm"] < 1e-12  # a_n = 0 up to rounding
    else:
        assert c.telemetry()["Unorm"] > 1e-3


def test_dtac_with_noise_and_real_branch(uuv_ideal):
    """h = 0.1 s (Kp, Kv of the case study; (67)-(69) hold): the real root (46) is used and the U_i adapt.
    Noise 2 cm / 0.002 rad on eta and 1 cm/s / 0.001 rad/s on nu. Measured: max error ~5 cm after the
    start."""
    c = DTACController(uuv_ideal, h=0.1)
    noise = (
        np.array([0.02, 0.02, 0.02, 0.002, 0.002, 0.002]),
        np.array([0.01, 0.01, 0.01, 1e-3, 1e-3, 1e-3]),
    )
    t, e = _run(c, uuv_ideal, 30.0, _cruise, np.array([0, 0, 1.0, 0, 0, 0]), noise=noise)
    assert np.abs(e[t > 5, :3]).max() < 0.12
    assert c.telemetry()["dt_fbrate"] < 0.5
    assert c.telemetry()["Unorm"] > 0.0
    assert c.u_norms().max() <= c.get_param("DT_UMAX")


# ------------------------------------------------------------------------------------------------ backsteppin
def _sine(t, speed=1.0, length=111.0, amp=3.65):
    """Seed 003 path: two periods of a sine (7.3 m peak to peak) over 111 m north, constant 2 m depth, heading
    tangent to the path; speed ramps up over 10 s."""
    k = 2 * np.pi * 2 / length
    if t < 10.0:
        x, xd, xdd = speed * t * t / 20.0, speed * t / 10.0, speed / 10.0
    else:
        x, xd, xdd = speed * (t - 5.0), speed, 0.0
    y = amp * np.sin(k * x)
    yd = amp * k * np.cos(k * x) * xd
    ydd = -amp * k * k * np.sin(k * x) * xd**2 + amp * k * np.cos(k * x) * xdd
    psi = float(np.arctan2(yd, xd)) if xd > 1e-9 else float(np.arctan(amp * k))
    den = xd * xd + yd * yd
    psid = (xd * ydd - yd * xdd) / den if den > 1e-12 else 0.0
    return Reference([x, y, 2.0, 0, 0, psi], [xd, yd, 0, 0, 0, psid], [xdd, ydd, 0, 0, 0, 0])


def test_backstepping_sine_path_with_disturbance():
    """auv-6dof, 30 s of the sine path with a constant body disturbance. Measured: position error < 1 cm after
    the start-up, the observer's d_hat within 1 % of the disturbance."""
    veh = load_vehicle("auv-6dof")
    c = BacksteppingController(veh)
    dist = np.array([1.0, -1.5, 0.8, 0.02, 0.3, -0.2])

    def push(plant):
        plant.set_environment(tau_dist_body=dist)

    t, e = _run(c, veh, 30.0, _sine, np.array([0, 0, 2.0, 0, 0, _sine(0.0).eta_r[5]]), [(0.0, push)])
    assert np.abs(e[t > 10, :3]).max() < 0.05
    assert np.abs(e[t > 10, 3:]).max() < 0.02
    np.testing.assert_allclose(c.d_hat, dist, atol=0.05 * np.abs(dist).max())


# ------------------------------------------------------------------------------------------------ l1 / ansf
def _depth_ramp(t):
    z, zd = (0.8 * t / 40.0, 0.02) if t < 40.0 else (0.8, 0.0)
    return Reference([0, 0, z, 0, 0, 0], [0, 0, zd, 0, 0, 0])


def _more_buoyancy(plant):  # seed 002's buoyancy change, +0.2 N
    v = plant.vehicle
    plant.set_vehicle(v.copy(volume_m3=v.volume_m3 + 0.2 / (v.rho_kg_m3 * v.g)))


def test_l1_depth_and_buoyancy_change():
    """ac-rov, Table 2 gains, estimates from 0, piecewise-constant law. Measured: 13 cm lag behind the ramp
    (no ramp feed-forward in (30)), 0.2 mm error at 60 s; sigma_hat_z -> W - B = -0.95 N; +0.2 N of buoyancy
    at 60 s gives a 54 mm peak and is back within 1 mm by 80 s with sigma_hat_z = -1.15 N."""
    veh = load_vehicle("ac-rov")
    c = L1Controller(veh)
    t, e = _run(c, veh, 100.0, _depth_ramp, np.zeros(6), [(60.0, _more_buoyancy)])
    assert abs(e[np.searchsorted(t, 59.9), 2]) < 0.005
    assert c.sigma[0] == pytest.approx(veh.weight_n - veh.buoyancy_n - 0.2, abs=0.02)
    assert np.abs(e[t > 85, 2]).max() < 0.005
    assert np.abs(e[:, 4]).max() < 0.02  # pitch held at 0 throughout


def test_ansf_depth_converges_with_routh_stable_gains():
    """ac-rov, Table 1 initial values and gains except K_D = 2 (Table 1's K_D = 0.05 breaks K_D K_P > K_I, see
    test_ansf.py). The run starts at z = 0, half out of the water (vehicle_sim.physics.surface): the vehicle
    first
    drops to 0.3 m (W - B/2 = 14 N down, the thrusters give 2 N) and the adaptation recovers. Measured depth
    error at 20/40/60/80/100 s: -299, 101, -45, 2, 3 mm; max 7 mm after 80 s, 2.6 mm after 100 s (without the
    surface the vehicle flew 0.18 m out of the water first: 25, -36, 1, -1 mm; K_D = 0.5: a slow creep;
    Table 1's 0.05: a +-0.2 m limit cycle)."""
    veh = load_vehicle("ac-rov")
    c = ANSFController(veh)
    c.set_param("ANSF_KD_Z", 2.0)
    c.set_param("ANSF_KD_M", 2.0)
    t, e = _run(c, veh, 110.0, _depth_ramp, np.zeros(6))
    assert np.abs(e[t > 80, 2]).max() < 0.01 and np.abs(e[t > 100, 2]).max() < 0.005
    assert np.abs(e[:, 4]).max() < 0.05
