"""A sweep end to end: plan (every path and every run's values checked before any run), the runs on a
backend, the ledger committed per run, the exports and the report.

``plan(spec)`` reads the base files, checks every axis path and [set] path against them, the metric names
and each run's variant through the scenario and vehicle parsers (so a value out of range is refused, with
the run and the axis values named, before anything flies); ``run_sweep`` runs what the ledger does not
have yet and returns the rows; ``replay(spec, k, out)`` flies run k alone with its full run folder.
"""

from __future__ import annotations

import json
import shlex
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.run.scenario_run import run_scenario
from hil.scenarios.model import ScenarioError
from hil.sweeps.backends import make_backend
from hil.sweeps.export import export
from hil.sweeps.ledger import Ledger, spec_hash
from hil.sweeps.paths import PathError, resolve
from hil.sweeps.progress import SweepProgress
from hil.sweeps.report import write_report
from hil.sweeps.rows import (
    DEFAULT_METRICS,
    DELIVERY_DEFAULT_METRICS,
    DELIVERY_METRICS,
    known_metrics,
    unknown_metrics,
)
from hil.sweeps.runner import RunTask
from hil.sweeps.sampling import values_for, writes_for
from hil.sweeps.spec import SpecError, SweepSpec
from hil.sweeps.variant import Base, VariantError, load_base, materialize

VALIDATE_ALL_UP_TO = 2000  # runs whose variants are all parsed before the sweep (about 3 ms each here)


@dataclass
class Plan:
    spec: SweepSpec
    base: Base
    metrics: list[str]  # the metric columns (the spec's, or the defaults)
    keep: tuple[str, ...]  # what the rows keep: the metrics, the criteria's and position_max_m
    runs: list[tuple[dict[str, Any], int | None, tuple]] = field(default_factory=list)  # values, seed, writes


def _spec_file(spec: SweepSpec) -> str:
    return spec.source if spec.source.endswith(".toml") else "SPEC.toml"


def replay_command(spec: SweepSpec, k: int) -> str:
    return (
        f"python -m hil sweep {shlex.quote(_spec_file(spec))} --replay {k} "
        f"--out {shlex.quote(f'runs/{spec.name}-run{k:05d}')}"
    )


def plan(spec: SweepSpec, variant_dir: Path | None = None, check_all: bool = True) -> Plan:
    """The checked plan of a sweep; SpecError (one line) naming the path, metric or run that is refused."""
    # long: the checks in the order a reader of the spec meets them (files, paths, metrics, each run)
    try:
        base = load_base(spec.scenario)
    except ScenarioError as e:
        raise SpecError(f"{spec.source}: sweep.scenario: {e}") from None
    tables = base.tables()
    for p in [p for a in spec.axes for p in a.paths] + [p for p, _ in spec.fixed]:
        try:
            resolve(p, tables)
        except PathError as e:
            raise SpecError(f"{spec.source}: {e}") from None
    delivery = base.kind != "vehicle"
    if delivery and spec.path != "inprocess":
        raise SpecError(f"{spec.source}: sweeps of delivery scenarios run in process only")
    metrics = list(spec.metrics or (DELIVERY_DEFAULT_METRICS if delivery else DEFAULT_METRICS))
    known = DELIVERY_METRICS if delivery else known_metrics(len(base.vehicle.get("thrusters", [])) or 8)
    named = metrics + [c.metric for c in spec.criteria] + ([spec.worst_by] if spec.worst_by else [])
    bad = unknown_metrics(named, known)
    if bad:
        raise SpecError(
            f"{spec.source}: unknown metric {bad[0]!r}; known: {', '.join(sorted(known))} "
            "(events as events[i])"
        )
    keep = tuple(
        dict.fromkeys(metrics + [c.metric for c in spec.criteria] + ([] if delivery else ["position_max_m"]))
    )
    pl = Plan(spec, base, metrics, keep)
    for k in range(spec.n_runs):
        values, noise = values_for(spec, k)
        writes = tuple(writes_for(spec, values, noise if base.kind == "vehicle" else None))
        pl.runs.append((values, noise if spec.noise_seed == "per-run" else None, writes))
    n_check = spec.n_runs if check_all and spec.n_runs <= VALIDATE_ALL_UP_TO else min(spec.n_runs, 1)
    for k in range(n_check):
        values, _, writes = pl.runs[k]
        try:
            materialize(base, list(writes), variant_dir)
        except VariantError as e:
            raise SpecError(f"{spec.source}: run {k} ({_values(values)}): {e}") from None
    return pl


def _values(values: dict[str, Any]) -> str:
    return ", ".join(f"{k} = {json.dumps(v)}" for k, v in values.items()) or "no axes"


def task(pl: Plan, k: int, tag: Any = None, extra: tuple = ()) -> RunTask:
    """Run k of the plan as a task (extra writes after the run's own: hil.sweeps.tune's gains)."""
    values, noise, writes = pl.runs[k]
    s = pl.spec
    return RunTask(
        base=pl.base, k=k, values=values, noise_seed=noise, writes=writes + tuple(extra), keep=pl.keep,
        criteria=tuple(s.criteria), diverged_m=None if pl.base.kind != "vehicle" else s.diverged_m,
        path=s.path, feedback=s.feedback, replay=replay_command(s, k), tag=tag,
    )  # fmt: skip


def open_ledger(spec: SweepSpec, out: Path, resume: bool) -> Ledger:
    """The sweep folder's ledger; a fresh folder, or (resume) one made by the same spec. SpecError else."""
    led = Ledger(out)
    h = spec_hash(spec.text or spec.source)
    old = led.meta("spec_hash")
    if old is None:
        led.set_meta("spec_hash", h)
        led.set_meta("spec_text", spec.text)
    elif old != h:
        led.close()
        raise SpecError(f"{out}: its ledger was made by another spec; give a new --out (or the same spec)")
    elif not resume and led.count():
        n = led.count()
        led.close()
        raise SpecError(f"{out} already holds {n} runs of this sweep; --resume {out} to finish it")
    return led


def run_sweep(spec: SweepSpec, out: Path, backend: str = "pool", workers: int = 2, resume: bool = False,
              address: str | None = None, progress: bool = True, ship_code: bool = False,
              report: bool = True,
              timing: dict[str, float] | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """Run the sweep into out (ledger, rows.parquet, rows.csv, report.md + PNGs); every row, by run.
    timing (filled when given): wall s of the plan, the backend's start, the runs, the export + report."""
    out = Path(out)
    t = timing if timing is not None else {}
    t0 = time.perf_counter()
    led = open_ledger(spec, out, resume)
    try:
        pl = plan(spec, out / "variants")
        t["plan_s"] = time.perf_counter() - t0
        todo = [k for k in range(spec.n_runs) if k not in led.done()]
        bar = SweepProgress(spec.n_runs, spec.n_runs - len(todo), f"{spec.name} ", enabled=progress)
        if todo:
            t1 = time.perf_counter()
            be = make_backend(backend, workers, pl.base, address, ship_code)
            t["start_s"] = time.perf_counter() - t1
            t1 = time.perf_counter()
            try:
                for _tag, row in be.run([task(pl, k) for k in todo]):
                    led.add(row)
                    bar.update(row["status"])
            finally:
                t["runs_s"] = time.perf_counter() - t1
                be.close()
        bar.finish()
        rows = led.rows()
    finally:
        led.close()
    t1 = time.perf_counter()
    export(rows, [a.name for a in spec.axes], pl.metrics, out)
    if report:
        write_report(spec, rows, pl.metrics, out, vehicle_kind=pl.base.kind == "vehicle")
    t["export_report_s"] = time.perf_counter() - t1
    t["total_s"] = time.perf_counter() - t0
    return rows


def replay(spec: SweepSpec, k: int, out: Path) -> str:
    """Fly run k of the sweep alone and write its full run folder (hil.run.scenario_run); its summary."""
    if not 0 <= k < spec.n_runs:
        raise SpecError(f"run {k} is not in this sweep (0..{spec.n_runs - 1})")
    pl = plan(spec, check_all=False)
    values, _, writes = pl.runs[k]
    try:
        sc = materialize(pl.base, list(writes), Path(out) / "variant")
    except VariantError as e:
        raise SpecError(f"run {k}: {e}") from None
    Path(out).mkdir(parents=True, exist_ok=True)
    (Path(out) / "sweep_values.json").write_text(json.dumps({"run": k, "values": values}, indent=1))
    return run_scenario(sc, spec.path, Path(out), progress=False)
