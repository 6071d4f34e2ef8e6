"""Seed-004 delivery, in-process: the quaternion quadrotor plant (vehicle_sim.physics.multicopter) flown by a
multicopter controller (autopilot.control.stsmc or quad_pid) through the mixer, no processes, no sockets.

Scenario (seed 004 section 5, Tables 1-2; release times of shared/seeds/READINGS.md): take-off from the ground
at (0, 0, 0) to CP0 (0, 0, 5) by t = 4 s, then CP1 (1, 0, 5), CP2 (1, 1, 5), CP3 (0, 1, 5), CP4 (0, 0, 5)
  every
4 s (minimum-jerk legs, known derivatives), hold to 24 s. Paper coordinates are z-up: NED = (x, y, -z).
Loads released at t = 8 s (m1, 9.46 -> 7.96 kg), 13 s (m2, -> 4.50 kg) and 18 s (m3, -> 2.45 kg).
Wind: None (calm) or vehicle_sim.physics.multicopter.paper_wind.

Runs take ~1-2 s of CPU each (controller in Python at 250 Hz, plant in numba at 1 kHz).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from autopilot.allocation.quad_mixer import QuadMixer
from autopilot.control.base import Controller
from autopilot.control.quad_pid import QuadPIDController
from autopilot.control.stsmc import STSMCController
from autopilot.types import Reference
from hil.analysis.plots import DOC_DPI, pyplot, save_figure
from vehicle_sim.physics.multicopter import MulticopterPlant, paper_wind
from vehicles.multicopter import MulticopterModel, load_multicopter

CHECKPOINTS_PAPER = [(0.0, 0.0, 5.0), (1.0, 0.0, 5.0), (1.0, 1.0, 5.0), (0.0, 1.0, 5.0), (0.0, 0.0, 5.0)]
RELEASE_TIMES = (8.0, 13.0, 18.0)


def min_jerk(p0: np.ndarray, p1: np.ndarray, t: float, t0: float, dur: float):
    """Minimum-jerk leg p0 -> p1 over [t0, t0 + dur]: position, velocity, acceleration at t."""
    tau = min(max((t - t0) / dur, 0.0), 1.0)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / dur
    dds = (60 * tau - 180 * tau**2 + 120 * tau**3) / dur**2
    d = p1 - p0
    return p0 + s * d, ds * d, dds * d


def delivery_reference(
    t: float,
    leg_s: float = 4.0,
    psi_r: float = 0.0,
    checkpoints: list[tuple[float, float, float]] | None = None,
) -> Reference:
    """Reference (NED) of the seed-004 delivery at time t (s): from the ground at the origin through the
    checkpoints (paper z-up (x, y, z) m; default CHECKPOINTS_PAPER), one minimum-jerk leg of leg_s each."""
    cps = CHECKPOINTS_PAPER if checkpoints is None else checkpoints
    pts = [np.zeros(3)] + [np.array([x, y, -z]) for x, y, z in cps]
    k = min(int(t // leg_s), len(pts) - 2)
    p, v, a = min_jerk(pts[k], pts[k + 1], t, k * leg_s, leg_s)
    eta_r = np.array([p[0], p[1], p[2], 0.0, 0.0, psi_r])
    return Reference(eta_r, np.concatenate([v, np.zeros(3)]), np.concatenate([a, np.zeros(3)]))


@dataclass
class RunLog:
    """Time series of one run (rows per control step)."""

    t: np.ndarray
    eta: np.ndarray  # (n, 6)
    eta_r: np.ndarray  # (n, 6)
    m_true: np.ndarray
    m_hat: np.ndarray
    w8_true: np.ndarray  # vertical aerodynamic acceleration (m/s^2, up)
    w8_hat: np.ndarray
    telemetry: list[dict[str, float]] = field(default_factory=list)

    def rmse(self, t_from: float = 0.0) -> dict[str, float]:
        """RMS tracking error (m, rad) in x, y, z and psi for t >= t_from."""
        sel = self.t >= t_from
        e = self.eta_r[sel] - self.eta[sel]
        e[:, 5] = np.arctan2(np.sin(e[:, 5]), np.cos(e[:, 5]))
        r = np.sqrt(np.mean(e**2, axis=0))
        return {"x": float(r[0]), "y": float(r[1]), "z": float(r[2]), "psi": float(r[5])}

    def convergence_times(self, tol: float = 0.05, events: tuple[float, ...] = RELEASE_TIMES) -> list[float]:
        """Per mass change at each event time: seconds until |m_hat - m| / m <= tol for good (until the next
        event or the end); inf if never."""
        out = []
        bounds = [*events, self.t[-1] + 1e-9]
        for i, te in enumerate(events):
            sel = (self.t >= te) & (self.t < bounds[i + 1])
            ts = self.t[sel]
            rel = np.abs(self.m_hat[sel] - self.m_true[sel]) / self.m_true[sel]
            bad = np.nonzero(rel > tol)[0]
            if bad.size == 0:
                out.append(0.0)
            elif bad[-1] == ts.size - 1:
                out.append(float("inf"))
            else:
                out.append(float(ts[bad[-1] + 1] - te))
        return out

    def max_mass_error(self, windows: list[tuple[float, float]]) -> float:
        """Largest |m_hat - m| / m over the given time windows."""
        worst = 0.0
        for a, b in windows:
            sel = (self.t >= a) & (self.t <= b)
            if np.any(sel):
                worst = max(
                    worst, float(np.max(np.abs(self.m_hat[sel] - self.m_true[sel]) / self.m_true[sel]))
                )
        return worst


def run_delivery(
    controller: Controller,
    model: MulticopterModel | None = None,
    wind: Callable[[float], np.ndarray] | None = None,
    duration_s: float = 24.0,
    releases: tuple[float, ...] = RELEASE_TIMES,
    notify_release: bool = True,
    reference: Callable[[float], Reference] = delivery_reference,
    release_names: list[str | None] | None = None,
) -> RunLog:
    """Fly the delivery with `controller` (stepped at its own h) and return the log. releases: times (s)
    of the payload releases; release_names: which payload each drops (None or missing: the next one)."""
    model = model or load_multicopter("quad-x")
    plant = MulticopterPlant(model, wind=wind)
    plant.reset()
    mixer = QuadMixer(model)
    controller.reset()
    h = controller.h
    n = round(duration_s / h)
    names = list(release_names or [])
    rel = sorted(zip(releases, names + [None] * (len(releases) - len(names))), key=lambda r: r[0])
    rows_t, rows_eta, rows_r, mt, mh, w8t, w8h = [], [], [], [], [], [], []
    tel = []
    for k in range(n):
        t = k * h
        while rel and t >= rel[0][0] - 1e-9:
            plant.release_payload(rel.pop(0)[1])
            if notify_release and hasattr(controller, "notify_release"):
                controller.notify_release()
        ref = reference(t)
        eta, nu = plant.eta(), plant.nu()
        tau = controller.update(t, eta, nu, ref)
        c = mixer.commands(tau)
        if hasattr(controller, "rotor_momentum"):
            controller.rotor_momentum = mixer.rotor_momentum()
        if hasattr(controller, "rotor_thrusts"):  # the thrust set-points sent, as MulticopterCore tells it
            controller.rotor_thrusts = mixer.kt * (mixer.w_max * np.clip(c, 0.0, 1.0)) ** 2
        controller.notify_saturation(mixer.last_scale)
        plant.set_thruster_commands(c)
        # truth: vertical aerodynamic acceleration (z up) = a_up - (R33 T / m - g)
        rot = plant.rotation()
        a_ned = rot @ plant.specific_force_body() + np.array([0.0, 0.0, model.g])
        thrust = float(np.sum(plant.thruster_forces()))
        w8 = -a_ned[2] - (rot[2, 2] * thrust / plant.mass_kg - model.g)
        if plant.on_ground():
            w8 = 0.0
        tm = telemetry = controller.telemetry()
        rows_t.append(t)
        rows_eta.append(eta)
        rows_r.append(ref.eta_r)
        mt.append(plant.mass_kg)
        mh.append(tm.get("sts_mhat", np.nan))
        w8t.append(w8)
        w8h.append(tm.get("sts_w8", np.nan))
        tel.append(telemetry)
        plant.advance(h)
    return RunLog(
        np.array(rows_t),
        np.array(rows_eta),
        np.array(rows_r),
        np.array(mt),
        np.array(mh),
        np.array(w8t),
        np.array(w8h),
        tel,
    )


def plot_tracking(runs: dict[str, RunLog], path: str, title: str = "") -> None:
    """The paper's Fig. 3: tracking of z (up), x, y and psi, one line per run, the reference dashed (PNG)."""
    plt = pyplot()

    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    first = next(iter(runs.values()))
    labels = [
        ("(a) z up (m)", 2, -1.0),
        ("(b) x (m)", 0, 1.0),
        ("(c) y (m)", 1, 1.0),
        ("(d) psi (rad)", 5, 1.0),
    ]
    for ax, (lab, i, s) in zip(axes, labels):
        ax.plot(first.t, s * first.eta_r[:, i], "k--", lw=1, label="reference")
        for name, r in runs.items():
            ax.plot(r.t, s * r.eta[:, i], lw=1, label=name)
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("t (s)")
    if title:
        fig.suptitle(title, fontsize=9)
    save_figure(fig, path, DOC_DPI)


def plot_mass(runs: dict[str, RunLog], path: str, title: str = "") -> None:
    """The paper's Fig. 6: each run's mass estimate against the true mass, and w8 true / estimated (PNG)."""
    plt = pyplot()

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    first = next(iter(runs.values()))
    axes[0].plot(first.t, first.m_true, "k--", lw=1.2, label="true mass")
    for name, r in runs.items():
        axes[0].plot(r.t, r.m_hat, lw=1, label=name)
    axes[0].fill_between(
        first.t, 0.95 * first.m_true, 1.05 * first.m_true, color="k", alpha=0.08, label="+-5 %"
    )
    axes[0].set_ylabel("mass (kg)")
    axes[0].legend(fontsize=7)
    axes[0].grid(alpha=0.3)
    axes[1].plot(first.t, first.w8_true, "k--", lw=1, label="w8 true")
    for name, r in runs.items():
        if np.any(np.abs(r.w8_hat) > 0):
            axes[1].plot(r.t, r.w8_hat, lw=1, label=f"w8_hat {name}")
    axes[1].set_ylabel("w8 (m/s^2, up)")
    axes[1].set_xlabel("t (s)")
    axes[1].legend(fontsize=7)
    axes[1].grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=9)
    save_figure(fig, path, DOC_DPI)


#: (plant motor T s, T the controller is built with s): the shipped 0.02 s, the realistic 0.03-0.05 s of a
#: motor + ESC of this size (the controller told, as a vehicle file would tell it), 0.05 s with the controller
#: keeping 0.02 s, and 0.08 s
MOTOR_LAG_CASES = ((0.02, 0.02), (0.03, 0.03), (0.05, 0.05), (0.05, 0.02), (0.08, 0.08))


def motor_lag_sweep(cases=MOTOR_LAG_CASES, gains: dict[str, float] | None = None) -> list[dict]:
    """The calm delivery with stsmc (gains, default STS_DIST = 1: the scenario's main run) on quad-x with
    another motor time constant in the plant and in the controller's model (cases: (plant T, controller T)
    s). Per case: RMSE x / y / z (m), the mass convergence times (s, inf = never), the largest roll/pitch
    (rad), or lost = the reason when the state went non-finite (the vehicle tumbled)."""
    base = load_multicopter("quad-x")
    rows = []
    for plant_t, ctl_t in cases:
        model = dataclasses.replace(base, motor_time_constant_s=float(plant_t))
        ctl = STSMCController(dataclasses.replace(base, motor_time_constant_s=float(ctl_t)))
        for k, v in (gains or {"STS_DIST": 1.0}).items():
            ctl.set_param(k, v)
        row: dict = {"plant_t_s": float(plant_t), "controller_t_s": float(ctl_t)}
        try:
            log = run_delivery(ctl, model=model)
        except ValueError as e:
            row["lost"] = str(e)
        else:
            row["rmse"] = log.rmse()
            row["convergence_s"] = log.convergence_times()
            row["max_tilt_rad"] = float(np.abs(log.eta[:, 3:5]).max())
        rows.append(row)
    return rows


def _stsmc(**gains: float) -> Callable[[MulticopterModel], Controller]:
    def make(model: MulticopterModel) -> Controller:
        ctl = STSMCController(model)
        for k, v in gains.items():
            ctl.set_param(k, v)
        return ctl

    return make


def _quad_pid(model: MulticopterModel) -> Controller:
    return QuadPIDController(model)


#: The in-process delivery table of docs/multicopter.md: (label, paper wind?, controller factory). STSMC's
#: defaults: STS_DIST = 0 (the paper's estimator alone), STS_M0 = the empty mass 2.45 kg; quad_pid's force law
#: uses the take-off mass 9.46 kg and a z integral (QP_KI_F).
DELIVERY_RUNS: tuple[tuple[str, bool, Callable[[MulticopterModel], Controller]], ...] = (
    ("calm, adaptive, m_hat(0) = 2.45", False, _stsmc()),
    ("calm, adaptive, m_hat(0) = 9.46", False, _stsmc(STS_M0=9.46)),
    ("calm, adaptation off, m_hat = 9.46", False, _stsmc(STS_ADAPT=0, STS_M0=9.46)),
    ("calm, adaptation off, m_hat = 2.45", False, _stsmc(STS_ADAPT=0)),
    ("calm, quad_pid (mass 9.46, z integral)", False, _quad_pid),
    ("calm, adaptive + dither RLS (STS_DIST = 2)", False, _stsmc(STS_DIST=2)),
    ("calm, adaptive + release observer (STS_DIST = 1)", False, _stsmc(STS_DIST=1)),
    ("paper wind, adaptive (the paper)", True, _stsmc()),
    ("paper wind, adaptive + dither RLS (STS_DIST = 2)", True, _stsmc(STS_DIST=2)),
    ("paper wind, adaptive + release observer (STS_DIST = 1)", True, _stsmc(STS_DIST=1)),
    ("paper wind, adaptation off (9.46)", True, _stsmc(STS_ADAPT=0, STS_M0=9.46)),
)

#: max-error windows start this long after each release (the scenario files' window_after_s)
WINDOW_AFTER_S = 2.0


def delivery_table(runs=DELIVERY_RUNS, duration_s: float = 24.0) -> list[dict]:
    """Fly each run of `runs` (label, paper wind?, controller factory) on quad-x; per run: label, wind
    (bool), rmse (x/y/z/psi m, rad over the whole run), convergence_s per release (inf = never, None
    without a mass estimate), max_err per window from WINDOW_AFTER_S after each release to the next (None
    without a mass estimate), and the log (RunLog)."""
    model = load_multicopter("quad-x")
    ends = [*RELEASE_TIMES[1:], duration_s]
    # the window ends one step before the next release (at the release step m has changed, m_hat not yet)
    windows = [(t + WINDOW_AFTER_S, e - 1e-6) for t, e in zip(RELEASE_TIMES, ends)]
    rows = []
    for label, windy, make in runs:
        wind = paper_wind if windy else None
        log = run_delivery(make(model), model=model, wind=wind, duration_s=duration_s)
        has_m = bool(np.all(np.isfinite(log.m_hat)))
        rows.append(
            {
                "label": label,
                "wind": windy,
                "rmse": log.rmse(),
                "convergence_s": log.convergence_times() if has_m else None,
                "max_err": [log.max_mass_error([w]) for w in windows] if has_m else None,
                "log": log,
            }
        )
    return rows
