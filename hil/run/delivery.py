"""The runner of multicopter delivery scenarios (hil.scenarios.delivery): every run in process
(hil.papers.seed004.run_delivery: plant, mixer and controller in one loop, lockstep by construction) with the
run folder metrics.json, report.md, runs.npz, tracking.png (seed 004 Fig. 3) and mass.png (Fig. 6); or, with
path "hil", the first run through the real stack (hil.papers.seed004_hil: simulator + autopilot, the
checkpoints as a mission with DO_GRIPPER items) with hil_metrics.json, report.md and mass.png.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import UserError
from hil.papers.seed004 import delivery_reference, plot_mass, plot_tracking, run_delivery
from hil.papers.seed004_hil import run_hil_delivery, write_hil_report
from hil.papers.seed004_hil import summary as hil_summary
from hil.scenarios.delivery import DeliveryScenario, run_controller
from vehicle_sim.physics.wind import wind_from_table
from vehicles.multicopter import load_multicopter


# ------------------------------------------------------------------------------------------------ running
def run_all(sc: DeliveryScenario) -> dict[str, Any]:
    """Fly every run of the scenario in-process; returns {label: RunLog} and the wall time."""

    model = load_multicopter(sc.vehicle)
    logs = {}
    t0 = time.monotonic()
    for spec in sc.runs:
        c = run_controller(spec, model)
        logs[spec.label] = run_delivery(
            c,
            model,
            wind=wind_from_table(sc.wind),  # a fresh wind object per run (Dryden is stateful)
            duration_s=sc.duration_s,
            releases=tuple(r[0] for r in sc.releases),
            release_names=[r[1] for r in sc.releases],
            notify_release=spec.notify_release,
            reference=lambda t: delivery_reference(t, sc.leg_s, sc.psi_r, sc.checkpoints),
        )
    return {"logs": logs, "wall_s": time.monotonic() - t0}


def run_metrics(sc: DeliveryScenario, log) -> dict[str, Any]:
    """Per run: RMSE (x, y, z, psi; m, rad), convergence time after each release (s; inf = never), the
    largest relative mass error from window_after_s after each release to the next."""
    times = tuple(r[0] for r in sc.releases)
    ends = [*times[1:], sc.duration_s]
    windows = [(t + sc.window_after_s, e - 1e-6) for t, e in zip(times, ends)]
    conv = log.convergence_times(sc.tolerance, times) if times else []
    err = [log.max_mass_error([w]) for w in windows]
    finite = bool(np.all(np.isfinite(log.m_hat)))
    return {
        "rmse": log.rmse(),
        "convergence_s": conv,
        "max_mass_error": err if finite else [],
        "mass_estimate": finite,
        "converged_within": finite and all(c <= sc.converge_within_s for c in conv),
        "within_tolerance": finite and all(e <= sc.tolerance for e in err),
    }


def _fmt_list(xs, fmt: str) -> str:
    return ", ".join("never" if not math.isfinite(x) else format(x, fmt) for x in xs) or "-"


def write_delivery_run(sc: DeliveryScenario, result: dict[str, Any], out: Path) -> dict[str, Any]:
    """The run folder: metrics.json, report.md, runs.npz, tracking.png (Fig. 3), mass.png (Fig. 6)."""

    out.mkdir(parents=True, exist_ok=True)
    logs = result["logs"]
    metrics = {label: run_metrics(sc, log) for label, log in logs.items()}
    (out / "metrics.json").write_text(
        json.dumps({"scenario": sc.name, "runs": metrics}, indent=1, default=float)
    )
    arrays = {}
    for i, log in enumerate(logs.values()):
        for k in ("t", "eta", "eta_r", "m_true", "m_hat", "w8_true", "w8_hat"):
            arrays[f"run{i}_{k}"] = getattr(log, k)
    np.savez(out / "runs.npz", labels=np.array(list(logs)), **arrays)
    wind = (sc.wind or {}).get("model", "none")
    plot_tracking(logs, str(out / "tracking.png"), f"{sc.name}: tracking (wind {wind}), cf. seed 004 Fig. 3")
    plot_mass(logs, str(out / "mass.png"), f"{sc.name}: mass estimate (wind {wind}), cf. seed 004 Fig. 6")
    lines = [
        f"# {sc.name}",
        "",
        sc.description,
        "",
        f"Vehicle {sc.vehicle}, wind {wind}, releases at {', '.join(f'{t:g} s' for t, _ in sc.releases)}; "
        f"in-process (plant + mixer + controller in one loop), {result['wall_s']:.1f} s wall "
        f"for {len(logs)} runs.",
        "",
        "| run | RMSE x / y / z (m) | RMSE psi (rad) | convergence after each release (s) | "
        f"max mass error from {sc.window_after_s:g} s after each release |",
        "|---|---|---|---|---|",
    ]
    for label, m in metrics.items():
        r = m["rmse"]
        lines.append(
            f"| {label} | {r['x']:.3f} / {r['y']:.3f} / {r['z']:.3f} | {r['psi']:.4f} | "
            f"{_fmt_list(m['convergence_s'], '.2f')} | "
            f"{_fmt_list([100 * e for e in m['max_mass_error']], '.1f')} % |"
        )
    lines += ["", "![tracking](tracking.png)", "", "![mass](mass.png)", ""]
    (out / "report.md").write_text("\n".join(lines))
    return metrics


def summary(sc: DeliveryScenario, metrics: dict[str, Any]) -> str:
    label, m = next(iter(metrics.items()))
    err = max(m["max_mass_error"]) if m["max_mass_error"] else math.nan
    conv = max(m["convergence_s"]) if m["convergence_s"] else math.nan
    r = m["rmse"]
    return (
        f"{label}: RMSE x/y/z {r['x']:.3f}/{r['y']:.3f}/{r['z']:.3f} m, mass error <= {100 * err:.1f} %, "
        f"converged within {conv:.2f} s of each release"
    )


def run_delivery_scenario(sc: DeliveryScenario, path: str, out: Path, bus: str | None, progress: bool) -> str:
    """`hil scenario run` of a delivery scenario: the run folder `out` and the summary line. bus and progress:
    unused (the in-process flights draw no bar; the HIL flight picks its own bus)."""
    if path == "hil":
        return _run_hil(sc, out)
    result = run_all(sc)
    metrics = write_delivery_run(sc, result, out)
    sim_s = sc.duration_s * len(sc.runs)
    return (
        f"hil scenario: {sc.name} [inprocess] {summary(sc, metrics)}; {sim_s:.0f} sim s in "
        f"{result['wall_s']:.1f} wall s = {sim_s / max(result['wall_s'], 1e-9):.0f}x real time; "
        f"run folder {out}"
    )


def _run_hil(sc: DeliveryScenario, out: Path) -> str:
    """The scenario's first run through the real stack (hil.papers.seed004_hil: simulator + autopilot in
    lockstep, the checkpoints as a mission with DO_GRIPPER items); writes hil_metrics.json and report.md."""

    spec = sc.runs[0]
    if spec.controller != "stsmc":
        raise UserError(
            f"{sc.name}: --path hil flies stsmc only (its mass estimate is the metric), got {spec.controller}"
        )
    model = (sc.wind or {}).get("model", "none")
    if model not in ("none", "paper"):
        raise UserError(f"{sc.name}: --path hil supports wind none or paper, got {model!r}")
    met = run_hil_delivery(out, model, gains=dict(spec.gains), scenario=sc)
    write_hil_report(sc, met, out)
    return f"hil scenario: {sc.name} [hil] {spec.label}: {hil_summary(met)}; run folder {out}"
