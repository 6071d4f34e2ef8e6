"""Run metrics from the arrays of a run: pure numpy, no I/O.

Errors are truth minus reference, e = eta - eta_r (6: NED m, ZYX rad with the angles wrapped to [-pi, pi)),
sampled at the control rate in scenario time t (s after the start). Velocity errors in the body frame:
e_v = nu - J(eta)^-1 eta_r_dot (Fossen's kinematics, common.frames.jacobian_inv).

Per DOF:
- rmse, max_abs: over t >= after_s;
- itae = integral of t |e(t)| dt over t >= after_s (trapezoid rule; seed 003 Table 4's figure of merit);
- settling_time_s: after each set-point jump of this DOF (larger than its settle band; with no jump at all
  in the run, from the start) the time until |e| stays inside the band up to the next jump; the largest
  over the jumps; None when the DOF had no jump while others had, or when it never settles (settled =
  False then);
- overshoot_pct: for set-point steps (|jump| > band) the largest excursion past the new set-point in the
  step's direction, in % of the step; None for a DOF without steps;
- recovery_time_s: per event, the time from the event until |e| stays inside the band (None: never), and
  peak_error_after: the largest |e| between the event and the next event.
Thrust: per thruster mean |f| (N), peak |f| (N), impulse integral |f| dt (N s); totals.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from common.frames import jacobian_inv

DOF_NAMES = ("x", "y", "z", "phi", "theta", "psi")
VEL_NAMES = ("u", "v", "w", "p", "q", "r")


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def pose_errors(eta: np.ndarray, eta_ref: np.ndarray) -> np.ndarray:
    """e = eta - eta_r (n, 6), attitude errors wrapped."""
    e = np.asarray(eta, float) - np.asarray(eta_ref, float)
    e[:, 3:] = wrap(e[:, 3:])
    return e


def velocity_errors(eta: np.ndarray, nu: np.ndarray, eta_ref_dot: np.ndarray) -> np.ndarray:
    """e_v = nu - J(eta)^-1 eta_r_dot (n, 6), body FRD m/s, rad/s."""

    out = np.full(np.shape(nu), np.nan)
    for k in range(len(nu)):
        if np.all(np.isfinite(eta_ref_dot[k])) and np.all(np.isfinite(eta[k])):
            out[k] = nu[k] - jacobian_inv(eta[k]) @ eta_ref_dot[k]
    return out


def _clean(x: float | None) -> float | None:
    if x is None or not math.isfinite(x):
        return None
    return float(x)


def time_to_stay_inside(t: np.ndarray, err: np.ndarray, band: float, t0: float, t1: float) -> float | None:
    """Time after t0 from which |err| <= band until t1 (exclusive). 0 if it never leaves; None if it is
    outside at the last sample before t1."""
    sel = (t >= t0 - 1e-9) & (t < t1 - 1e-9)
    if not np.any(sel):
        return None
    ts, es = t[sel], np.abs(err[sel])
    outside = ~(es <= band)
    if not outside.any():
        return 0.0
    last = int(np.nonzero(outside)[0][-1])
    if last == len(ts) - 1:
        return None
    return float(ts[last + 1] - t0)


def _segments(t: np.ndarray, ref: np.ndarray, band: np.ndarray) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """Set-point jumps: (time, old ref, new ref) where any DOF moves by more than its band in one sample."""
    out = []
    d = np.diff(ref, axis=0)
    d[:, 3:] = wrap(d[:, 3:])
    for k in np.nonzero(np.any(np.abs(np.nan_to_num(d)) > band, axis=1))[0]:
        out.append((float(t[k + 1]), ref[k].copy(), ref[k + 1].copy()))
    return out


def _jump(j: tuple[float, np.ndarray, np.ndarray], i: int) -> float:
    d = j[2][i] - j[1][i]
    return abs(float(wrap(d) if i >= 3 else d))


def _overshoot_pct(t: np.ndarray, ei: np.ndarray, i: int, jumps, band_i: float) -> float | None:
    """Largest overshoot (% of the step) of DOF i's error ei past each set-point jump larger than the band,
    until the next jump; None without such a jump."""
    overs = []
    for tj, old, new in jumps:
        step = wrap(new[i] - old[i]) if i >= 3 else new[i] - old[i]
        if abs(step) <= band_i:
            continue
        nxt = [j[0] for j in jumps if j[0] > tj + 1e-9]
        sel = (t >= tj - 1e-9) & (t < (nxt[0] if nxt else math.inf))
        past = np.sign(step) * ei[sel]
        overs.append(100.0 * max(0.0, float(np.nanmax(past))) / abs(step) if past.size else 0.0)
    return max(overs) if overs else None


def _event_recoveries(t: np.ndarray, ei: np.ndarray, band_i: float, evs) -> list[dict[str, Any]]:
    """Per event (time order): the time DOF i's error ei takes to stay inside the band and its peak, up to
    the next event."""
    rec = []
    for k, (te, en) in enumerate(evs):
        t_next = evs[k + 1][0] if k + 1 < len(evs) else math.inf
        sel = (t >= te - 1e-9) & (t < t_next)
        peak = float(np.nanmax(np.abs(ei[sel]))) if np.any(sel) else None
        rec.append(
            {
                "event": en,
                "t_s": te,
                "recovery_time_s": time_to_stay_inside(t, ei, band_i, te, t_next),
                "peak_error_after": _clean(peak),
            }
        )
    return rec


def _thrust_metrics(t: np.ndarray, f: np.ndarray) -> dict[str, Any]:
    """Per thruster mean, peak (N) and impulse (N s) of the absolute forces f (n, thrusters), and totals."""
    thrust: dict[str, Any] = {"per_thruster": []}
    if f.size and len(t) > 1:
        for j in range(f.shape[1]):
            thrust["per_thruster"].append(
                {
                    "mean_abs_n": float(np.mean(f[:, j])),
                    "peak_abs_n": float(np.max(f[:, j])),
                    "impulse_n_s": float(np.trapezoid(f[:, j], t)),
                }
            )
        thrust["total_impulse_n_s"] = float(sum(p["impulse_n_s"] for p in thrust["per_thruster"]))
        thrust["mean_total_n"] = float(np.mean(f.sum(axis=1)))
        thrust["peak_total_n"] = float(np.max(f.sum(axis=1)))
    return thrust


def compute_metrics(
    arrays: dict[str, np.ndarray],
    events: list[tuple[float, str]] | None = None,
    settle_band=0.05,
    after_s: float = 0.0,
) -> dict[str, Any]:
    """All metrics of a run as a JSON-ready dict (see the module docstring)."""
    t = np.asarray(arrays["t"], float)
    eta, ref = np.asarray(arrays["eta"], float), np.asarray(arrays["eta_ref"], float)
    band = np.broadcast_to(np.asarray(settle_band, float), (6,)).copy()
    e = pose_errors(eta, ref)
    ev = velocity_errors(eta, np.asarray(arrays["nu"], float), np.asarray(arrays["eta_ref_dot"], float))
    valid = np.all(np.isfinite(e), axis=1) & (t >= after_s - 1e-9)
    tv = t[valid]
    jumps = _segments(t[np.all(np.isfinite(ref), axis=1)], ref[np.all(np.isfinite(ref), axis=1)], band)
    seg_starts = [float(t[0]) if len(t) else 0.0] + [j[0] for j in jumps]
    seg_ends = [*seg_starts[1:], float(t[-1]) + 1.0 if len(t) else 1.0]
    evs = sorted(events or [])
    per_dof: dict[str, Any] = {}
    for i, name in enumerate(DOF_NAMES):
        ei = e[valid, i]
        d: dict[str, Any] = {
            "rmse": _clean(float(np.sqrt(np.mean(ei**2)))) if ei.size else None,
            "max_abs": _clean(float(np.max(np.abs(ei)))) if ei.size else None,
            "itae": _clean(float(np.trapezoid(tv * np.abs(ei), tv))) if ei.size > 1 else None,
            "vel_rmse": None,
        }
        evi = ev[valid, i]
        evi = evi[np.isfinite(evi)]
        if evi.size:
            d["vel_rmse"] = float(np.sqrt(np.mean(evi**2)))
        d["settling_time_s"] = None
        if jumps:  # the segments that start with a jump of this DOF
            mine = [
                (s0, s1) for s0, s1, j in zip(seg_starts[1:], seg_ends[1:], jumps) if _jump(j, i) > band[i]
            ]
        else:  # a mission or a path: from the start
            mine = [(seg_starts[0], seg_ends[0])]
        if mine:
            settle = [time_to_stay_inside(t, e[:, i], band[i], s0, s1) for s0, s1 in mine]
            d["settling_time_s"] = None if any(s is None for s in settle) else max(settle)
            d["settled"] = all(s is not None for s in settle)
        d["overshoot_pct"] = _overshoot_pct(t, e[:, i], i, jumps, band[i])
        d["events"] = _event_recoveries(t, e[:, i], band[i], evs)
        per_dof[name] = d
    thrust = _thrust_metrics(t, np.abs(np.asarray(arrays["forces"], float)))
    sat = np.asarray(arrays.get("scale", np.ones(len(t))), float)
    pos_err = np.linalg.norm(e[valid, :3], axis=1)
    return {
        "dof": per_dof,
        "position_rmse_m": _clean(float(np.sqrt(np.mean(pos_err**2)))) if pos_err.size else None,
        "position_max_m": _clean(float(np.max(pos_err))) if pos_err.size else None,
        "thrust": thrust,
        "saturated_fraction": float(np.mean(sat[np.isfinite(sat)] < 1.0 - 1e-9))
        if np.any(np.isfinite(sat))
        else None,
        "set_point_jumps": [j[0] for j in jumps],
        "settle_band": band.tolist(),
        "after_s": after_s,
        "samples": len(t),
        "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
    }


def summary_line(m: dict[str, Any]) -> str:
    """One line: position RMSE / max, yaw RMSE, total thrust impulse."""

    def f(x, fmt):
        return "n/a" if x is None else format(x, fmt)

    psi = m["dof"]["psi"]
    return (
        f"pos RMSE {f(m['position_rmse_m'], '.4f')} m, max {f(m['position_max_m'], '.4f')} m, "
        f"yaw RMSE {f(psi['rmse'], '.4f')} rad, thrust impulse "
        f"{f(m['thrust'].get('total_impulse_n_s'), '.1f')} N s"
    )
