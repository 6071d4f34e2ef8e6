"""The seeds' reproductions: scenario variants, the papers' figures of merit and the papers' numbers.

Pure metric functions (arrays in, dicts out; scenario time t in s, eta NED m / ZYX rad, forces N) and thin
runners around hil.run.inprocess.run_inprocess. Used by hil.papers.results (docs/results.md),
hil.commands.compare and tests/integration/test_seed_reproductions.py.

- seed 000 (Jordan and Bustamante, section 7, Figs. 3 and 5): start-up transient, path errors after the
  pick-up at A' and the deposit at B', thrust reaction of one horizontal and one vertical thruster; the
  section 5.5 sweep over the sample time h.
- seed 002 (Maalouf et al., Table 3): settling time to 5 % of the final value, maximum overshoot, RMSE as the
  paper computes it (RMS of y - final set-point, READINGS.md), recovery time after the kick.
- seed 003 (von Ellenrieder, Table 4): ITAE = integral of t |e| dt per DOF (hil.analysis.metrics).
"""

from __future__ import annotations

import copy
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from autopilot.control.registry import make_controller
from hil.analysis.metrics import compute_metrics, pose_errors
from hil.run.inprocess import run_inprocess
from hil.scenarios.model import Scenario, load_scenario
from vehicles.files import resolve as resolve_vehicle_file
from vehicles.model import load_vehicle

DEG = math.pi / 180.0

# ------------------------------------------------------------------------------------------ the papers
#: Seed 000 section 7.3 and Fig. 3. startup_s: "the longest transient took about 5 (s)". Per event, the peak
#: path error read off Fig. 3's axes (pick-up column: x, y, z within 0.02 m, theta down to -0.02 rad, ticks
#: 0.01 m / 0.01 rad apart; deposit column: within 0.02 m, theta within 0.01 rad, ticks 0.01 m / 5 mrad):
#: we read each peak to one tick (tick_m, tick_rad). holds_*: the text's "only a few centimeters or a few
#: hundredths of a radian", "a few" read as at most 5. lost_att_rad: 30 deg, where seed 001 says the norm of
#: J rises considerably (and the law's gain with it); lost_pos_m: chosen, the vehicle's own length (1.0 m,
#: vehicles/seed-uuv.toml) off the path.
SEED000_PAPER = {
    "startup_s": 5.0,
    "pick": {"pos_err_m": 0.02, "att_err_rad": 0.02, "tick_m": 0.01, "tick_rad": 0.01},
    "drop": {"pos_err_m": 0.02, "att_err_rad": 0.01, "tick_m": 0.01, "tick_rad": 0.005},
    "holds_pos_m": 0.05,
    "holds_att_rad": 0.05,
    "lost_pos_m": 1.0,
    "lost_att_rad": math.radians(30.0),
}
#: Table 3 of seed 002: {scenario: {controller: {dof: {metric: value}}}} (s, %, m, rad)
SEED002_TABLE3 = {
    "nominal": {
        "ansf": {"z": {"settling_s": 85.0, "overshoot_pct": 0.0, "rmse": 0.253},
                 "theta": {"settling_s": 65.0, "overshoot_pct": 0.0, "rmse": 5.6 * DEG}},
        "l1": {"z": {"settling_s": 75.0, "overshoot_pct": 0.0, "rmse": 0.244},
               "theta": {"settling_s": 40.0, "overshoot_pct": 0.0, "rmse": 5.1 * DEG}},
    },
    "kick": {
        "ansf": {"z": {"recovery_s": 15.0, "overshoot_pct": 0.0, "rmse": 0.058},
                 "theta": {"recovery_s": 15.0, "overshoot_pct": 50.0, "rmse": 0.6 * DEG}},
        "l1": {"z": {"recovery_s": 10.0, "overshoot_pct": 6.0, "rmse": 0.027},
               "theta": {"recovery_s": 10.0, "overshoot_pct": 50.0, "rmse": 1.5 * DEG}},
    },
    "buoyancy": {
        "ansf": {"z": {"settling_s": 95.0, "overshoot_pct": 0.0, "rmse": 0.301},
                 "theta": {"settling_s": 85.0, "overshoot_pct": 0.0, "rmse": 5.3 * DEG}},
        "l1": {"z": {"settling_s": 75.0, "overshoot_pct": 0.0, "rmse": 0.261},
               "theta": {"settling_s": 40.0, "overshoot_pct": 0.0, "rmse": 5.3 * DEG}},
    },
}  # fmt: skip
#: Table 4 of seed 003: ITAE (m s^2 for N E D, rad s^2 for phi theta psi) per case
SEED003_TABLE4 = {
    1: [3.80, 1.02, 0.00, 0.00, 0.00, 0.19],
    2: [4.87, 1.49, 0.35, 0.08, 0.45, 0.62],
    3: [33.5, 24.5, 1.80, 0.53, 2.28, 12.4],
    4: [166.0, 643.0, 0.00, 0.00, 0.00, 340.0],
}
SEED003_CASES = {1: "backstepping, no disturbance", 2: "backstepping, Markov disturbances",
                 3: "backstepping, disturbances x5",
                 4: "PID + disturbance observer (pid_dob), no disturbance"}  # fmt: skip


# ------------------------------------------------------------------------------------------ variants
def variant(
    sc: Scenario,
    controller: str | None = None,
    gains: dict[str, float] | None = None,
    h: float | None = None,
    duration_s: float | None = None,
) -> Scenario:
    """A copy of the scenario with another controller (its defaults unless gains are given; the scenario's
    own gains are dropped when the controller changes), sample time h (s) or duration (s). Gains are checked
    as at load time: ValueError naming the condition a gain breaks."""
    out = copy.deepcopy(sc)
    if controller is not None and controller != sc.controller.name:
        out.controller.name = controller
        out.controller.gains = {}
        out.controller.h = None
    if gains:
        out.controller.gains.update(gains)
    if h is not None:
        out.controller.h = float(h)
    if duration_s is not None:
        out.duration_s = float(duration_s)

    ctl = make_controller(out.controller.name, load_vehicle(out.vehicle))
    for k, v in out.controller.gains.items():
        ctl.set_param(k, v)
    if out.controller.h is not None:
        _check_h(ctl, out.controller.h)
    return out


#: ac-rov with Table 1's *initial ANSF estimates* as the plant's linear heave and pitch damping (the plant of
#: earlier runs; ANSF then starts with exact damping cancellation). The shipped ac-rov has the box's skin
#: friction instead (vehicles/ac-rov.toml header).
ACROV_TABLE1_DAMPING = (
    (
        "damping_linear = [0.3, 0.3, 0.025, 0.01, 5e-5, 0.01]",
        "damping_linear = [0.3, 0.3, 0.2, 0.01, 0.01, 0.01]",
    ),
)


def vehicle_variant(sc: Scenario, subs: tuple[tuple[str, str], ...], tag: str) -> Scenario:
    """A copy of the scenario whose simulated vehicle (and the autopilot's model of it) is the scenario's
    vehicle file with text substitutions (old, new), written to a temporary file named after tag. ValueError
    when an old text is not in the file (the file changed: the variant would silently be the original)."""
    src = resolve_vehicle_file(sc.vehicle)
    text = src.read_text()
    for old, new in subs:
        if old not in text:
            raise ValueError(f"vehicle_variant {tag}: {old!r} is not in {src}")
        text = text.replace(old, new)
    out_dir = Path(tempfile.mkdtemp(prefix="hil-vehicle-"))
    path = out_dir / f"{src.stem}-{tag}.toml"
    path.write_text(text)
    load_vehicle(path)  # a bad substitution fails here, with the vehicle file's one-line error
    out = copy.deepcopy(sc)
    out.vehicle = str(path)
    out.autopilot_vehicle = None
    return out


def _check_h(ctl, h: float) -> None:
    """Set the controller's sample time through its parameter (so the stability conditions are checked)."""
    for p in ctl.params():
        if p.name.endswith("_H"):
            ctl.set_param(p.name, h)
            return
    ctl.h = h


def run(sc: Scenario | str, feedback: str = "estimate", **kw) -> tuple[Any, dict[str, Any]]:
    """(RunResult, hil.analysis.metrics dict) of an in-process run. sc: a Scenario or a bundled name; kw:
    variant()."""

    if isinstance(sc, str):
        sc = load_scenario(sc)
    if kw:
        sc = variant(sc, **kw)
    r = run_inprocess(sc, progress=False, feedback=feedback)
    m = compute_metrics(r.arrays, r.events, sc.metrics.settle_band, sc.metrics.after_s)
    return r, m


# ------------------------------------------------------------------------------------------ seed 000
def seed000_metrics(
    a: dict[str, np.ndarray],
    events: list[tuple[float, str]],
    window_s: float = 20.0,
    pos_band_m: float = 0.05,
    att_band_rad: float = 0.05,
    horizontal: int = 0,
    vertical: int = 4,
) -> dict[str, Any]:
    """Seed 000 Figs. 3 and 5 as numbers.

    startup_s: time from the start after which every position error stays below pos_band_m and every attitude
    error below att_band_rad until the first event (the start-up transient; the paper: over within ~5 s).
    Per event (window [t_e, t_e + window_s]): max and RMS position / attitude error components (paper: within
    ~0.02 m and ~0.01 rad), and the thrust reaction of one horizontal and one vertical thruster (indices into
    forces): the change of the mean force (N) from [t_e - 2, t_e] to [t_e + 1, t_e + 3] and the time (s) until
    the force first moves half of that change (paper: at once).

    floor_m / floor_rad (per DOF): the largest error of the same run away from the events (t >= 5 s, outside
    [t_e - 1, t_e + window_s]): the level our navigation noise sets, which the paper does not share (it gives
    no noise figures). Per event pos_added_m / att_added_rad: the largest (event max - floor) over the
    position / attitude DOFs (0 if none exceeds its floor), the error the mass change adds; compared with
    Fig. 3's peak (SEED000_PAPER)."""
    # long: Figs. 3 and 5 in one pass over the run (start-up, noise floor, each event), read top to bottom
    t = np.asarray(a["t"], float)
    e = pose_errors(a["eta"], a["eta_ref"])
    f = np.asarray(a["forces"], float)
    evs = sorted(events or [])
    t_first = evs[0][0] if evs else float(t[-1]) + 1.0
    sel = t < t_first
    bad = (np.abs(e[sel, :3]).max(axis=1) > pos_band_m) | (np.abs(e[sel, 3:]).max(axis=1) > att_band_rad)
    ts = t[sel]
    if not bad.any():
        startup = 0.0
    else:
        last = int(np.nonzero(bad)[0][-1])
        startup = float(ts[last + 1]) if last + 1 < len(ts) else None
    quiet = t >= 5.0
    for te, _n in evs:
        quiet &= ~((t >= te - 1.0) & (t <= te + window_s))
    floor = np.abs(e[quiet]).max(axis=0) if quiet.any() else np.zeros(6)
    out: dict[str, Any] = {
        "startup_s": startup,
        "events": [],
        "floor_m": [float(x) for x in floor[:3]],
        "floor_rad": [float(x) for x in floor[3:]],
    }
    for te, name in evs:
        w = (t >= te) & (t <= te + window_s)
        row = {
            "event": name,
            "t_s": te,
            "pos_max_m": float(np.abs(e[w, :3]).max()),
            "att_max_rad": float(np.abs(e[w, 3:]).max()),
            "pos_rms_m": float(np.sqrt(np.mean(e[w, :3] ** 2))),
            "att_rms_rad": float(np.sqrt(np.mean(e[w, 3:] ** 2))),
        }
        peak = np.abs(e[w]).max(axis=0)
        row["peak_dof"] = [float(x) for x in peak]
        row["pos_added_m"] = max(0.0, float((peak[:3] - floor[:3]).max()))
        row["att_added_rad"] = max(0.0, float((peak[3:] - floor[3:]).max()))
        for label, j in (("horizontal", horizontal), ("vertical", vertical)):
            before = f[(t >= te - 2.0) & (t < te), j].mean()
            after = f[(t >= te + 1.0) & (t <= te + 3.0), j].mean()
            d = after - before
            react = None
            if abs(d) > 1e-9:
                moved = np.nonzero((t >= te) & (np.sign(d) * (f[:, j] - before) >= 0.5 * abs(d)))[0]
                react = float(t[moved[0]] - te) if moved.size else None
            row[f"thrust_{label}_change_n"] = float(d)
            row[f"thrust_{label}_react_s"] = react
        out["events"].append(row)
    after_start = t >= (startup if startup is not None else 5.0)
    out["pos_max_after_startup_m"] = float(np.abs(e[after_start, :3]).max())
    out["att_max_after_startup_rad"] = float(np.abs(e[after_start, 3:]).max())
    if "tele_dt_fbrate" in a:
        fb = np.asarray(a["tele_dt_fbrate"], float)
        out["fallback_rate"] = float(fb[np.isfinite(fb)][-1]) if np.any(np.isfinite(fb)) else None
    if "tele_Unorm" in a:
        un = np.asarray(a["tele_Unorm"], float)
        out["u_norm_end"] = float(un[np.isfinite(un)][-1]) if np.any(np.isfinite(un)) else None
    if "tele_U8norm" in a:
        u8 = np.asarray(a["tele_U8norm"], float)
        out["u8_norm_max"] = float(np.nanmax(u8)) if np.any(np.isfinite(u8)) else None
    return out


def seed000_verdict(pos_max_m: float, att_max_rad: float) -> str:
    """'holds' (within the paper's "a few centimeters or a few hundredths of a radian"), 'lost' (off the path
    by the vehicle's length, or an attitude past 30 deg, or non-finite) or 'degraded' (bounded, in between);
    thresholds in SEED000_PAPER."""
    p = SEED000_PAPER
    if not (math.isfinite(pos_max_m) and math.isfinite(att_max_rad)):
        return "lost"
    if pos_max_m > p["lost_pos_m"] or att_max_rad > p["lost_att_rad"]:
        return "lost"
    if pos_max_m <= p["holds_pos_m"] and att_max_rad <= p["holds_att_rad"]:
        return "holds"
    return "degraded"


def seed000_fallback_poles(m: float, m_lo: float, d_lin: float, k_restore: float, h: float, kp: float):
    """|poles| (sorted, largest first) of one DOF of the dtac loop in its fallback form (72) with U_i = 0:
    tau_n = -(1/h) M_lo (w + s) - p_hat, w = v + Kp e, s = Kp h v (prediction (19) at a set-point), p_hat =
    M_lo (v_n - v_n-1)/h - tau_n-1 (45), on m v' = tau - d_lin v - k_restore e held over h (exact zero-order
    hold). State (e, v, v_n-1, tau_n-1). Units: kg (or kg m^2), N s/m, N/m, s, 1/s."""
    a = np.array([[0.0, 1.0], [-k_restore / m, -d_lin / m]])
    z = np.zeros((3, 3))
    z[:2, :2], z[:2, 2] = a * h, np.array([0.0, h / m])
    ex, term = np.eye(3), np.eye(3)
    for k in range(1, 40):  # exp of a 3x3 with |z| < 1 by its series
        term = term @ z / k
        ex = ex + term
    ad, bd = ex[:2, :2], ex[:2, 2]
    gain = np.array([-(m_lo / h) * kp, -(m_lo / h) * (2.0 + h * kp), m_lo / h, 1.0])
    t = np.zeros((4, 4))
    t[:2, :2] = ad
    t[:2, :] += np.outer(bd, gain)
    t[2, 1] = 1.0
    t[3, :] = gain
    return sorted(np.abs(np.linalg.eigvals(t)), reverse=True)


def seed000_physics(sc: Scenario) -> dict[str, float]:
    """The figures the seed 000 text quotes, from the scenario's vehicle and events (not from a run): the
    pick-up's net pitch moment and pitch inertia, the deposit's net heave force and heave mass, the open-loop
    drift over one and two samples of h = 0.2 s, and the largest |pole| of the fallback loop in heave and
    pitch (hil.papers.reproductions.seed000_fallback_poles) before the pick-up, after it and after the
    deposit."""
    v = load_vehicle(sc.vehicle)
    pick, drop = (ev for ev in sc.events if ev.get("type") == "payload")
    g, rho = v.g, v.rho_kg_m3
    m_net = pick["mass_kg"] - rho * pick.get("volume_m3", 0.0)
    moment = m_net * g * pick["position_m"][0]
    mm = np.diag(v.mass_matrix)
    iy = mm[4] + pick["added_mass_delta"][4]
    iy += pick["mass_kg"] * (pick["position_m"][0] ** 2 + pick["position_m"][2] ** 2)
    mz_pick = mm[2] + pick["mass_kg"] + pick["added_mass_delta"][2]
    force = (drop["mass_kg"] - rho * drop.get("volume_m3", 0.0)) * g
    mz_drop = mz_pick - drop["mass_kg"] - drop["added_mass_delta"][2]
    dl = np.asarray(v.damping_linear, float)
    h, kp, dl = 0.2, 5.0, (np.diag(dl) if dl.ndim == 2 else dl)
    zgw = v.r_g[2] * v.mass_kg * g
    out = {"moment": moment, "iy": iy, "force": force, "mz_drop": mz_drop}
    out["pitch_1h"] = 0.5 * moment / iy * h**2
    out["pitch_2h"] = 0.5 * moment / iy * (2 * h) ** 2
    out["heave_1h"] = 0.5 * force / mz_drop * h**2
    out["heave_2h"] = 0.5 * force / mz_drop * (2 * h) ** 2
    for key, m in (("z0", mm[2]), ("z_pick", mz_pick), ("z_drop", mz_drop)):
        out[f"pole_{key}"] = float(seed000_fallback_poles(m, 60.0, dl[2], 0.0, h, kp)[0])
    out["ratio_z0"] = mm[2] / 60.0
    out["pole_z_15"] = float(seed000_fallback_poles(1.5 * 60.0, 60.0, dl[2], 0.0, h, kp)[0])
    out["pole_pitch"] = float(seed000_fallback_poles(iy, 10.0, dl[4], zgw, h, kp)[0])
    return out


def seed000_h_sweep(
    hs=(0.05, 0.1, 0.2, 0.25, 0.28, 0.3, 0.35, 0.38, 0.4),
    duration_s: float = 65.0,
    scenario: str = "seed000-sampling",
    feedback: str = "estimate",
    seed: int | None = None,
) -> list[dict[str, Any]]:
    """Section 5.5: the mission cut to duration_s (through the pick-up at A'), once per h (s). Per h: max
    position / attitude error after 5 s, the fallback rate and the verdict (seed000_verdict: holds, degraded,
    lost; lost = verdict 'lost'); an h that breaks (67)-(69) is refused by the controller (refused = the
    message). feedback: 'estimate' (the autopilot's estimator on the noisy sensors) or 'truth' (the true
    state, no noise); seed: the sensor noise seed (None: the scenario's)."""
    base = load_scenario(scenario)
    if seed is not None:
        base = copy.deepcopy(base)
        base.seed = int(seed)
    rows = []
    for h in hs:
        row: dict[str, Any] = {"h_s": float(h)}
        try:
            sc = variant(base, h=h, duration_s=duration_s)
        except ValueError as e:
            row["refused"] = str(e)
            rows.append(row)
            continue
        r, _m = run(sc, feedback=feedback)
        a = r.arrays
        e = pose_errors(a["eta"], a["eta_ref"])
        sel = a["t"] >= 5.0
        pe, ae = np.abs(e[sel, :3]), np.abs(e[sel, 3:])
        row["pos_max_m"] = float(pe.max()) if np.all(np.isfinite(pe)) else math.inf
        row["att_max_rad"] = float(ae.max()) if np.all(np.isfinite(ae)) else math.inf
        row["att_dof"] = ("phi", "theta", "psi")[int(np.argmax(ae.max(axis=0)))]
        row["pos_rms_m"] = float(np.sqrt(np.mean(e[sel, :3] ** 2)))
        fb = a.get("tele_dt_fbrate")
        row["fallback_rate"] = float(fb[-1]) if fb is not None and np.isfinite(fb[-1]) else None
        row["verdict"] = seed000_verdict(row["pos_max_m"], row["att_max_rad"])
        row["lost"] = row["verdict"] == "lost"
        rows.append(row)
    return rows


# ------------------------------------------------------------------------------------------ seed 002
def seed002_dof_metrics(
    t: np.ndarray,
    y: np.ndarray,
    y_final: float,
    t_start: float,
    step: float,
    band: float,
    t_event: float | None = None,
    y_ref: np.ndarray | None = None,
) -> dict[str, Any]:
    """Table 3 figures of one DOF (y: m or rad). settling_s: from t_start until |y - y_final| <= band stays
    (None: never); overshoot_pct: the largest excursion in the step's direction after t_start, past y_final
    or, on the way in, past the moving reference y_ref (when given), in % of |step|; rmse: RMS(y - y_final)
    over the run (the paper's RMSE, READINGS.md) and rmse_ref: the same of y_ref (what perfect tracking would
    score: the part of the RMSE that the run's length and the ramps set, whatever the law). With t_event (the
    kick):
    recovery_s from t_event until |y - y_final| <= band stays, peak_m: the largest |y - y_final| after it,
    overshoot_pct: the excursion to the other side of y_final in % of that peak, rmse over [t_event, end]."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    err = y - y_final
    out: dict[str, Any] = {}

    def stay(t0: float) -> float | None:
        sel = t >= t0
        bad = np.abs(err[sel]) > band
        if not bad.any():
            return 0.0
        last = int(np.nonzero(bad)[0][-1])
        ts = t[sel]
        return float(ts[last + 1] - t0) if last + 1 < len(ts) else None

    if t_event is None:
        sel = t >= t_start
        out["settling_s"] = stay(t_start)
        s = 1.0 if step >= 0 else -1.0
        past = s * err[sel]
        if y_ref is not None:  # beyond the reference on the way in counts too
            past = np.maximum(past, s * (y[sel] - np.asarray(y_ref, float)[sel]))
        out["overshoot_pct"] = 100.0 * max(0.0, float(past.max())) / abs(step) if past.size and step else 0.0
        out["rmse"] = float(np.sqrt(np.mean(err**2)))
        if y_ref is not None:
            out["rmse_ref"] = float(np.sqrt(np.mean((np.asarray(y_ref, float) - y_final) ** 2)))
    else:
        sel = t >= t_event
        e = err[sel]
        k = int(np.argmax(np.abs(e)))
        peak = float(e[k])
        out["peak"] = abs(peak)
        out["recovery_s"] = stay(t_event)
        other = -np.sign(peak) * e[k:]
        out["overshoot_pct"] = 100.0 * max(0.0, float(other.max())) / abs(peak) if abs(peak) > 1e-12 else 0.0
        out["rmse"] = float(np.sqrt(np.mean(e**2)))
    return out


def seed002_metrics(a: dict[str, np.ndarray], events, kind: str) -> dict[str, dict[str, Any]]:
    """Table 3 rows for depth z and pitch theta of a seed002-{nominal,kick,buoyancy} run (kind). Bands: 5 %
    of the final value (0.04 m; pitch 0.5 deg = 5 % of 10 deg, also for the kick where the final pitch is
    0). The RMSE is over the whole run (its length is the scenario's duration_s: 200 s for nominal and
    buoyancy, both ramps and 60 s after the pitch ramp's end), from the kick to the end for the kick."""
    t, eta = a["t"], a["eta"]
    ref = np.asarray(a["eta_ref"], float)
    ref_end = ref[-1]
    zf, thf = float(ref_end[2]), float(ref_end[4])
    zband, thband = 0.05 * abs(zf), 0.05 * 10.0 * DEG
    if kind == "kick":
        te = [e[0] for e in events if "kick" in e[1].lower()]
        if not te:
            raise ValueError("seed002 kick run without a kick event")
        return {
            "z": seed002_dof_metrics(t, eta[:, 2], zf, 0.0, zf - eta[0, 2], zband, te[0]),
            "theta": seed002_dof_metrics(t, eta[:, 4], thf, 0.0, 10.0 * DEG, thband, te[0]),
        }
    return {
        "z": seed002_dof_metrics(t, eta[:, 2], zf, 0.0, zf - float(ref[0, 2]), zband, y_ref=ref[:, 2]),
        "theta": seed002_dof_metrics(t, eta[:, 4], thf, 100.0, thf, thband, y_ref=ref[:, 4]),
    }


# ------------------------------------------------------------------------------------------ seed 003
def seed003_itae(m: dict[str, Any]) -> list[float]:
    """ITAE per DOF (N, E, D, phi, theta, psi) from a hil.analysis.metrics dict."""
    return [m["dof"][d]["itae"] for d in ("x", "y", "z", "phi", "theta", "psi")]
