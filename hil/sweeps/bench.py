"""The sweep benchmarks behind `hil bench --only sweep,sweep-hil` (hil.commands.bench prints them).

sweep: the benchmark spec hil/sweeps/bluerov2-60s.toml (60 s of bluerov2-square in process):
- one run alone in this process, warm (the run itself, no sweep around it);
- runs per hour on the process pool with 1 and with 2 workers (the run phase: first task to last row),
  and the 2-worker speed-up (target >= 1.8, the issue's);
- runs per hour on Ray (a local instance with 2 CPUs, started by the bench) at 2 workers, against the pool
  (target: within 10 %, ratio >= 0.9);
- a sweep of `runs` runs end to end on the pool (plan with every variant checked, the runs, ledger,
  Parquet/CSV, report with its plots) and the per-run overhead beyond the run itself: (wall x workers -
  the rows' run time) / runs; its wall time extrapolated to 1000 runs (fixed part + 1000 x per run;
  measured, not extrapolated, when runs >= 1000; target <= 600 s).
sweep-hil: the same spec over --path hil (two processes per run, own ports and CAN bus): runs per hour with
1 and 2 workers and the speed-up.

Each figure is (name, value, unit, target, note); nothing asserts. The machine is shared: compare ratios.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from importlib import resources
from pathlib import Path

from hil.sweeps.campaign import plan, run_sweep
from hil.sweeps.campaign import task as make_task
from hil.sweeps.runner import execute, warm_up
from hil.sweeps.spec import SweepSpec, load_spec

Figure = tuple[str, float, str, str, str]
BENCH_SPEC = "bluerov2-60s.toml"


def bench_spec() -> SweepSpec:
    return load_spec(Path(str(resources.files("hil") / "sweeps" / BENCH_SPEC)))


def _sub(spec: SweepSpec, samples: int, path: str = "inprocess") -> SweepSpec:
    # a distinct text per variant: the ledger keys a folder to its spec's text
    return dataclasses.replace(
        spec, samples=samples, path=path, text=f"{spec.text}\n# bench {samples} {path}"
    )


def _rate(spec: SweepSpec, workers: int, backend: str = "pool") -> tuple[float, dict[str, float], list]:
    """(runs per hour of the run phase, timings, rows) of one sweep in a temp folder."""
    with tempfile.TemporaryDirectory(prefix="hil-sweep-bench-") as d:
        t: dict[str, float] = {}
        rows = run_sweep(spec, Path(d) / "s", backend, workers, progress=False, report=False, timing=t)
    return 3600.0 * len(rows) / max(t.get("runs_s", 0.0), 1e-9), t, rows


def bench_sweep(quick: bool = False, runs: int | None = None) -> list[Figure]:
    """The in-process sweep figures (see the module docstring)."""
    spec = bench_spec()
    n = 8 if quick else 80  # runs per throughput figure: the pool's start (~1-2 s) under 10 % of the phase
    big = runs or (40 if quick else 200)
    pl = plan(_sub(spec, 1), check_all=False)
    warm_up(pl.base)
    t0 = time.perf_counter()
    row = execute(make_task(pl, 0))
    alone = time.perf_counter() - t0
    out: list[Figure] = [("one 60 s run alone (warm)", alone, "s", "", f"status {row['status']}")]
    r1, _, _ = _rate(_sub(spec, n), 1)
    r2, _, _ = _rate(_sub(spec, n), 2)
    out += [
        ("pool, 1 worker", r1, "runs/h", "", f"{n} runs"),
        ("pool, 2 workers", r2, "runs/h", "", f"{n} runs"),
        ("speed-up, 2 workers / 1", r2 / r1, "x", ">= 1.8", ""),
    ]
    try:
        rr, tr, _ = _rate(_sub(spec, n), 2, backend="ray")
        out += [
            ("ray (local, 2 CPUs), 2 workers", rr, "runs/h", "", f"{n} runs; ray.init {tr['start_s']:.1f} s"),
            ("ray / pool at 2 workers", rr / r2, "x", ">= 0.9", ""),
        ]
    except ModuleNotFoundError as e:
        out.append(("ray", float("nan"), "", "", f"not installed ({e.name}): pip install -e '.[cluster]'"))
    with tempfile.TemporaryDirectory(prefix="hil-sweep-bench-") as d:
        t: dict[str, float] = {}
        rows = run_sweep(_sub(spec, big), Path(d) / "s", "pool", 2, progress=False, timing=t)
    flying = sum(r["wall_s"] for r in rows)
    per_run = (t["total_s"] * 2 - flying) / len(rows)
    fixed = t["plan_s"] + t["export_report_s"]
    per_run_wall = (t["total_s"] - fixed) / len(rows)
    est = t["total_s"] if big >= 1000 else fixed * 1000 / big + 1000 * per_run_wall
    out += [
        (f"{big}-run sweep, 2 workers, end to end", t["total_s"], "s", "",
         f"plan {t['plan_s']:.1f} s, runs {t['runs_s']:.1f} s, export + report {t['export_report_s']:.1f} s"),
        ("overhead per run beyond the run itself", per_run, "worker s", "",
         f"mean run {flying / len(rows):.3f} s"),
        ("1000-run sweep, 2 workers", est, "s", "<= 600",
         "measured" if big >= 1000 else f"extrapolated from {big} runs (plan and export scale with runs)"),
    ]  # fmt: skip
    return out


def bench_sweep_hil(quick: bool = False) -> list[Figure]:
    """--path hil: runs per hour with 1 and 2 workers (each run two processes on its own ports and bus)."""
    spec = bench_spec()
    n = 2 if quick else 6
    r1, _, rows1 = _rate(_sub(spec, n, "hil"), 1)
    r2, _, rows2 = _rate(_sub(spec, n, "hil"), 2)
    bad = sum(r["status"] == "error" for r in rows1 + rows2)
    return [
        ("hil path, 1 worker", r1, "runs/h", "", f"{n} runs; {bad} errors"),
        ("hil path, 2 workers", r2, "runs/h", "", f"{n} runs"),
        ("hil path speed-up, 2 workers / 1", r2 / r1, "x", "", "4 processes on 2 cores"),
    ]
