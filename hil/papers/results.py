"""`python -m hil.papers.results [--out docs/results.md] [--img docs/img] [--quick] [--hil-s S]
[--multicopter docs/multicopter.md] [--only seed004]`: regenerate docs/results.md and the generated
in-process delivery block of docs/multicopter.md (between its marker comments; --only seed004 writes that
block alone).

Runs the seeds' scenarios in-process (deterministic: the same files give the same numbers), then each one
through the HIL path too (two processes; the comparison table), computes the
papers' figures of merit (hil.papers.reproductions) and writes our tables beside the papers' tables, with the
plots (PNG) under docs/img/. The prose around the tables (what reproduced, what did not and why) is part of
this module, so a regenerated page says the same things as the numbers it shows; where a sentence quotes a
number, the number comes from the run. --quick skips the h sweep and the ANSF gain variant. Units: m, rad
(tables show deg where the paper does), s, N.
"""

from __future__ import annotations

import argparse
import copy
import math
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hil.analysis.metrics import compute_metrics, pose_errors
from hil.analysis.plots import DOC_DPI, pyplot, save_figure
from hil.papers import reproductions as R
from hil.papers.seed004 import RELEASE_TIMES, delivery_table, motor_lag_sweep
from hil.run.hil_path import run_hil
from hil.run.inprocess import run_inprocess
from hil.scenarios.model import load_scenario

DEG = 180.0 / math.pi
ANSF_STABLE = {"ANSF_KD_Z": 2.0, "ANSF_KD_M": 2.0}  # K_D K_P > K_I on both DOFs (docs/controllers.md)


def _f(x, fmt: str = ".3g", scale: float = 1.0) -> str:
    if x is None:
        return "never"
    if isinstance(x, float) and not math.isfinite(x):
        return "inf"
    return format(x * scale, fmt)


# ------------------------------------------------------------------------------------------ plots
def plot_seed000(r, img: Path) -> Path:
    """Fig. 3 / Fig. 5 style: position and attitude path errors, thrust of t1 (horizontal), t5 (vertical)."""

    plt = pyplot()
    a = r.arrays
    e = pose_errors(a["eta"], a["eta_ref"])
    fig, ax = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for i, n in enumerate(("x", "y", "z")):
        ax[0].plot(a["t"], e[:, i], lw=0.8, label=n)
    for i, n in enumerate(("phi", "theta", "psi")):
        ax[1].plot(a["t"], e[:, 3 + i], lw=0.8, label=n)
    ax[2].plot(a["t"], a["forces"][:, 0], lw=0.8, label="t1 (horizontal)")
    ax[2].plot(a["t"], a["forces"][:, 4], lw=0.8, label="t5 (vertical)")
    for k, (lab, unit) in enumerate((("position error", "m"), ("attitude error", "rad"), ("thrust", "N"))):
        ax[k].set_ylabel(f"{lab} ({unit})")
        ax[k].legend(fontsize=7, ncol=3)
        ax[k].grid(True, alpha=0.3)
        for te, _n in r.events:
            ax[k].axvline(te, color="tab:red", ls=":", lw=1)
    ax[0].set_title("seed000-sampling: dtac h = 0.2 s on seed-uuv (ideal thrusters), noisy measures")
    ax[-1].set_xlabel("t (s after the start)")
    return save_figure(fig, img / "seed000_sampling.png", DOC_DPI)


def plot_seed000_adaptation(runs: dict[str, Any], img: Path) -> Path:
    """Fig. 6 style: the norms ||U_i||_F over time (U_8 bold, as the paper plots it), and the tracking each
    run gives (|position error|, |attitude error|), for the paper's h = 0.2 s and for seed000-adaptive."""
    plt = pyplot()
    fig, ax = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    styles = ("-", "--", ":")
    for k, (label, r) in enumerate(runs.items()):
        a = r.arrays
        for i in range(1, 16):
            key = f"tele_U{i}norm"
            if key not in a:
                continue
            if i == 8:
                ax[0].plot(a["t"], a[key], "k" + styles[k], lw=1.6, label=f"U_8, {label}")
            elif k == len(runs) - 1 or np.nanmax(a[key]) > 0:
                ax[0].plot(
                    a["t"],
                    a[key],
                    styles[k],
                    lw=0.7,
                    alpha=0.8,
                    label=f"U_{i}" if k == len(runs) - 1 else None,
                )
        e = pose_errors(a["eta"], a["eta_ref"])
        ax[1].plot(a["t"], np.linalg.norm(e[:, :3], axis=1), styles[k], lw=0.8, label=label)
        ax[2].plot(a["t"], np.linalg.norm(e[:, 3:], axis=1), styles[k], lw=0.8, label=label)
    ax[0].set_ylabel("||U_i||_F")
    ax[0].set_yscale("symlog", linthresh=1e-3)
    ax[0].legend(fontsize=6, ncol=5)
    ax[1].set_ylabel("|position error| (m)")
    ax[2].set_ylabel("|attitude error| (rad)")
    for x in ax:
        x.grid(True, alpha=0.3)
        for te, _n in next(iter(runs.values())).events:
            x.axvline(te, color="tab:red", ls=":", lw=1)
    ax[1].legend(fontsize=7)
    ax[0].set_title("seed 000 Fig. 6: the adaptive matrices U_i and the tracking they give")
    ax[-1].set_xlabel("t (s after the start)")
    return save_figure(fig, img / "seed000_adaptation.png", DOC_DPI)


def plot_h_sweep(sweeps: dict[str, list], img: Path) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(1, 1, figsize=(6.5, 3.8))
    for (label, rows), mk in zip(sweeps.items(), ("o", "s"), strict=False):
        ok = [r for r in rows if "refused" not in r]
        hs = [r["h_s"] for r in ok]
        ax.semilogy(hs, [r["pos_max_m"] for r in ok], mk + "-", label=f"max |e| position (m), {label}")
        ax.semilogy(hs, [r["att_max_rad"] for r in ok], mk + "--", label=f"max |e| attitude (rad), {label}")
        for r in rows:
            if "refused" in r:
                ax.axvline(r["h_s"], color="tab:red", ls="--", lw=1)
    p0 = R.SEED000_PAPER
    ax.axhline(p0["holds_att_rad"], color="tab:green", ls=":", lw=1, label="holds (0.05 m / 0.05 rad)")
    ax.axhline(p0["lost_att_rad"], color="tab:red", ls=":", lw=1, label="lost (30 deg)")
    ax.set_xlabel("h (s); dashed red: refused by (67)")
    ax.set_title("seed 000 section 5.5: sweep over h (first 65 s, pick-up at A')")
    ax.legend(fontsize=6)
    ax.grid(True, alpha=0.3)
    return save_figure(fig, img / "seed000_h_sweep.png", DOC_DPI)


def plot_seed002(kind: str, runs: dict[str, Any], img: Path) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    first = True
    for name, r in runs.items():
        a = r.arrays
        if first:
            ax[0].plot(a["t"], a["eta_ref"][:, 2], "k--", lw=1, label="reference")
            ax[1].plot(a["t"], a["eta_ref"][:, 4] * DEG, "k--", lw=1, label="reference")
            first = False
        ax[0].plot(a["t"], a["eta"][:, 2], lw=1.0, label=name)
        ax[1].plot(a["t"], a["eta"][:, 4] * DEG, lw=1.0, label=name)
    ax[0].set_ylabel("depth z (m)")
    ax[0].invert_yaxis()
    ax[1].set_ylabel("pitch (deg)")
    ax[1].set_xlabel("t (s after the start)")
    for x in ax:
        x.grid(True, alpha=0.3)
        x.legend(fontsize=7)
    ax[0].set_title(f"seed002-{kind} on ac-rov")
    return save_figure(fig, img / f"seed002_{kind}.png", DOC_DPI)


def plot_seed003(runs: dict[str, Any], img: Path) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(2, 1, figsize=(9, 6))
    for label, r in runs.items():
        a = r.arrays
        ax[0].plot(a["eta"][:, 1], a["eta"][:, 0], lw=1.0, label=label)
        e = pose_errors(a["eta"], a["eta_ref"])
        ax[1].semilogy(a["t"], np.maximum(np.linalg.norm(e[:, :3], axis=1), 1e-5), lw=0.9, label=label)
    a = next(iter(runs.values())).arrays
    ax[0].plot(a["eta_ref"][:, 1], a["eta_ref"][:, 0], "k--", lw=1, label="reference")
    ax[0].set_xlabel("east (m)")
    ax[0].set_ylabel("north (m)")
    ax[0].set_xlim(-12, 12)
    ax[0].set_ylim(-5, 120)
    ax[1].set_ylabel("|position error| (m)")
    ax[1].set_xlabel("t (s after the start)")
    for x in ax:
        x.grid(True, alpha=0.3)
        x.legend(fontsize=7)
    ax[0].set_title("seed003 cases on auv-6dof (full-state feedback)")
    return save_figure(fig, img / "seed003_cases.png", DOC_DPI)


# ------------------------------------------------------------------------------------------ sections
def _seed000_realistic(name: str):
    """seed000-sampling on vehicles/seed-uuv.toml (the vehicle file's 0.1 s motor lag and 5/s rate limit)."""
    sc = copy.deepcopy(load_scenario(name))
    sc.vehicle = "seed-uuv"
    return R.run(sc)


def section_seed000(img: Path, quick: bool) -> tuple[str, dict]:
    # long: one section of docs/results.md, its text in reading order beside the numbers it quotes
    P = R.SEED000_PAPER
    sc = load_scenario("seed000-sampling")
    runs = {
        "paper's gains, h = 0.2 s": R.run("seed000-sampling"),
        "seed000-adaptive, h = 0.1 s": R.run("seed000-adaptive"),
        "h = 0.2 s, seed-uuv's 0.1 s thruster lag": _seed000_realistic("seed000-sampling"),
    }
    mets = {k: R.seed000_metrics(r.arrays, r.events) for k, (r, _m) in runs.items()}
    every = copy.deepcopy(sc)  # rests at every waypoint, as before the per-waypoint holds (issue 20)
    every.mission.hold_s = 3.0
    n_unheld = sum(1 for x in sc.mission.holds() if x == 0.0)
    r_every, m_every = R.run(every)
    s_every = R.seed000_metrics(r_every.arrays, r_every.events)
    rmse = {k: m["position_rmse_m"] for k, (_r, m) in runs.items()}
    cols = list(runs)
    pngs = [plot_seed000(runs[cols[0]][0], img)]
    pngs.append(plot_seed000_adaptation({k: runs[k][0] for k in cols[:2]}, img))
    ph = R.seed000_physics(sc)
    s, sa, sr = (mets[k] for k in cols)

    def ev(m, i, key, fmt=".3f"):
        evs = m["events"]
        return _f(evs[i][key], fmt) if len(evs) > i else "-"

    def row(label, paper, key_fn):
        return f"| {label} | {paper} | " + " | ".join(key_fn(mets[k]) for k in cols) + " |"

    pk, dp = P["pick"], P["drop"]
    lines = [
        "## Seed 000: dtac on seed-uuv, the sampling mission (`seed000-sampling`, `seed000-adaptive`)",
        "",
        "Fig. 2's mission, scaled: a loop 1 m deep, O -> A (6, 0) -> A' 3 m deep -> A -> B (6, 6) -> B' ->"
        " B ->"
        " (0, 6) -> O at 0.25 m/s (section 7.1), 3 s rests only at A' and B' (the paper's \"short periods of"
        " rest\"; the other corners are passed without stopping, issue 20's guidance), +10 kgf at A' placed"
        " at"
        " (0.6, 0, 0.25) m as (86) implies (a pitch trim moment of"
        f" {ph['moment']:.1f} N m with the sample's 4 L of buoyancy), -20 kgf at B' (87), added-mass changes"
        " (88), (89). Case-study gains (90)-(91), h = 0.2 s, lower bound (85), U_i = 0 at the start, 0.2"
        " rad off"
        " in roll, pitch and yaw at t = 0 (Fig. 3's start-up column), the vehicle file's sensor noise (2 cm /"
        " 1 cm/s navigation fix), ideal thrusters (`hil/scenarios/vehicles/seed-uuv-ideal.toml`: the paper"
        " applies the control through a zero-order hold to the ODE). Fig. 2 has 20 m legs and 5 m / 10 m"
        " dives"
        " with the events near 420 s and 1050 s; we fly 6 m legs and 2 m dives (events near 33 s and 78 s):"
        " Figs. 3-6 measure the start-up and the 20 s after each mass change, the straight cruise between"
        " them"
        " only adds run time (each test runs two noise seeds), and 20 m legs at 0.25 m/s would put A' at"
        " ~100 s, not 420 s, so Fig. 2's times cannot be rebuilt from the text anyway (the scenario file's"
        " header).",
        "",
        "Columns: the paper's gains at its h = 0.2 s; `seed000-adaptive`, the same mission at h = 0.1 s"
        " with the"
        " same gains (h Kp = h K*_v = I/2, where the adaptive law takes part); the paper's h on seed-uuv's"
        " vehicle file with its assumed 0.1 s motor lag and 5/s rate limit (the realistic plant). Peaks in a"
        ' 20 s window after each event; "added" = the peak minus the same DOF\'s largest error elsewhere in'
        " the run after 5 s (the noise floor: the paper gives no noise figures, our 2 cm fix sets a floor of"
        f" {max(s['floor_m']):.3f} m / {max(s['floor_rad']):.3f} rad here). Fig. 3's peaks are read to one"
        " tick of its axes.",
        "",
        "| figure of merit | paper (Figs. 3, 5, 6) | " + " | ".join(cols) + " |",
        "|---|---|" + "---|" * len(cols),
        row(
            "start-up transient (errors inside 5 cm / 0.05 rad), s",
            "about 5 s",
            lambda m: _f(m["startup_s"], ".2f"),
        ),
        row(
            "pick-up at A': peak position / attitude error",
            f"{pk['pos_err_m']:g} m / {pk['att_err_rad']:g} rad",
            lambda m: f"{ev(m, 0, 'pos_max_m')} m / {ev(m, 0, 'att_max_rad')} rad",
        ),
        row(
            "pick-up: error added over the floor (position / attitude)",
            f"<= {pk['pos_err_m'] + pk['tick_m']:g} m / {pk['att_err_rad'] + pk['tick_rad']:g} rad",
            lambda m: f"{ev(m, 0, 'pos_added_m')} m / {ev(m, 0, 'att_added_rad')} rad",
        ),
        row(
            "deposit at B': peak position / attitude error",
            f"{dp['pos_err_m']:g} m / {dp['att_err_rad']:g} rad",
            lambda m: f"{ev(m, 1, 'pos_max_m')} m / {ev(m, 1, 'att_max_rad')} rad",
        ),
        row(
            "deposit: error added over the floor",
            f"<= {dp['pos_err_m'] + dp['tick_m']:g} m / {dp['att_err_rad'] + dp['tick_rad']:g} rad",
            lambda m: f"{ev(m, 1, 'pos_added_m')} m / {ev(m, 1, 'att_added_rad')} rad",
        ),
        row(
            "t5 (vertical) thrust change at A' / B', N; half of it after (s)",
            "reacts at once",
            lambda m: (
                f"{ev(m, 0, 'thrust_vertical_change_n', '.1f')} /"
                f" {ev(m, 1, 'thrust_vertical_change_n', '.1f')};"
                f" {ev(m, 0, 'thrust_vertical_react_s', '.2f')} /"
                f" {ev(m, 1, 'thrust_vertical_react_s', '.2f')}"
            ),
        ),
        "| position RMSE over the mission, m | - | " + " | ".join(_f(rmse[k], ".4f") for k in cols) + " |",
        row(
            "fallback (72) rate; max ||U_8||_F; ||U|| at the end",
            "Fig. 6: U_8 moves",
            lambda m: (
                f"{_f(m.get('fallback_rate'), '.3f')}; {_f(m.get('u8_norm_max'), '.2g')};"
                f" {_f(m.get('u_norm_end'), '.2g')}"
            ),
        ),
        "",
        f"![seed000](img/{pngs[0].name})",
        "",
        f"![seed000 Fig. 6](img/{pngs[1].name})",
        "",
        "Rests only at A' and B' (issue 20: waypoints are passed unless the item asks for a hold) against 3 s"
        " at every waypoint on the same seed: position RMSE"
        f" {_f(rmse[cols[0]], '.4f')} m against {_f(m_every['position_rmse_m'], '.4f')} m; pick-up peak"
        f" {ev(s, 0, 'pos_max_m')} m / {ev(s, 0, 'att_max_rad')} rad against"
        f" {ev(s_every, 0, 'pos_max_m')} m / {ev(s_every, 0, 'att_max_rad')} rad; deposit"
        f" {ev(s, 1, 'pos_max_m')} m / {ev(s, 1, 'att_max_rad')} rad against {ev(s_every, 1, 'pos_max_m')}"
        " m /"
        f" {ev(s_every, 1, 'att_max_rad')} rad. The mission ends earlier (the reference reaches O"
        f" {n_unheld * 3.0:.0f} s sooner); the events' figures move with the timing: each mass change falls"
        " at another point within the 0.2 s sample, which sets the open-loop drift (below).",
        "",
        "What reproduced:",
        f"- The start-up: the 0.2 rad attitude offsets are gone in {_f(s['startup_s'], '.2f')} s (paper:"
        " about"
        " 5 s, its longest transient). With U_i = 0 the law in its fallback form (72) is a one-sample"
        " correction, so nothing has to be learnt first.",
        f"- The pick-up's position error stays at the noise floor (added {ev(s, 0, 'pos_added_m')} m), and"
        " both"
        ' thrusters take their new level within one or two samples ("immediately").',
        f"- The deposit's attitude: added {ev(s, 1, 'att_added_rad')} rad over the floor (Fig. 3: 0.01 rad,"
        " read to 5 mrad).",
        "- At h = 0.1 s (`seed000-adaptive`) the error each event adds is within Fig. 3's peaks in every DOF"
        f" (pick-up {ev(sa, 0, 'pos_added_m')} m / {ev(sa, 0, 'att_added_rad')} rad, deposit"
        f" {ev(sa, 1, 'pos_added_m')} m / {ev(sa, 1, 'att_added_rad')} rad), the real roots (46) are used"
        f" (fallback rate {_f(sa.get('fallback_rate'), '.3f')}) and the U_i move (Fig. 6 plot). Their norms"
        f" stay small (max ||U_8||_F {_f(sa.get('u8_norm_max'), '.2g')}, all U_i together"
        f" {_f(sa.get('u_norm_end'), '.2g')} at the end; U_14, U_15, the restoring terms, move most) against"
        " ideal values of tens to hundreds (-D, -C_i, -B): with Gamma_i = I (91) the gradient (57) carries"
        " M_lo^-1 twice, so the tracking still comes from p_hat (45), not from a learnt model. Fig. 6's"
        " scale is not in the text, so we cannot say whether the paper's U_8 moved more.",
        "",
        "What did not, with the measured reason:",
        f"- The pick-up's pitch at h = 0.2 s: {ev(s, 0, 'att_max_rad')} rad against Fig. 3's 0.02 rad. The"
        f" sample's {ph['moment']:.1f} N m acts open-loop until the next sample measures it through p_hat"
        f" (45), and one more sample corrects it: on {ph['iy']:.1f} kg m^2 that is between"
        f" {ph['pitch_1h']:.3f} rad (one sample) and {ph['pitch_2h']:.3f} rad (two). The reference plant of"
        " tests/autopilot/control/test_dtac_reference_plant.py (the paper's equations, no simulator, no"
        " noise, the sample without buoyancy) checks the same response against a one-DOF loop and these"
        " bounds. The bound scales with h^2: at h = 0.1 s the peak is"
        f" {ev(sa, 0, 'att_max_rad')} rad. So Fig. 3's 0.02 rad at h = 0.2 s needs a smaller moment (a"
        " sample nearer CO than (86) implies) or a larger pitch inertia than the paper's numbers give us.",
        f"- The deposit's heave at h = 0.2 s: {ev(s, 1, 'pos_max_m')} m against 0.02 m. The"
        f" {ph['force']:.0f} N released drift {ph['heave_1h']:.3f}-{ph['heave_2h']:.3f} m over one to two"
        " samples, and the loop then rings: in the fallback form the heave loop's poles depend on"
        f" M_z / M_lo,z, which seed-uuv's chosen heave added mass (110 kg) makes {ph['ratio_z0']:.1f}; the"
        f" largest |pole| is {ph['pole_z0']:.3f} before the pick-up, {ph['pole_z_pick']:.3f} with the sample"
        f" and {ph['pole_z_drop']:.3f} after the deposit (per sample; > 1 is a growing oscillation that the"
        f" quadratic damping bounds; pitch: {ph['pole_pitch']:.3f}). At M_z / M_lo,z = 1.5 it would be"
        f" {ph['pole_z_15']:.2f}. The paper's vehicle model (Jordan and Bustamante 2009c) is not available:"
        " its added mass in heave is the likely difference.",
        "- Fig. 6 at the paper's gains: the U_i never move (norm"
        f" {_f(s.get('u_norm_end'), '.1g')}). With the corrected b of (43), h Kp = h K*_v = I makes"
        " b'b - 4ac = -4 h^2 |e_n+1|^2 on every sample, so (72) is taken, tau depends on no U_i and the"
        " gradient (57) is zero (READINGS.md; autopilot/control/dtac.py derives the general form,"
        " (b'b - 4ac)/(4h^2) = |(I - h K*_v) w|^2 + |(I - h Kp) e|^2 - |e_n+1|^2). The controller's recipe on"
        " other vehicles therefore uses h Kp = h K*_v = I/2.",
        f"- The realistic plant (last column): with the 0.1 s motor lag the same law oscillates (RMSE"
        f" {_f(rmse[cols[2]], '.3f')} m against {_f(rmse[cols[0]], '.3f')} m on ideal thrusters; pick-up"
        f" {ev(sr, 0, 'pos_max_m')} m / {ev(sr, 0, 'att_max_rad')} rad): the one-sample correction assumes"
        " the"
        " thrust it asked for is applied over the whole sample. That is why the scenario uses ideal"
        " thrusters, as the paper does.",
        "",
    ]
    out = {"seed000": s, "seed000_adaptive": sa, "seed000_realistic": sr, "seed000_physics": ph}
    if not quick:
        sweeps = {
            "estimator": R.seed000_h_sweep(feedback="estimate"),
            "true state": R.seed000_h_sweep(feedback="truth"),
        }
        out["seed000_sweeps"] = sweeps
        pngs.append(plot_h_sweep(sweeps, img))
        lines += [
            "### Section 5.5: the sweep over h (the mission's first 65 s, through the pick-up)",
            "",
            "Verdict: holds = max position error <= 0.05 m and attitude <= 0.05 rad after 5 s (the paper's"
            ' "a few centimeters or a few hundredths of a radian"); lost = off the path by more than the'
            " vehicle's length (1 m) or an attitude error past 30 deg (where seed 001 says J's norm rises"
            " considerably); degraded = bounded, in between. The same plant and noise seed through the"
            " autopilot's estimator and with the true state (no noise).",
            "",
            "| h (s) | estimator: max position (m) / attitude (rad) | fallback rate | verdict |"
            " true state: max position / attitude | fallback rate | verdict |",
            "|---|---|---|---|---|---|---|",
        ]
        for re_, rt in zip(sweeps["estimator"], sweeps["true state"], strict=True):
            if "refused" in re_:
                lines.append(f"| {re_['h_s']:g} | refused: {re_['refused']} | | | | | |")
                continue
            cells = []
            for r_ in (re_, rt):
                cells += [
                    f"{_f(r_['pos_max_m'], '.3f')} / {_f(r_['att_max_rad'], '.3f')} ({r_['att_dof']})",
                    _f(r_["fallback_rate"], ".2f"),
                    r_["verdict"],
                ]
            lines.append(f"| {re_['h_s']:g} | " + " | ".join(cells) + " |")
        est = {r_["h_s"]: r_ for r_ in sweeps["estimator"] if "refused" not in r_}
        tru = {r_["h_s"]: r_ for r_ in sweeps["true state"] if "refused" not in r_}
        worst_h = max(est, key=lambda h: est[h]["att_max_rad"])
        first_bad = min((h for h in est if est[h]["verdict"] != "holds"), default=None)
        same = [h for h in est if h in tru and est[h]["verdict"] == tru[h]["verdict"]]
        same_txt = "at every h" if len(same) == len(est) else f"at {len(same)} of the {len(est)} h"
        dofs = sorted({est[h]["att_dof"] for h in est if h >= 0.1})
        e28, t28 = est.get(0.28, {}), tru.get(0.28, {})
        lines += [
            "",
            f"![h sweep](img/{pngs[-1].name})",
            "",
            "The gain conditions (67)-(69) refuse h >= 2/Kp = 0.4 s. Below that the loop is not lost at any h"
            f" (nothing diverges), but it no longer holds from h = {_f(first_bad, 'g')} s (at the paper's"
            " 0.2 s by the pick-up's pitch alone, above): the attitude error peaks at"
            f" h = {worst_h:g} s ({_f(est[worst_h]['att_max_rad'], '.2f')} rad with the estimator,"
            f" {_f(tru[worst_h]['att_max_rad'], '.2f')} rad with the true state), in {', '.join(dofs)} at"
            " every h from 0.1 s, right after the pick-up. The growth is the open-loop drift of the sample's"
            " moment over one to two samples (~h^2); it is not monotone because the pick-up falls at a"
            " different point within the sample, and the real branch (46) and the fallback (72) alternate"
            " differently, at each h. READINGS.md reported the loop lost from h = 0.28 s. Measured here, the"
            f" true state (no noise, no estimator) and the estimator give the same verdict {same_txt} (at"
            f" 0.28 s: {e28.get('verdict', '-')} / {t28.get('verdict', '-')}, attitude"
            f" {_f(e28.get('att_max_rad'), '.3f')} / {_f(t28.get('att_max_rad'), '.3f')} rad), so noise is"
            " not"
            " why that loss does not appear here: the plant is. READINGS' simulation was not this plant (its"
            " vehicle and thrust limits are not recorded); the heave loop's margin above (|pole| near 1)"
            " shows how close the law is to losing a plant with more heave added mass or less damping.",
            "",
        ]
    return "\n".join(lines), out


def _seed002_runs(kind: str, quick: bool) -> dict[str, Any]:
    runs = {"l1": R.run(f"seed002-{kind}", controller="l1")[0]}
    if kind == "nominal":
        runs["l1, true state"] = R.run(f"seed002-{kind}", controller="l1", feedback="truth")[0]
    runs["ansf"] = R.run(f"seed002-{kind}", controller="ansf")[0]
    if not quick:
        runs["ansf K_D=2 (ours)"] = R.run(f"seed002-{kind}", controller="ansf", gains=ANSF_STABLE)[0]
    return runs


def _seed002_plant_rows(shipped: dict[str, Any], quick: bool) -> tuple[list[str], dict[str, Any]]:
    """ANSF on the shipped ac-rov (box skin friction) and on ac-rov with Table 1's initial estimates as its
    damping (exact cancellation at the start), nominal scenario: one table row per plant and gains."""
    t1 = R.vehicle_variant(load_scenario("seed002-nominal"), R.ACROV_TABLE1_DAMPING, "table1-damping")
    rows = [("shipped: Zw 0.025, Mq 5e-5 (skin friction)", "Table 1", shipped["ansf"])]
    out: dict[str, Any] = {}
    r = R.run(t1, controller="ansf")[0]
    rows.append(
        (
            "Zw 0.2, Mq 0.01 (Table 1's initial estimates)",
            "Table 1",
            R.seed002_metrics(r.arrays, r.events, "nominal"),
        )
    )
    if not quick:
        rows.insert(1, ("shipped", "K_D = 2 (ours)", shipped["ansf K_D=2 (ours)"]))
        r = R.run(t1, controller="ansf", gains=ANSF_STABLE)[0]
        rows.append(
            (
                "Table 1's initial estimates",
                "K_D = 2 (ours)",
                R.seed002_metrics(r.arrays, r.events, "nominal"),
            )
        )
    lines = [
        "#### ANSF and the plant's damping (nominal)",
        "",
        "| plant linear damping | gains | z settling (s) | z overshoot (%) | z RMSE (m) | theta settling (s)"
        " | theta overshoot (%) | theta RMSE (deg) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for plant, gains, m in rows:
        lines.append(
            f"| {plant} | {gains} | {_f(m['z']['settling_s'], '.1f')} |"
            f" {_f(m['z']['overshoot_pct'], '.1f')} |"
            f" {_f(m['z']['rmse'], '.3f')} | {_f(m['theta']['settling_s'], '.1f')} |"
            f" {_f(m['theta']['overshoot_pct'], '.1f')} | {_f(m['theta']['rmse'], '.2f', DEG)} |"
        )
        out[f"{plant} / {gains}"] = m
    return [*lines, ""], out


def section_seed002(img: Path, quick: bool) -> tuple[str, dict]:
    # long: one section of docs/results.md, its text in reading order beside the numbers it quotes
    dur = load_scenario("seed002-nominal").duration_s
    lines = [
        "## Seed 002: L1 and ANSF on ac-rov, depth and pitch (Table 3)",
        "",
        "Scenarios `seed002-nominal` (depth from the float depth 0.095 m to 0.8 m in 40 s; pitch 0 -> 10 deg"
        " from t = 100 s in 40 s), `seed002-kick` (depth 0.8 m, pitch 0, 2 N down for 1 s at t = 120 s; the"
        " paper kicks at 245 s, we kick earlier to keep the run short - L1 is at rest by then) and"
        " `seed002-buoyancy` (the nominal ramps with +0.2 N of buoyancy from the start). Each run starts as"
        " the paper's vehicle does: floating at rest at the surface (our free surface,"
        " vehicle_sim.physics.surface: the centre 0.095 m deep with W / B of the 0.203 m hull submerged), the"
        " reference starting there. Table 2 / Table 1 gains, estimates as the paper starts them. The"
        " autopilot's estimator unless a column says `true state`. Settling: from the ramp start until"
        " |y - final| stays within 5 % of the final value (0.04 m; pitch 0.5 deg). Overshoot in % of the"
        " step: the largest excursion past the final set-point or, on the way in, past the moving reference;"
        " after the kick in % of the kick's peak error. RMSE as the paper computes it (READINGS.md):"
        f" RMS(y - final set-point) over the whole run ({dur:g} s for nominal and buoyancy: both ramps and"
        " 60 s after the pitch ramp's end) or from the kick to the end (kick); the paper does not give"
        " its run length, and this RMSE depends on it, so the row `RMSE of the reference` gives what"
        " perfect tracking would score over our run. Recovery: from the kick until the depth stays within"
        " 0.04 m.",
        "",
    ]
    out: dict[str, Any] = {}
    for kind in ("nominal", "kick", "buoyancy"):
        runs = _seed002_runs(kind, quick)
        pngs = plot_seed002(kind, runs, img)
        ms = {name: R.seed002_metrics(r.arrays, r.events, kind) for name, r in runs.items()}
        out[kind] = ms
        paper = R.SEED002_TABLE3[kind]
        t_key = "recovery_s" if kind == "kick" else "settling_s"
        t_name = "recovery time (s)" if kind == "kick" else "settling time (s)"
        lines += [f"### {kind}", "", "| | " + " | ".join(f"{n} z | {n} theta" for n in ms) + " |",
                  "|---|" + "---|---|" * len(ms)]  # fmt: skip

        def cells(metric, scale_th=1.0, fmt=".3g", ms=ms, paper=paper):
            c = []
            for n, m in ms.items():
                key = "ansf" if n.startswith("ansf") else "l1"
                for d, sc in (("z", 1.0), ("theta", scale_th)):
                    p = paper[key][d].get(metric)
                    c.append(f"{_f(m[d][metric], fmt, sc)} ({_f(p, fmt, sc) if p is not None else '-'})")
            return " | ".join(c)

        lines.append(f"| {t_name}: ours (paper) | {cells(t_key, 1.0, '.1f')} |")
        lines.append(f"| max overshoot (%) | {cells('overshoot_pct', 1.0, '.1f')} |")
        lines.append(f"| RMSE (m; deg) | {cells('rmse', DEG, '.3g')} |")
        if kind != "kick":
            lines.append(
                "| RMSE of the reference (perfect tracking) | "
                + " | ".join(
                    f"{_f(m['z']['rmse_ref'], '.3g')} | {_f(m['theta']['rmse_ref'], '.3g', DEG)}"
                    for m in ms.values()
                )
                + " |"
            )
        if kind == "kick":
            lines.append(
                "| kick peak error (m; deg) | "
                + " | ".join(
                    f"{_f(m['z']['peak'], '.3f')} | {_f(m['theta']['peak'], '.2f', DEG)}" for m in ms.values()
                )
                + " |"
            )
        lines += ["", f"![seed002 {kind}](img/{pngs.name})", ""]
        if kind == "nominal":
            plant_lines, plant = _seed002_plant_rows(ms, quick)
            lines += plant_lines
            out["plant"] = plant
    l1n, l1b, l1t = out["nominal"]["l1"], out["buoyancy"]["l1"], out["nominal"]["l1, true state"]
    an, ab = out["nominal"]["ansf"], out["buoyancy"]["ansf"]
    t1 = out["plant"]["Zw 0.2, Mq 0.01 (Table 1's initial estimates) / Table 1"]
    kl = out["kick"]["l1"]
    th_floor, th_paper = l1n["theta"]["rmse_ref"], R.SEED002_TABLE3["nominal"]["l1"]["theta"]["rmse"]
    kd2 = out["nominal"].get("ansf K_D=2 (ours)")
    kd2_text = (
        " The rows `ansf K_D=2 (ours)` (not the paper's gains) show the law with the Routh condition met: the"
        f" depth settles ({_f(kd2['z']['settling_s'], '.1f')} s), the pitch still overshoots"
        f" ({_f(kd2['theta']['overshoot_pct'], '.0f')} %) and does not settle within 0.5 deg."
        if kd2
        else ""
    )
    lines += [
        "What reproduced: L1 settles in depth faster than the paper's 75 s"
        f" ({_f(l1n['z']['settling_s'], '.1f')} s) without significant overshoot"
        f" ({_f(l1n['z']['overshoot_pct'], '.1f')} %, the estimator's 3 mm depth noise past the reference),"
        " recovers from the kick faster than ANSF, and its response does not change with the buoyancy (depth"
        f" settling {_f(l1b['z']['settling_s'], '.1f')} s against {_f(l1n['z']['settling_s'], '.1f')} s"
        " nominal) - the paper's main finding. Its depth RMSE is the paper's"
        f" ({_f(l1n['z']['rmse'], '.3f')} m against 0.244 m; buoyancy {_f(l1b['z']['rmse'], '.3f')} against"
        " 0.261 m), but most of it is the ramp itself: perfect tracking would score"
        f" {_f(l1n['z']['rmse_ref'], '.3f')} m over our run. The estimator and the true state give the same"
        f" depth figures within a few %: settling {_f(l1n['z']['settling_s'], '.1f')} /"
        f" {_f(l1t['z']['settling_s'], '.1f')} s, RMSE {_f(l1n['z']['rmse'], '.3f')} /"
        f" {_f(l1t['z']['rmse'], '.3f')} m (the float start leaves no start-up transient for the estimator).",
        "",
        "What did not, and why:",
        f"- L1's pitch settles in {_f(l1n['theta']['settling_s'], '.1f')} s after the ramp start, not the"
        " paper's 40 s (= the ramp's end): our k_m (double pole at 0.5 rad/s, chosen: the paper gives none)"
        " and the missing ramp feed-forward in (30) leave a 2-3 deg lag during the ramp.",
        f"- Pitch RMSE: {_f(l1n['theta']['rmse'], '.2f', DEG)} deg against the paper's 5.1 deg, but perfect"
        f" tracking alone would score {_f(th_floor, '.2f', DEG)} deg over our {dur:g} s (the pitch is held at"
        " 0 for the first 100 s against a final 10 deg): the figure measures the run's length more than the"
        " law. Measured this way the paper's 5.1 deg needs a run of about"
        f" {dur * (th_floor / th_paper) ** 2:.0f} s with perfect tracking; the paper does not give its run"
        " length (its kick at 245 s suggests runs longer than ours).",
        "- ANSF with Table 1's gains does not settle: K_D K_P < K_I on both DOFs, so the integral loop is"
        " unstable and the depth limit-cycles (held by the quadratic damping;"
        f" overshoot {_f(an['z']['overshoot_pct'], '.0f')} %, RMSE {_f(an['z']['rmse'], '.3f')} m; with the"
        f" buoyancy change {_f(ab['z']['rmse'], '.3f')} m). The plant's damping is ours, so the table above"
        " runs ANSF on two plants: the shipped ac-rov, whose linear damping is the box's laminar skin"
        " friction at these speeds (vehicles/ac-rov.toml; the form drag is its quadratic term), and one whose"
        " damping equals Table 1's initial estimates (ANSF then starts with exact cancellation). The limit"
        f" cycle is there on both (z overshoot {_f(an['z']['overshoot_pct'], '.0f')} % and"
        f" {_f(t1['z']['overshoot_pct'], '.0f')} %): it is the gains, not the cancellation. The paper's ANSF"
        " settled in 85 s, so its gains must be scaled differently from the printed ones or its pool loop had"
        " damping we do not model." + kd2_text,
        f"- The kick: our 2 N x 1 s kick gives {_f(kl['z']['peak'], '.2f')} m with L1 (paper: 15 cm); L1"
        f" recovers in {_f(kl['z']['recovery_s'], '.1f')} s (paper: 10 s) and overshoots the set-point on"
        f" the way back by {_f(kl['z']['overshoot_pct'], '.0f')} % of the kick's peak (paper: 6 %; not"
        " investigated further: the filter C(s) = k / (s + k) of (30), k_z = 0.4 /s, is the slowest part of"
        " the loop). ANSF"
        " starts from its limit cycle, so its recovery time mostly measures the cycle. The paper's pitch"
        " overshoot, 50 % in both, was hit by its kick too; ours is a pure heave force.",
        "- Our simulator is easier than the pool in one respect: the controllers' model (M, D_l) is the"
        " vehicle file's exactly, with no thruster dead-band or tether.",
        "",
    ]
    return "\n".join(lines), out


def section_seed003(img: Path, quick: bool) -> tuple[str, dict]:
    # long: one section of docs/results.md, its text in reading order beside the numbers it quotes
    lines = [
        "## Seed 003: backstepping on auv-6dof, the sine path (Table 4)",
        "",
        "Scenarios `seed003-case1..4`: two periods of a sine (7.3 m peak to peak over 111 m north), 2 m deep,"
        " heading tangent to the path, 1 m/s after a 10 s ramp from rest (the paper gives no speed), 116 s."
        " Case 2: first-order Markov disturbances, Tb read as a time constant of 10^3 s, b0 = -a_n, the white"
        " noise read as unit-variance samples of a 0.01 s step (scenario comments); case 3: x5; case 4: a PID"
        " with the disturbance observer (33)-(34), `pid_dob` (autopilot/control/pid_dob.py: our baseline PID"
        " with its defaults, the model feed-forward M a_r + C(v) v_r + D(v) v_r + g, d_hat subtracted,"
        " per-DOF saturation as the paper's actuators (9)) - the paper's is a manually tuned nonlinear PID"
        " with an observer whose form and gains it does not give. Extra rows (not in the paper): `pid_dob`"
        " with the case 2 disturbances, and our baseline `pid` (no observer, no C(v) term) on case 4."
        " ITAE = integral of t |e| dt over the run"
        ' (m s^2, rad s^2). Full-state feedback (`feedback="truth"`, the paper\'s setting) unless noted; the'
        " last rows go through the autopilot's estimator with the scenario vehicle's fine navigation fix"
        " (10 Hz, 5 mm). With auv-6dof's own 1 Hz / 0.5 m fix the backstepping law saturates every actuator"
        " and the vehicle is lost (its derivative terms act on the estimate's jumps).",
        "",
        "| case | run | ITAE N | E | D | phi | theta | psi | max position error (m) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    out: dict[str, Any] = {}
    plot_runs = {}
    for case in (1, 2, 3, 4):
        p = R.SEED003_TABLE4[case]
        lines.append(f"| {case} | paper | " + " | ".join(f"{x:g}" for x in p) + " | - |")
        r, m = R.run(f"seed003-case{case}", feedback="truth")
        if case == 1:
            out["trim_z"] = float(np.mean(r.arrays["tau"][r.arrays["t"] > 20.0, 2]))
        it = R.seed003_itae(m)
        out[case] = {"itae": it, "pos_max": m["position_max_m"]}
        plot_runs[f"case {case}: {R.SEED003_CASES[case]}"] = r
        lines.append(
            f"| {case} | ours, true state | "
            + " | ".join(_f(x, ".3g") for x in it)
            + f" | {_f(m['position_max_m'], '.3g')} |"
        )
    for label, name, ctl in (
        ("2 (disturbances)", "seed003-case2", "pid_dob"),
        ("4", "seed003-case4", "pid"),
    ):
        _r, m = R.run(name, feedback="truth", controller=ctl)
        it = R.seed003_itae(m)
        out[f"{name}-{ctl}"] = {"itae": it, "pos_max": m["position_max_m"]}
        lines.append(
            f"| {label} | ours, `{ctl}`, true state | "
            + " | ".join(_f(x, ".3g") for x in it)
            + f" | {_f(m['position_max_m'], '.3g')} |"
        )
    for case in (1, 2):
        _r, m = R.run(f"seed003-case{case}")
        it = R.seed003_itae(m)
        out[f"{case}-est"] = {"itae": it, "pos_max": m["position_max_m"]}
        lines.append(
            f"| {case} | ours, estimator | "
            + " | ".join(_f(x, ".3g") for x in it)
            + f" | {_f(m['position_max_m'], '.3g')} |"
        )
    png = plot_seed003(plot_runs, img)
    c1, c2, c4 = out[1]["itae"], out[2]["itae"], out[4]["itae"]
    pd2, bp = out["seed003-case2-pid_dob"], out["seed003-case4-pid"]
    lines += [
        "",
        f"![seed003](img/{png.name})",
        "",
        "What reproduced: in cases 1 and 2 the backstepping law stays bounded and accurate (max position"
        " error"
        f" {_f(out[1]['pos_max'], '.3f')} m and {_f(out[2]['pos_max'], '.3f')} m); the ITAE of N is at or"
        " below"
        f" the paper's ({_f(c1[0], '.2f')} against 3.80; {_f(c2[0], '.2f')} against 4.87), and in N and E"
        f" the PID with observer (case 4) does worse than backstepping ({_f(c4[0], '.2f')} and"
        f" {_f(c4[1], '.2f')} against {_f(c1[0], '.2f')} and {_f(c1[1], '.2f')}), as in the paper.",
        "",
        "What did not, and why:",
        f"- E and psi: {_f(c1[1], '.2f')} and {_f(c1[5], '.2f')} against 1.02 and 0.19 in case 1. Our gains"
        " are"
        " our choice (the paper gives none; Lambda = 0.5/s, docs/controllers.md): the yaw loop lags the"
        " turning heading by up to 3 mrad, and ITAE weights late errors by t. Stiffer gains bring E to"
        " ~0.2-0.6"
        " (docs/controllers.md) - we did not tune them to meet the table.",
        f"- Case 3 (x5 disturbances): lost here (max position error {_f(out[3]['pos_max'], '.3g')} m),"
        " bounded in the paper. The heave channel runs out of thrust: auv-6dof (Prestero's REMUS, B = 306 N"
        f" against W = 299 N) needs {_f(out['trim_z'], '.2f')} N of heave just to stay at 2 m (case 1, mean"
        " after 20 s), and the x5 bias adds 2.35 N (b0 = -5 a_n) plus its random walk, against a limit of"
        " 9.49 N: the heave actuator sits at its limit from 0.5 s on, the observer's estimate cannot be"
        " cancelled and the vehicle surfaces. Either the paper's vehicle was trimmed nearer neutral or its"
        " disturbance was smaller than our reading; we did not re-trim the vehicle to make the case pass.",
        f"- Case 4: the paper's PID ITAE (N 166, E 643, psi 340) is far above ours ({_f(c4[0], '.3g')},"
        f" {_f(c4[1], '.3g')}, {_f(c4[5], '.3g')}; max position error {_f(out[4]['pos_max'], '.3f')} m), and"
        f" our PID's heading ITAE is even below our backstepping's ({_f(c4[5], '.2f')} against"
        f" {_f(c1[5], '.2f')}, whose Lambda = 0.5/s lags the turns). The paper does not say what its PID"
        " was; ours has the full model feed-forward and the observer, which is what makes it good. With the"
        f" case 2 disturbances it stays bounded too (max error {_f(pd2['pos_max'], '.3f')} m; the paper:"
        " unstable). Without the observer and the C(v) v_r term (our baseline `pid`) the path is lost"
        f" (max error {_f(bp['pos_max'], '.3g')} m): on REMUS the Munk moment of C_A(v) v exceeds the"
        " 4.75 N m yaw actuator at 0.2 m/s of sway, the heading diverges after the first turn. So the"
        " ranking holds for a PID without model knowledge; a model-based PID with the same observer is"
        " close to backstepping here.",
        "- Through the estimator (last rows) the ITAE is 50-100x the paper's: navigation noise and the"
        " estimator's lag, not the law, dominate. The paper simulates perfect state knowledge; our case 1"
        " with"
        " the true state has the controller's exact model and no disturbance, which is easier than any real"
        " vehicle.",
        "",
    ]
    return "\n".join(lines), out


def section_seed004_lag(img: Path, quick: bool) -> tuple[str, dict]:
    """The seed 004 law on plants with a slower motor than quad-x's 0.02 s (hil.papers.seed004)."""
    rows = motor_lag_sweep()
    lines = [
        "## Multicopter (seed 004): the motor lag the law needs",
        "",
        "quad-x's motor time constant is 0.02 s (vehicles/quad-x.toml; chosen, the paper models no motor):"
        " a plant choice, and a fast motor for a 10 kg quadrotor. The calm delivery"
        " (`seed004-delivery-calm`'s main run: stsmc, STS_DIST = 1) on slower motors, the controller's"
        " rotor-lag model told the plant's T (as the vehicle file would tell it) or kept at 0.02 s."
        " Convergence: s after each release until the mass estimate stays within 5 % (never = not before"
        " the next release or the end).",
        "",
        "| plant motor T (s) | controller's T (s) | RMSE x / y / z (m) | mass convergence (s) |"
        " max tilt (rad) |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        head = f"| {r['plant_t_s']:g} | {r['controller_t_s']:g} |"
        if "lost" in r:
            lines.append(f"{head} lost: {r['lost']} | - | - |")
            continue
        e, conv = (
            r["rmse"],
            ", ".join("never" if not math.isfinite(c) else f"{c:.2f}" for c in r["convergence_s"]),
        )
        lines.append(
            f"{head} {e['x']:.3f} / {e['y']:.3f} / {e['z']:.3f} | {conv} | {r['max_tilt_rad']:.3f} |"
        )

    def cases(sel) -> str:
        told = [f"{r['plant_t_s']:g} s (model {r['controller_t_s']:g} s)" for r in rows if sel(r)]
        return ", ".join(told) or "none"

    def conv_ok(r) -> bool:
        return "lost" not in r and all(math.isfinite(c) for c in r["convergence_s"])

    lines += [
        "",
        f"Every release identified within 5 %: {cases(conv_ok)}. Tracking held but the mass estimate did not"
        f" converge: {cases(lambda r: 'lost' not in r and not conv_ok(r))}. Lost:"
        f" {cases(lambda r: 'lost' in r)}. So the law needs its rotor-lag model to match the motor, and a"
        " motor not much slower than the shipped one.",
        "",
    ]
    return "\n".join(lines), {"seed004_lag": rows}


#: the altitude channel's convergence times after the three releases in shared/seeds/READINGS.md (s)
READINGS_CONVERGENCE_S = (0.44, 1.30, 0.77)
SEED004_BLOCK = "seed004 in-process"


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100.0 * x:.1f} %"


def _conv(c: list[float] | None) -> str:
    return "-" if c is None else ", ".join("never" if not math.isfinite(v) else f"{v:.2f}" for v in c)


def section_seed004_delivery() -> tuple[str, dict]:
    """The in-process seed-004 delivery table of docs/multicopter.md (hil.papers.seed004.delivery_table) and
    the sentences that quote it; returns the Markdown block (written between markers by write_marked)."""
    rows = delivery_table()
    by = {r["label"]: r for r in rows}
    lines = [
        "| run | RMSE x / y / z (m) | convergence (s) | max err per window |",
        "|---|---|---|---|",
    ]
    for r in rows:
        e = r["rmse"]
        errs = "-" if r["max_err"] is None else ", ".join(_pct(x) for x in r["max_err"])
        lines.append(
            f"| {r['label']} | {e['x']:.3f} / {e['y']:.3f} / {e['z']:.3f} | {_conv(r['convergence_s'])} |"
            f" {errs} |"
        )
    paper = by["paper wind, adaptive (the paper)"]
    obs = by["paper wind, adaptive + release observer (STS_DIST = 1)"]
    calm = by["calm, adaptive, m_hat(0) = 9.46"]
    log = paper["log"]
    g = 9.81

    def bias(t: float) -> tuple[float, float, float, float]:
        k = int(np.argmin(np.abs(log.t - t)))
        m, w8 = float(log.m_true[k]), float(log.w8_true[k])
        return m, w8, float(log.m_hat[k]), m * (1.0 - w8 / g)

    m16, w16, h16, p16 = bias(16.0)
    m7, w7, h7, p7 = bias(7.0)
    lines += [
        "",
        "(STS_DIST = 1 rows: the main runs of `hil scenario run seed004-delivery` and"
        " `seed004-delivery-calm`, m_hat(0) = 2.45; their run folders hold metrics.json and report.md.)",
        "",
        f"READINGS.md's altitude-channel convergence times ({_conv(list(READINGS_CONVERGENCE_S))} s)"
        f" against the full 6-DOF loop (calm, m_hat(0) = 9.46): {_conv(calm['convergence_s'])} s.",
        "",
        "**Wind bias.** The paper's estimator (16) alone follows m (1 - w8/g): at t = 16 s"
        f" (m = {m16:.2f} kg, w8 = {w16:+.2f} m/s^2) it reads {h16:.2f} kg against m (1 - w8/g) ="
        f" {p16:.2f} kg; at t = 7 s (w8 = {w7:+.2f} m/s^2) {h7:.2f} against {p7:.2f}. So the paper's"
        ' "exact adaptation despite additive perturbations" does not hold for (16) alone. With the release'
        f" observer (STS_DIST = 1) the worst error per window in the paper's wind is"
        f" {_pct(max(obs['max_err']))} (the paper's estimator: {_pct(max(paper['max_err']))}), convergence"
        f" {_conv(obs['convergence_s'])} s.",
    ]
    nums = {
        "seed004_delivery": [{k: v for k, v in r.items() if k != "log"} for r in rows],
        "seed004_wind_bias": {"t16": (m16, w16, h16, p16), "t7": (m7, w7, h7, p7)},
        "seed004_releases_s": list(RELEASE_TIMES),
    }
    return "\n".join(lines), nums


def _marked_span(path: Path, name: str) -> tuple[str, int, int]:
    """path's text and the span between its NAME markers; ValueError when the file or a marker is missing."""
    start = f"<!-- generated by python -m hil.papers.results: {name} -->"
    end = f"<!-- end generated: {name} -->"
    try:
        doc = path.read_text()
    except OSError as e:
        raise ValueError(f"{path}: cannot read ({e.strerror})") from None
    i, j = doc.find(start), doc.find(end)
    if i < 0 or j < i or doc.count(start) != 1:
        raise ValueError(f"{path}: needs exactly one '{start}' ... '{end}' block")
    return doc, i + len(start), j


def write_marked(path: Path, name: str, text: str) -> None:
    """Replace the lines between `<!-- generated by python -m hil.papers.results: NAME -->` and
    `<!-- end generated: NAME -->` in path with text (the markers and the rest of the file stay); ValueError
    when the markers are missing."""
    doc, i, j = _marked_span(path, name)
    path.write_text(doc[:i] + "\n" + text.rstrip("\n") + "\n" + doc[j:])


HEADER = """# Results: the seeds' scenarios reproduced (issue 5)

Regenerate with `python -m hil.papers.results` (deterministic; about {minutes} min on this machine, most of it
the HIL-path comparison at the end; `--hil-s 0` skips it).
Compare controllers on one scenario: `hil compare SCENARIO --controllers pid,dtac,l1,ansf,backstepping`.
Controllers: docs/controllers.md. Scenarios: hil/scenarios/seed*.toml (each file's comments give the choices
the papers leave open). Tests: tests/integration/test_seed*_reproductions.py (one file per seed; the HIL-path
checks in test_seed_reproductions.py) assert each row below with the tolerance and its reason written in the
test, or, where a finding does not reproduce, the band of what we measure, on two noise seeds.

Every scenario also runs through the full HIL path (simulator and autopilot processes, MAVLink HIL link +
mcast CAN, lockstep): the last section compares the two paths scenario by scenario. Reference paths go to the
autopilot as OFFBOARD set-points over MAVLink (SET_POSITION_TARGET_LOCAL_NED + SET_ATTITUDE_TARGET, stamped
with sim time; docs/controllers.md), the same messages the in-process path decodes.

"""


HIL_SCENARIOS = (
    "seed000-sampling", "seed002-nominal", "seed002-kick", "seed002-buoyancy",
    "seed003-case1", "seed003-case2", "seed003-case3", "seed003-case4",
)  # fmt: skip


def section_hil(max_s: float | None) -> tuple[str, dict]:
    """Each scenario in-process and through the HIL path (hil.run.hil_path: two processes, lockstep, MAVLink +
    mcast CAN), both with the autopilot's estimator: the largest relative difference of the per-DOF RMSE,
    ITAE and max error (the scenario's metric DOFs). max_s: cut each run to this many s (None = full)."""
    lines = [
        "## HIL path against in-process",
        "",
        "Each scenario through both paths with the autopilot's estimator (the HIL path has no full-state"
        " feedback; the seed 003 rows above with the true state are in-process only)"
        + ("" if max_s is None else f", each cut to its first {max_s:g} s")
        + ". Largest relative difference over the per-DOF RMSE, ITAE and max error of the scenario's metric"
        " DOFs; `late` = set-points that reached the autopilot after their control step (0: the HIL run saw"
        " exactly the in-process reference); wall times for the run itself (under a load of 6-9 on 2 cores)."
        " The position RMSE is over x, y and z: on ac-rov (seed 002; vertical thrusters only, x and y not"
        " controlled) the horizontal drift dominates it, the metrics compared are those of z and theta.",
        "",
        "| scenario | controller | s | position RMSE in-process / HIL (m) | largest rel. difference | late |"
        " wall in-process / HIL (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    out: dict[str, Any] = {}
    for name in HIL_SCENARIOS:
        sc = load_scenario(name)
        if max_s is not None and sc.duration_s > max_s:
            sc.duration_s = float(max_s)
            sc.text = re.sub(r"(?m)^duration_s = .*$", f"duration_s = {max_s}", sc.text)
        ri = run_inprocess(sc, progress=False)
        with tempfile.TemporaryDirectory(prefix="hil-results-") as d:
            rh = run_hil(sc, Path(d) / "hil", progress=False)
        mi = compute_metrics(ri.arrays, ri.events, sc.metrics.settle_band, sc.metrics.after_s)
        mh = compute_metrics(rh.arrays, rh.events, sc.metrics.settle_band, sc.metrics.after_s)
        worst = 0.0
        for dof in sc.metrics.dofs:
            for k in ("rmse", "itae", "max_abs"):
                a, b = mi["dof"][dof][k], mh["dof"][dof][k]
                if a is not None and b is not None and math.isfinite(a) and math.isfinite(b):
                    worst = max(worst, abs(b - a) / max(abs(a), 1e-12))
        late = rh.info.get("offboard", {}).get("late", "-") if sc.mission is None else "-"
        out[f"hil-{name}"] = {"worst_rel": worst, "late": late}
        lines.append(
            f"| {name} | {sc.controller.name} | {sc.duration_s:g} | {_f(mi['position_rmse_m'], '.4g')} /"
            f" {_f(mh['position_rmse_m'], '.4g')} | {worst:.2g} | {late} |"
            f" {ri.wall_s:.0f} / {rh.wall_s:.0f} |"
        )
    worst_all = max(v["worst_rel"] for v in out.values())
    lines += [
        "",
        f"Largest difference over all scenarios: {worst_all:.2g} (the issue asks for 1 %)."
        " Tests: `test_seed000_hil_path_matches_inprocess`, `test_reference_path_hil_matches_inprocess`"
        " (tests/integration/test_seed_reproductions.py, shortened runs).",
        "",
    ]
    return "\n".join(lines), out


POINTERS = """
## ArduSub SITL vs our controllers (same physics)

The BlueROV2 Heavy square mission flown by ArduSub 4.7.0-dev SITL (its own EKF and controllers, on
vehicle_sim's JSON face) and by our controllers: `docs/ardusub-results.md`, regenerated by
`python -m hil.papers.ardusub_compare --out docs/ardusub-results.md` (needs `ARDUSUB_BIN`).

## Multicopter (seed 004)

The quadrotor delivery with finite-time mass estimation: `docs/multicopter.md` (`hil scenario run
seed004-delivery`).
"""


def generate_seed004(multicopter: Path) -> dict[str, Any]:
    """Write the in-process delivery block of docs/multicopter.md (section_seed004_delivery); the numbers."""
    _marked_span(multicopter, SEED004_BLOCK)  # refuse before the ~20 s of runs
    text, nums = section_seed004_delivery()
    write_marked(multicopter, SEED004_BLOCK, text)
    return nums


def generate(
    out: Path, img: Path, quick: bool = False, hil_s: float | None = None, multicopter: Path | None = None
) -> dict[str, Any]:
    """Run every section, write the Markdown to out, the PNGs to img and the generated block of multicopter
    (default: multicopter.md beside out); return the numbers. hil_s: cut the HIL-path comparison runs to this
    many s (None = full scenarios, 0 = skip that section)."""
    img.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    parts, nums = [], {}
    sections = [section_seed000, section_seed002, section_seed003, section_seed004_lag]
    if hil_s != 0:
        sections.append(lambda img, quick: section_hil(hil_s))
    for fn in sections:
        text, n = fn(img, quick)
        parts.append(text)
        nums.update(n)
    minutes = max(1, round((time.monotonic() - t0) / 60.0))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(HEADER.format(minutes=minutes) + "\n".join(parts) + POINTERS)
    nums.update(generate_seed004(multicopter or out.parent / "multicopter.md"))
    return nums


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m hil.papers.results", description="regenerate docs/results.md"
    )
    ap.add_argument("--out", default="docs/results.md")
    ap.add_argument("--img", default=None, help="folder for the PNGs (default: img/ beside --out)")
    ap.add_argument("--quick", action="store_true", help="skip the h sweep and the ANSF gain variant")
    ap.add_argument(
        "--hil-s",
        type=float,
        default=None,
        help="cut the HIL-path comparison runs to this many s (default: full scenarios; 0: skip them)",
    )
    ap.add_argument(
        "--multicopter",
        default=None,
        help="page holding the seed-004 in-process block (default: multicopter.md beside --out)",
    )
    ap.add_argument(
        "--only",
        choices=["seed004"],
        default=None,
        help="seed004: write only the in-process delivery block of --multicopter (~20 s), not --out",
    )
    args = ap.parse_args(argv)
    out = Path(args.out)
    img = Path(args.img) if args.img else out.parent / "img"
    mc = Path(args.multicopter) if args.multicopter else out.parent / "multicopter.md"
    try:
        if args.only == "seed004":
            generate_seed004(mc)
            print(f"hil.papers.results: wrote the seed004 block of {mc}")
            return 0
        generate(out, img, args.quick, args.hil_s, mc)
    except ValueError as e:
        print(f"hil.papers.results: {e}", file=sys.stderr)
        return 2
    print(f"hil.papers.results: wrote {out}, its plots in {img} and the seed004 block of {mc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
