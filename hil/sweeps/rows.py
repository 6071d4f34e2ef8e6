"""One row per run: the metrics flattened to dotted names, the run's status, the row's columns. Pure.

Metric names are the keys of hil.analysis.metrics.compute_metrics joined by dots (``position_rmse_m``,
``dof.z.itae``, ``thrust.total_impulse_n_s``, ``dof.z.events[0].recovery_time_s``); lists of numbers are left
out, booleans become 0 / 1. Delivery scenarios (hil.run.delivery.run_metrics) give ``rmse.x`` ...,
``convergence_s[i]``, ``max_mass_error[i]``, ``convergence_max_s``, ``max_mass_error_max``,
``within_tolerance`` and ``converged_within``.

Status, in this order: "error" (the run raised: its message), "diverged" (position error not finite or
beyond diverged_m), "failed" (the criteria that did not hold), "ok".
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

import numpy as np

from hil.analysis.metrics import compute_metrics
from hil.sweeps.spec import Criterion

STATUSES = ("ok", "failed", "diverged", "error")
DEFAULT_METRICS = (
    "position_rmse_m", "position_max_m", "dof.z.max_abs", "dof.psi.rmse", "thrust.total_impulse_n_s",
    "saturated_fraction",
)  # fmt: skip
DELIVERY_DEFAULT_METRICS = (
    "rmse.x", "rmse.y", "rmse.z", "convergence_max_s", "max_mass_error_max", "within_tolerance",
)  # fmt: skip
ROW_COLUMNS = ("run", "status", "message", "noise_seed", "wall_s", "worker", "replay")
_INDEX = re.compile(r"\[\d+\]")


def flatten(d: Any, prefix: str = "") -> dict[str, float | None]:
    """{dotted name: float or None} of a metrics dict (lists of tables by [i], lists of numbers left out)."""
    out: dict[str, float | None] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(d, list):
        if d and all(isinstance(x, dict) for x in d):
            for i, x in enumerate(d):
                out.update(flatten(x, f"{prefix}[{i}]"))
    elif isinstance(d, bool):
        out[prefix] = float(d)
    elif isinstance(d, int | float | np.number):
        out[prefix] = float(d) if math.isfinite(float(d)) else None
    elif d is None:
        out[prefix] = None
    return out


def delivery_flat(m: dict[str, Any]) -> dict[str, float | None]:
    """The flat metrics of a delivery run (hil.run.delivery.run_metrics), with the worst of each list."""
    out = flatten({k: v for k, v in m.items() if k in ("rmse", "mass_estimate")})
    out["within_tolerance"] = float(m["within_tolerance"])
    out["converged_within"] = float(m["converged_within"])
    conv, err = list(m["convergence_s"]), list(m["max_mass_error"])
    for name, xs in (("convergence_s", conv), ("max_mass_error", err)):
        for i, x in enumerate(xs):
            out[f"{name}[{i}]"] = float(x) if math.isfinite(x) else None
    out["convergence_max_s"] = max(conv) if conv and all(map(math.isfinite, conv)) else None
    out["max_mass_error_max"] = max(err) if err and all(map(math.isfinite, err)) else None
    return out


def _pattern(name: str) -> str:
    return _INDEX.sub("[0]", name)


def known_metrics(n_thrusters: int = 8) -> set[str]:
    """Every metric name a vehicle run can give (event entries as [0]): compute_metrics on a tiny run."""
    n = 5
    z6 = np.zeros((n, 6))
    arrays = {"t": np.linspace(0.0, 1.0, n), "eta": z6, "eta_ref": z6, "nu": z6, "eta_ref_dot": z6}
    arrays |= {"forces": np.zeros((n, n_thrusters)), "scale": np.ones(n)}
    return set(flatten(compute_metrics(arrays, [(0.5, "event")], 0.05)))


DELIVERY_METRICS = {
    "rmse.x", "rmse.y", "rmse.z", "rmse.psi", "mass_estimate", "within_tolerance", "converged_within",
    "convergence_s[0]", "max_mass_error[0]", "convergence_max_s", "max_mass_error_max",
}  # fmt: skip


def unknown_metrics(names: list[str], known: set[str]) -> list[str]:
    return [n for n in names if _pattern(n) not in known]


def status_of(
    flat: dict[str, float | None], criteria: list[Criterion], diverged_m: float | None
) -> tuple[str, str]:
    """(status, message) of a run that finished (see the module docstring)."""
    if diverged_m is not None:
        pm = flat.get("position_max_m")
        if pm is None or not math.isfinite(pm) or pm > diverged_m:
            return "diverged", f"position error {pm if pm is None else round(pm, 3)} m > {diverged_m:g} m"
    broken = [c for c in criteria if not c.holds(flat.get(c.metric))]
    if broken:
        return "failed", "; ".join(f"{c} (got {_fmt(flat.get(c.metric))})" for c in broken)
    return "ok", ""


def _fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.4g}"


def make_row(k: int, values: dict[str, Any], noise_seed: int | None, status: str, message: str,
             metrics: dict[str, float | None], wall_s: float, worker: str,
             replay: str) -> dict[str, Any]:  # fmt: skip
    return {
        "run": int(k),
        "values": dict(values),
        "noise_seed": noise_seed,
        "status": status,
        "message": message,
        "metrics": dict(metrics),
        "wall_s": float(wall_s),
        "worker": str(worker),
        "replay": replay,
    }


def deterministic(row: dict[str, Any]) -> dict[str, Any]:
    """The part of a row that must not depend on the backend, the workers or the order: all but the wall
    time and the worker."""
    return {k: v for k, v in row.items() if k not in ("wall_s", "worker")}


def flat_row(row: dict[str, Any], axes: list[str], metrics: list[str]) -> dict[str, Any]:
    """A row as export columns: run, status, message, the axes (lists and tables as JSON text), the noise
    seed, the metrics (None -> NaN), wall time, worker, replay command."""
    out: dict[str, Any] = {"run": row["run"], "status": row["status"], "message": row["message"]}
    for a in axes:
        v = row["values"].get(a)
        out[a] = json.dumps(v) if isinstance(v, list | dict) else v
    out["noise_seed"] = row["noise_seed"]
    for m in metrics:
        v = row["metrics"].get(m)
        out[m] = math.nan if v is None else float(v)
    out.update(wall_s=row["wall_s"], worker=row["worker"], replay=row["replay"])
    return out
