"""Run folders and their report: `hil report RUN_DIR` regenerates metrics.json, the plots and report.md.

A run folder (written by ``write_run``):
    run.json        what ran: scenario name/source/description, path (inprocess | hil), events fired,
                    metric settings, thruster names, wall time and speed (not deterministic; kept out of
                    metrics.json)
    arrays.npz      control-rate arrays in scenario time (hil.run.inprocess docstring)
    metrics.json    hil.analysis.metrics.compute_metrics (deterministic: identical for identical runs)
    telemetry.tlog  GCS-side MAVLink log (hil.analysis.tlog)
    scenario.toml   the scenario file as run
    plots/*.png     hil.analysis.plots
    report.md       one Markdown page with the tables and the plots (relative links into plots/)
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from hil.analysis.metrics import DOF_NAMES, compute_metrics, summary_line
from hil.analysis.plots import make_plots
from hil.analysis.tlog import synthesize_tlog
from hil.errors import UserError
from vehicles.model import load_vehicle

RUN_JSON, ARRAYS, METRICS, TLOG, REPORT = (
    "run.json",
    "arrays.npz",
    "metrics.json",
    "telemetry.tlog",
    "report.md",
)


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _dump(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=2, sort_keys=True, default=_json_default) + "\n")


def write_run(result, scenario, out_dir: str | Path, scenario_text: str | None = None) -> Path:
    """Write the run folder of a RunResult (hil.run.inprocess) and its report. Returns the folder."""

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out / ARRAYS, **result.arrays)
    names = [t.name for t in load_vehicle(scenario.vehicle).thrusters]
    run = {
        "scenario": scenario.name,
        "description": scenario.description,
        "source": scenario.source,
        "vehicle": scenario.vehicle,
        "controller": scenario.controller.name,
        "gains": scenario.controller.gains,
        "path": result.path,
        "duration_s": scenario.duration_s,
        "seed": scenario.seed,
        "events": [[float(t), n] for t, n in result.events],
        "settle_band": list(map(float, scenario.metrics.settle_band)),
        "after_s": scenario.metrics.after_s,
        "dofs": scenario.metrics.dofs,
        "thrusters": names,
        "wall_s": result.wall_s,
        "sim_s": result.sim_s,
        "speed_x_real_time": result.speed,
        "info": result.info,
    }
    _dump(out / RUN_JSON, run)
    if scenario_text is not None:
        (out / "scenario.toml").write_text(scenario_text)
    if not (out / TLOG).exists() or result.path == "inprocess":
        synthesize_tlog(out / TLOG, result.arrays)
    regenerate(out)
    return out


def load_run(run_dir: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """(run.json, arrays) of a run folder; ValueError (one line) when it is not one."""
    d = Path(run_dir)
    if not d.is_dir():
        raise ValueError(f"{d} is not a directory (give the folder `hil scenario run` wrote)")
    missing = [n for n in (RUN_JSON, ARRAYS) if not (d / n).is_file()]
    if missing:
        raise ValueError(f"{d} is not a run folder: {', '.join(missing)} missing")
    try:
        run = json.loads((d / RUN_JSON).read_text())
        with np.load(d / ARRAYS) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise ValueError(f"{d}: cannot read the run ({e})") from None
    need = {"t", "eta", "nu", "eta_ref", "eta_ref_dot", "forces"}
    if not need <= set(arrays):
        raise ValueError(f"{d}/{ARRAYS} lacks {sorted(need - set(arrays))}")
    return run, arrays


def regenerate(run_dir: str | Path) -> Path:
    """Recompute metrics.json, the plots and report.md from run.json + arrays.npz. Returns report.md."""

    d = Path(run_dir)
    run, a = load_run(d)
    events = [(float(t), str(n)) for t, n in run.get("events", [])]
    m = compute_metrics(a, events, run.get("settle_band", 0.05), float(run.get("after_s", 0.0)))
    _dump(d / METRICS, m)
    title = f"{run.get('scenario', '?')} ({run.get('path', '?')}, {run.get('controller', '?')})"
    pngs = make_plots(a, events, d / "plots", title, run.get("thrusters"))
    (d / REPORT).write_text(render_markdown(run, m, [p.relative_to(d) for p in pngs]))
    return d / REPORT


def _f(x, fmt: str = ".4g") -> str:
    return "-" if x is None else format(x, fmt)


def render_markdown(run: dict, m: dict, pngs: list[Path]) -> str:
    """The report page."""
    dofs = run.get("dofs") or list(DOF_NAMES)
    lines = [
        f"# Scenario {run.get('scenario')}",
        "",
        run.get("description", ""),
        "",
        f"- vehicle `{run.get('vehicle')}`, controller `{run.get('controller')}`"
        + (f" (gains {run.get('gains')})" if run.get("gains") else ""),
        f"- path `{run.get('path')}`, {run.get('duration_s')} s simulated, sensor seed {run.get('seed')}",
        f"- speed {_f(run.get('speed_x_real_time'), '.0f')}x real time "
        f"({_f(run.get('wall_s'), '.1f')} s wall)",
        f"- summary: {summary_line(m)}",
        "- allocator saturated "
        + (
            "(not recorded on this path)"
            if m.get("saturated_fraction") is None
            else f"{100 * m['saturated_fraction']:.1f} % of the control steps"
        ),
        "",
        "## Tracking errors per DOF (e = eta - eta_r; m or rad, body velocity error RMSE m/s or rad/s)",
        "",
        "| DOF | RMSE | max abs | ITAE | vel. RMSE | settling (s) | overshoot (%) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in dofs:
        d = m["dof"][name]
        lines.append(
            f"| {name} | {_f(d['rmse'])} | {_f(d['max_abs'])} | {_f(d['itae'])} | {_f(d['vel_rmse'])} | "
            f"{'not settled' if d.get('settled') is False else _f(d['settling_time_s'], '.2f')} | "
            f"{_f(d['overshoot_pct'], '.1f')} |"
        )
    lines += ["", f"Settling band per DOF: {m['settle_band']} (m, rad).", ""]
    events = run.get("events", [])
    if events:
        lines += [
            "## Events",
            "",
            "| t (s) | event | " + " | ".join(f"recovery {n} (s)" for n in dofs) + " |",
        ]
        lines.append("|---|---|" + "---|" * len(dofs))
        for k, (te, en) in enumerate(events):
            cells = []
            for n in dofs:
                recs = m["dof"][n]["events"]
                r = recs[k]["recovery_time_s"] if k < len(recs) else None
                cells.append("not recovered" if r is None else f"{r:.2f}")
            lines.append(f"| {te:.2f} | {en} | " + " | ".join(cells) + " |")
        lines.append("")
    th = m.get("thrust", {})
    if th.get("per_thruster"):
        names = run.get("thrusters") or [f"T{j + 1}" for j in range(len(th["per_thruster"]))]
        lines += ["## Thrust used", "", "| thruster | mean abs (N) | peak abs (N) | impulse (N s) |"]
        lines.append("|---|---|---|---|")
        for n, p in zip(names, th["per_thruster"]):
            lines.append(f"| {n} | {p['mean_abs_n']:.2f} | {p['peak_abs_n']:.2f} | {p['impulse_n_s']:.1f} |")
        lines += [f"| total | {th['mean_total_n']:.2f} | {th['peak_total_n']:.2f} | "
                  f"{th['total_impulse_n_s']:.1f} |", ""]  # fmt: skip
    lines += ["## Plots", ""]
    for p in pngs:
        lines += [f"![{p.stem}]({p.as_posix()})", ""]
    lines += [
        "Files: `arrays.npz` (arrays), `metrics.json`, `telemetry.tlog` (MAVLink, pymavlink/MAVExplorer).",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """`hil report RUN_DIR`: regenerate the report of a run folder."""

    ap = argparse.ArgumentParser(prog="hil report", description="regenerate the report of a run folder")
    ap.add_argument("run_dir", help="the folder `hil scenario run` wrote")
    args = ap.parse_args(argv)
    try:
        path = regenerate(args.run_dir)
    except ValueError as e:
        raise UserError(str(e)) from None
    print(f"hil report: {path}")
    return 0
