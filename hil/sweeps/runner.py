"""One whole run -> one row, in whichever process runs it (a pool worker, a Ray worker, the command itself).

``execute(task)`` materialises the run's variant (hil.sweeps.variant), flies it (in process, or over the
HIL path with its own free ports and CAN bus, hil.run.hil_path), computes its metrics
(hil.analysis.metrics, or hil.run.delivery.run_metrics for a delivery) and returns its row
(hil.sweeps.rows). Whatever goes wrong inside a run becomes that row's "error" status with its message: a
failing run never stops the sweep. ``warm_up(base)`` flies a 0.5 s copy of the base scenario once per
worker, so numba's kernels are loaded (from its cache or compiled) once per worker, not once per run.
"""

from __future__ import annotations

import math
import os
import shutil
import socket
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.analysis.metrics import compute_metrics
from hil.papers.seed004 import delivery_reference, run_delivery
from hil.run.delivery import run_metrics
from hil.run.hil_path import run_hil
from hil.run.inprocess import run_inprocess
from hil.scenarios.delivery import DeliveryScenario, run_controller
from hil.sweeps.rows import delivery_flat, flatten, make_row, status_of
from hil.sweeps.spec import Criterion
from hil.sweeps.variant import Base, materialize
from vehicle_sim.physics.wind import wind_from_table
from vehicles.multicopter import load_multicopter

WARM_S = 0.5  # sim s of the warm-up flight: every kernel of a run is called within the first control steps


@dataclass(frozen=True)
class RunTask:
    """Everything one run needs, picklable (it travels to pool and Ray workers)."""

    base: Base
    k: int
    values: dict[str, Any]
    noise_seed: int | None
    writes: tuple[tuple[str, Any, str], ...]
    keep: tuple[str, ...]  # the metric names the row keeps
    criteria: tuple[Criterion, ...] = ()
    diverged_m: float | None = 10.0
    path: str = "inprocess"
    feedback: str = "estimate"
    replay: str = ""
    tag: Any = None  # the caller's label (hil.sweeps.tune: the trial), handed back beside the row
    run_dir: str | None = None  # hil path: where the run's processes write (default: a temp folder)
    info: dict[str, Any] = field(default_factory=dict)


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def fly(sc, path: str, feedback: str, run_dir: Path | None) -> dict[str, float | None]:
    """The flat metrics of one flight of a parsed scenario (see the module docstring)."""
    if isinstance(sc, DeliveryScenario):
        spec = sc.runs[0]  # a sweep flies the scenario's first run (its main one)
        model = load_multicopter(sc.vehicle)
        log = run_delivery(
            run_controller(spec, model),
            model,
            wind=wind_from_table(sc.wind),
            duration_s=sc.duration_s,
            releases=tuple(r[0] for r in sc.releases),
            release_names=[r[1] for r in sc.releases],
            notify_release=spec.notify_release,
            reference=lambda t: delivery_reference(t, sc.leg_s, sc.psi_r, sc.checkpoints),
        )
        return delivery_flat(run_metrics(sc, log))
    if path == "inprocess":
        r = run_inprocess(sc, progress=False, feedback=feedback)
    else:
        tmp = None
        if run_dir is None:
            tmp = run_dir = Path(tempfile.mkdtemp(prefix="hil-sweep-run-"))
        try:
            r = run_hil(sc, run_dir, progress=False)
        finally:
            if tmp is not None:
                shutil.rmtree(tmp, ignore_errors=True)
    return flatten(compute_metrics(r.arrays, r.events, sc.metrics.settle_band, sc.metrics.after_s))


def execute(task: RunTask) -> dict[str, Any]:
    """The row of one run (never raises for what happens inside the run)."""
    t0 = time.perf_counter()
    try:
        sc = materialize(task.base, list(task.writes))
        flat = fly(sc, task.path, task.feedback, Path(task.run_dir) if task.run_dir else None)
    except Exception as e:  # the task boundary: any failure of this run is its row's error, not the sweep's
        msg = (str(e).splitlines() or [""])[0]
        row_status, message, kept = "error", f"{type(e).__name__}: {msg}", {m: None for m in task.keep}
    else:
        kept = {m: flat.get(m) for m in task.keep}
        kept = {m: (v if v is None or math.isfinite(v) else None) for m, v in kept.items()}
        row_status, message = status_of(flat, list(task.criteria), task.diverged_m)
    wall = time.perf_counter() - t0
    return make_row(task.k, task.values, task.noise_seed, row_status, message, kept, wall, worker_name(),
                    task.replay)  # fmt: skip


_WARM: set[str] = set()  # the bases this process has flown its warm-up for


def warm_up(base: Base) -> None:
    """Fly WARM_S of the base scenario once in this process (numba kernels loaded once per worker)."""
    if base.source in _WARM:
        return
    _WARM.add(base.source)
    writes = [("scenario.duration_s", WARM_S, "set")]
    if base.kind == "vehicle":
        writes.append(("scenario.warmup_s", 0.1, "set"))
    try:
        fly(materialize(base, writes), "inprocess", "estimate", None)
    except Exception:  # a base that cannot fly is reported by its runs' rows, not by the warm-up
        pass
