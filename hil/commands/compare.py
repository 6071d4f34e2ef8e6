"""`hil compare SCENARIO --controllers pid,dtac,l1,ansf,backstepping [--path inprocess|hil] [--out DIR]`.

Runs one scenario once per controller (each with its own defaults: the scenario's gains and h belong to the
scenario's own controller and are dropped for the others), prints one table (per DOF of the scenario's
metrics.dofs: RMSE, max |e|, ITAE, settling time; position RMSE; thrust impulse) and writes overlay plots
into DIR (default runs/compare-<scenario>): compare_tracking.png (eta per DOF, every controller beside the
reference) and compare_errors.png (e = eta - eta_r per DOF), plus compare.json with all metrics.

A controller the vehicle does not allow (wrong kind, or its gains refused) is skipped with the reason; one
that fails mid-run is reported as failed. The table marks a run whose position error exceeds 10 m as lost.
Units: m, rad (angles printed in rad), s; scenario time t = s after the start.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from autopilot.control.registry import available_controllers
from hil.analysis.metrics import compute_metrics, pose_errors
from hil.errors import UserError
from hil.papers.reproductions import variant
from hil.run.hil_path import run_hil
from hil.run.inprocess import run_inprocess
from hil.scenarios.model import ScenarioError, load_scenario

DOF_NAMES = ("x", "y", "z", "phi", "theta", "psi")
LOST_M = 10.0


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hil compare", description="run controllers on one scenario")
    ap.add_argument("scenario", help="bundled scenario name (`hil scenario list`) or a .toml file")
    ap.add_argument("--controllers", default="pid,dtac,l1,ansf,backstepping", help="comma-separated names")
    ap.add_argument("--path", choices=["inprocess", "hil"], default="inprocess")
    ap.add_argument(
        "--feedback",
        choices=["estimate", "truth"],
        default="estimate",
        help="in-process only: truth = the controller sees the true state (the seeds' setting)",
    )
    ap.add_argument("--out", default=None, help="folder for the plots and compare.json")
    return ap


def run_compare(sc, controllers: list[str], path: str = "inprocess", out_dir: Path | None = None,
                feedback: str = "estimate") -> list[dict[str, Any]]:  # fmt: skip
    """One row per controller: {"controller", "status" (ok | skipped | failed | lost), "reason", "metrics",
    "arrays"}. Runs sequentially (deterministic)."""

    rows = []
    for name in controllers:
        row: dict[str, Any] = {"controller": name, "status": "ok", "reason": ""}
        row.update(metrics=None, arrays=None, events=[])
        try:
            v = variant(sc, controller=name)
        except ValueError as e:
            row.update(status="skipped", reason=str(e).splitlines()[0])
            rows.append(row)
            continue
        try:
            if path == "inprocess":
                r = run_inprocess(v, progress=False, feedback=feedback)
            else:
                r = run_hil(v, (out_dir or Path("runs")) / f"hil-{name}", progress=False)
        except (ValueError, RuntimeError, TimeoutError, OSError, FloatingPointError) as e:
            row.update(status="failed", reason=(str(e).splitlines() or [type(e).__name__])[0])
            rows.append(row)
            continue
        m = compute_metrics(r.arrays, r.events, v.metrics.settle_band, v.metrics.after_s)
        row["metrics"], row["arrays"], row["events"] = m, r.arrays, r.events
        pm = m["position_max_m"]
        if pm is None or not math.isfinite(pm) or pm > LOST_M:
            row["status"] = "lost"
        rows.append(row)
    return rows


def _f(x, fmt=".4g") -> str:
    return "-" if x is None else format(x, fmt)


def table(rows: list[dict[str, Any]], dofs: list[str]) -> str:
    """A Markdown table: one line per controller."""
    head = ["controller", "status", "pos RMSE m"]
    for d in dofs:
        head += [f"{d} RMSE", f"{d} max", f"{d} ITAE", f"{d} settle s"]
    head.append("impulse N s")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        m = r["metrics"]
        if m is None:
            cells = [r["controller"], f"{r['status']}: {r['reason']}"] + ["-"] * (len(head) - 2)
        else:
            cells = [r["controller"], r["status"], _f(m["position_rmse_m"])]
            for d in dofs:
                dd = m["dof"][d]
                cells += [_f(dd["rmse"]), _f(dd["max_abs"]), _f(dd["itae"]), _f(dd["settling_time_s"], ".1f")]
            cells.append(_f(m["thrust"].get("total_impulse_n_s"), ".1f"))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_overlays(rows: list[dict[str, Any]], dofs: list[str], out_dir: Path, title: str = "") -> list[Path]:
    """compare_tracking.png and compare_errors.png: one panel per DOF, one line per controller that ran."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    ran = [r for r in rows if r["arrays"] is not None]
    paths = []
    for kind in ("tracking", "errors"):
        fig, axs = plt.subplots(len(dofs), 1, figsize=(9, 2.2 * len(dofs)), sharex=True, squeeze=False)
        for k, d in enumerate(dofs):
            i = DOF_NAMES.index(d)
            ax = axs[k, 0]
            for j, r in enumerate(ran):
                a = r["arrays"]
                if kind == "tracking":
                    if j == 0:
                        ax.plot(a["t"], a["eta_ref"][:, i], "k--", lw=1, label="reference")
                    ax.plot(a["t"], a["eta"][:, i], lw=1.1, label=r["controller"])
                else:
                    ax.plot(a["t"], pose_errors(a["eta"], a["eta_ref"])[:, i], lw=1.0, label=r["controller"])
            unit = "m" if i < 3 else "rad"
            ax.set_ylabel(f"{d} {'' if kind == 'tracking' else 'error '}({unit})")
            ax.grid(True, alpha=0.3)
        axs[0, 0].legend(fontsize=7, ncol=4)
        axs[0, 0].set_title(title)
        axs[-1, 0].set_xlabel("t (s after the start)")
        fig.tight_layout()
        p = out_dir / f"compare_{kind}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
    return paths


def _jsonable(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "arrays"} for r in rows]


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    names = [c.strip().lower() for c in args.controllers.split(",") if c.strip()]
    if not names:
        raise UserError("--controllers needs at least one name, e.g. --controllers pid,dtac")

    unknown = [n for n in names if n not in available_controllers()]
    if unknown:
        known = ", ".join(available_controllers())
        raise UserError(f"unknown controller(s) {', '.join(unknown)}; known: {known}")
    if args.path == "hil" and args.feedback == "truth":
        raise UserError("--feedback truth is in-process only (the HIL autopilot always uses its estimator)")
    try:
        sc = load_scenario(args.scenario)
    except ScenarioError as e:
        raise UserError(str(e)) from None
    out = Path(args.out) if args.out else Path("runs") / f"compare-{sc.name}"
    rows = run_compare(sc, names, args.path, out, args.feedback)
    dofs = list(sc.metrics.dofs)
    print(f"hil compare: {sc.name} [{args.path}, feedback {args.feedback}]")
    print(table(rows, dofs))
    if any(r["arrays"] is not None for r in rows):
        pngs = plot_overlays(rows, dofs, out, f"{sc.name}: {', '.join(names)}")
        print("plots: " + ", ".join(str(p) for p in pngs))
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.json").write_text(json.dumps(_jsonable(rows), indent=1, default=_json_default))
    return 0 if any(r["status"] == "ok" for r in rows) else 1


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


if __name__ == "__main__":
    sys.exit(main())
