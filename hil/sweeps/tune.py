"""`hil tune SPEC.toml`: a controller's gains tuned with Optuna over sampled scenarios, checked on held-out
samples the tuner never saw.

The spec is a sweep spec (its scenario, axes, [set], criteria) with a [tune] table:

    [tune]
    scenarios = ["bluerov2-square"]   # the scenarios tuned over (default: [sweep].scenario); several keep
                                      # the gains from fitting one case
    trials = 40                       # the budget: Optuna trials (each one flies every training run)
    sampler = "tpe"                   # tpe (optuna.samplers.TPESampler) or cmaes (needs the cmaes package)
    seed = 0                          # the sampler's seed
    train_samples = 4                 # per scenario: runs 0.. of the sweep drawn with [sweep].seed
    holdout_samples = 20              # per scenario: runs drawn with holdout_seed, flown only at the end
    holdout_seed = 1001
    objective = [{ metric = "dof.z.itae", weight = 1.0 },
                 { metric = "thrust.total_impulse_n_s", weight = 1e-3 }]
    constraints = ["position_max_m <= 1.0", "saturated_fraction <= 0.05"]   # per run
    penalty = 100.0                   # added per run that has no value or breaks a constraint (see cost)
    [tune.params]                     # the tunable gains (the controller's parameter names) and ranges
    PID_KP_Z = { low = 5.0, high = 120.0, log = true }

A trial's objective: the mean over its runs of sum(weight x metric) (+ `penalty` when the run breaks a
constraint); a run without a value of a metric (error, diverged) costs 2 x penalty. The study is an Optuna
SQLite storage (DIR/study.db): `hil tune SPEC --out DIR` again resumes it up to `trials`. The first trial
is the controller's defaults (when they lie in the ranges), so the study knows where it starts. Trials run
`workers` at a time, their runs spread over the backend. Outputs in DIR: tuned.params.json (the autopilot's
--params file), holdout.csv (every held-out run with the defaults and with the tuned gains) and
report.md (the held-out comparison, the optimisation history plot).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from autopilot.control.registry import make_controller
from autopilot.gcs.params import FILE_FORMAT, FORMAT_KEY
from hil.sweeps.backends import make_backend
from hil.sweeps.campaign import Plan, plan, task
from hil.sweeps.report import _f
from hil.sweeps.spec import Criterion, SpecError, SweepSpec, parse_criterion
from hil.sweeps.stats import wilson
from hil.sweeps.variant import materialize
from vehicles.model import parse_vehicle

TUNE_KEYS = {
    "scenarios", "trials", "sampler", "seed", "train_samples", "holdout_samples", "holdout_seed", "objective",
    "constraints", "penalty", "params",
}  # fmt: skip
GAIN_PATH = "scenario.controller.gains."


@dataclass(frozen=True)
class Param:
    name: str
    low: float
    high: float
    log: bool = False


@dataclass
class TuneSpec:
    params: list[Param]
    objective: list[tuple[str, float]]
    constraints: list[Criterion] = field(default_factory=list)
    scenarios: list[str] = field(default_factory=list)
    trials: int = 20
    sampler: str = "tpe"
    seed: int = 0
    train_samples: int = 4
    holdout_samples: int = 20
    holdout_seed: int = 1001
    penalty: float = 100.0

    @property
    def metrics(self) -> list[str]:
        return list(dict.fromkeys([m for m, _ in self.objective] + [c.metric for c in self.constraints]))


def _pos_int(t: dict, key: str, where: str, default: int) -> int:
    v = t.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise SpecError(f"{where}.{key} must be an integer >= 1, got {v!r}")
    return v


def parse_tune(spec: SweepSpec) -> TuneSpec:
    """The [tune] table of a spec; SpecError (one line)."""
    # long: one block per key of [tune], in the docstring's order
    t = spec.tune
    where = f"{spec.source}: tune"
    if t is None:
        raise SpecError(f"{spec.source}: no [tune] table (a tune spec is a sweep spec with [tune])")
    extra = set(t) - TUNE_KEYS
    if extra:
        raise SpecError(f"{where}: unknown keys {sorted(extra)}; allowed {sorted(TUNE_KEYS)}")
    ps = t.get("params")
    if not isinstance(ps, dict) or not ps:
        raise SpecError(f"{where}.params must name at least one gain: NAME = {{ low = a, high = b }}")
    params = []
    for name, r in ps.items():
        if not isinstance(r, dict) or set(r) - {"low", "high", "log"} or not {"low", "high"} <= set(r):
            raise SpecError(f"{where}.params.{name} must be {{ low = a, high = b, log = false }}")
        lo, hi = r["low"], r["high"]
        if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in (lo, hi)) or not lo < hi:
            raise SpecError(f"{where}.params.{name}: low < high must hold, got {lo!r} and {hi!r}")
        if r.get("log") and lo <= 0:
            raise SpecError(f"{where}.params.{name}: log = true needs low > 0")
        params.append(Param(str(name), float(lo), float(hi), bool(r.get("log", False))))
    obj = t.get("objective")
    if not isinstance(obj, list) or not obj:
        raise SpecError(f"{where}.objective must be a list of {{ metric = NAME, weight = W }}")
    terms = []
    for i, o in enumerate(obj):
        if not isinstance(o, dict) or not isinstance(o.get("metric"), str):
            raise SpecError(f"{where}.objective[{i}] must be {{ metric = NAME, weight = W }}")
        w = o.get("weight", 1.0)
        if isinstance(w, bool) or not isinstance(w, int | float) or not math.isfinite(w):
            raise SpecError(f"{where}.objective[{i}].weight must be a finite number")
        terms.append((o["metric"], float(w)))
    sampler = str(t.get("sampler", "tpe"))
    if sampler not in ("tpe", "cmaes"):
        raise SpecError(f"{where}.sampler must be 'tpe' or 'cmaes', got {sampler!r}")
    scen = t.get("scenarios", [spec.scenario])
    if not isinstance(scen, list) or not scen or not all(isinstance(s, str) for s in scen):
        raise SpecError(f"{where}.scenarios must be a non-empty list of scenario names or files")
    base = Path(spec.source).resolve().parent if spec.source.endswith(".toml") else None
    scen = [str((base / s).resolve()) if base and (s.endswith(".toml") or "/" in s) else s for s in scen]
    cons = t.get("constraints", [])
    if not isinstance(cons, list):
        raise SpecError(f"{where}.constraints must be a list of 'METRIC OP NUMBER'")
    penalty = t.get("penalty", 100.0)
    if isinstance(penalty, bool) or not isinstance(penalty, int | float) or penalty < 0:
        raise SpecError(f"{where}.penalty must be a number >= 0")
    return TuneSpec(
        params=params,
        objective=terms,
        constraints=[parse_criterion(c, f"{where}.constraints[{i}]") for i, c in enumerate(cons)],
        scenarios=scen,
        trials=_pos_int(t, "trials", where, 20),
        sampler=sampler,
        seed=int(t.get("seed", 0)),
        train_samples=_pos_int(t, "train_samples", where, 4),
        holdout_samples=_pos_int(t, "holdout_samples", where, 20),
        holdout_seed=int(t.get("holdout_seed", 1001)),
        penalty=float(penalty),
    )


# --------------------------------------------------------------------------------------------- the maths
def run_cost(row: dict[str, Any], ts: TuneSpec) -> tuple[float, bool]:
    """(cost, feasible) of one run: sum(weight x metric), + penalty when a constraint breaks; 2 x penalty
    when a metric has no value (feasible False in both cases)."""
    m = row["metrics"]
    vals = [m.get(name) for name, _ in ts.objective]
    if any(v is None or not math.isfinite(v) for v in vals):
        return ts.penalty + ts.penalty, False
    cost = sum(w * v for (_, w), v in zip(ts.objective, vals))
    ok = all(c.holds(m.get(c.metric)) for c in ts.constraints)
    return cost + (0.0 if ok else ts.penalty), ok


def objective(rows: list[dict[str, Any]], ts: TuneSpec) -> float:
    """A trial's objective: the mean run cost."""
    return sum(run_cost(r, ts)[0] for r in rows) / max(len(rows), 1)


# --------------------------------------------------------------------------------------------- the edges
def _plans(spec: SweepSpec, ts: TuneSpec, seed: int, samples: int) -> list[Plan]:
    """One plan per scenario: the sweep's axes drawn with `seed`, `samples` per grid point."""
    keep = list(dict.fromkeys((spec.metrics or []) + ts.metrics))
    out = []
    for s in ts.scenarios:
        sub = dataclasses.replace(
            spec, scenario=s, seed=seed, samples=samples, metrics=keep or None, tune=None
        )
        out.append(plan(sub))
    return out


def defaults(pl: Plan, ts: TuneSpec) -> dict[str, float]:
    """The controller's values of the tuned gains in the base scenario (its gains, else the defaults);
    SpecError when a name is not one of the controller's parameters."""
    sc = materialize(pl.base, [])
    model = parse_vehicle(copy.deepcopy(pl.base.model or pl.base.vehicle), "the base vehicle")
    ctl = make_controller(sc.controller.name, model)
    specs = {p.name: p for p in ctl.params()}
    out = {}
    for p in ts.params:
        if p.name not in specs:
            raise SpecError(f"tune.params: {sc.controller.name} has no parameter {p.name!r}; known: "
                            f"{', '.join(specs)}")  # fmt: skip
        out[p.name] = float(sc.controller.gains.get(p.name, specs[p.name].default))
    return out


def _gain_writes(gains: dict[str, float]) -> tuple:
    return tuple((GAIN_PATH + k, float(v), "set") for k, v in gains.items())


def evaluate(be, plans: list[Plan], gain_sets: list[tuple[Any, dict[str, float]]]) -> dict[Any, list[dict]]:
    """Fly every run of every plan once per gain set (tag, gains) on the backend; {tag: rows}."""
    tasks = [task(pl, k, tag=(tag, i), extra=_gain_writes(g))
             for tag, g in gain_sets for i, pl in enumerate(plans)
             for k in range(pl.spec.n_runs)]  # fmt: skip
    out: dict[Any, list[dict]] = {tag: [] for tag, _ in gain_sets}
    for (tag, i), row in be.run(tasks):
        out[tag].append({**row, "scenario": Path(plans[i].spec.scenario).stem})
    for rows in out.values():
        rows.sort(key=lambda r: (r["scenario"], r["run"]))
    return out


def _sampler(ts: TuneSpec):
    import optuna

    if ts.sampler == "cmaes":
        try:
            import cmaes  # noqa: F401  (optuna's CmaEsSampler needs it)
        except ModuleNotFoundError:
            raise SpecError("tune.sampler = 'cmaes' needs the cmaes package (pip install cmaes)") from None
        return optuna.samplers.CmaEsSampler(seed=ts.seed)
    return optuna.samplers.TPESampler(seed=ts.seed)


def run_tune(spec: SweepSpec, out: Path, backend: str = "pool", workers: int = 2, address: str | None = None,
             progress: bool = True, ship_code: bool = False) -> dict[str, Any]:  # fmt: skip
    """Tune, write DIR/tuned.params.json, holdout.csv and report.md; the summary numbers."""
    # long: the study's life in order (plans, baseline, trials in batches, held-out check, files)
    import optuna

    ts = parse_tune(spec)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    train = _plans(spec, ts, spec.seed, ts.train_samples)
    if ts.holdout_seed == spec.seed:
        raise SpecError(f"{spec.source}: tune.holdout_seed must differ from [sweep].seed (held-out samples)")
    holdout = _plans(spec, ts, ts.holdout_seed, ts.holdout_samples)
    base_gains = defaults(train[0], ts)
    for pl in train:  # every gain at both ends of its range flies (the parsers accept it) before any trial
        for end in ("low", "high"):
            g = {p.name: getattr(p, end) for p in ts.params}
            try:
                materialize(pl.base, list(pl.runs[0][2] + _gain_writes(g)))
            except ValueError as e:
                raise SpecError(f"{spec.source}: tune.params at their {end} ends: {e}") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        study_name=spec.name, storage=f"sqlite:///{out / 'study.db'}", load_if_exists=True,
        direction="minimize", sampler=_sampler(ts),
    )  # fmt: skip
    inside = all(p.low <= base_gains[p.name] <= p.high for p in ts.params)
    if not study.trials and inside:
        study.enqueue_trial(base_gains)
    be = make_backend(backend, workers, train[0].base, address, ship_code)
    try:
        base_obj = objective(evaluate(be, train, [("defaults", base_gains)])["defaults"], ts)
        done = sum(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)
        while done < ts.trials:
            batch = [study.ask() for _ in range(min(be.workers, ts.trials - done))]
            sets = []
            for tr in batch:
                g = {p.name: tr.suggest_float(p.name, p.low, p.high, log=p.log) for p in ts.params}
                sets.append((tr.number, g))
            res = evaluate(be, train, sets)
            for tr in batch:
                study.tell(tr, objective(res[tr.number], ts))
            done += len(batch)
            if progress:
                print(f"hil tune: {done}/{ts.trials} trials, best {study.best_value:.6g} "
                      f"(defaults {base_obj:.6g})", flush=True)  # fmt: skip
        tuned = {p.name: float(study.best_params[p.name]) for p in ts.params}
        held = evaluate(be, holdout, [("defaults", base_gains), ("tuned", tuned)])
    finally:
        be.close()
    params_file = out / "tuned.params.json"
    params_file.write_text(json.dumps({**tuned, FORMAT_KEY: FILE_FORMAT}, indent=1, sort_keys=True) + "\n")
    result = {
        "defaults": base_gains, "tuned": tuned, "train_objective_defaults": base_obj,
        "train_objective_tuned": study.best_value, "trials": len(study.trials),
        "holdout_objective_defaults": objective(held["defaults"], ts),
        "holdout_objective_tuned": objective(held["tuned"], ts),
        "holdout_runs": len(held["tuned"]),
        "holdout_tuned_better": sum(run_cost(t, ts)[0] < run_cost(d, ts)[0]
                                    for t, d in zip(held["tuned"], held["defaults"])),
    }  # fmt: skip
    (out / "tune.json").write_text(json.dumps(result, indent=1) + "\n")
    _write_holdout(held, ts, out)
    _write_report(spec, ts, study, result, held, out)
    return result


def _write_holdout(held: dict[str, list[dict]], ts: TuneSpec, out: Path) -> None:
    """holdout.csv: scenario, run, gains (defaults | tuned), status, cost, the metrics."""
    import csv

    with (out / "holdout.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["scenario", "run", "gains", "status", "cost", *ts.metrics])
        for tag, rows in held.items():
            for r in rows:
                w.writerow([r["scenario"], r["run"], tag, r["status"], run_cost(r, ts)[0],
                            *[r["metrics"].get(m) for m in ts.metrics]])  # fmt: skip


def _write_report(spec, ts: TuneSpec, study, result: dict[str, Any], held, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    vals = [t.value for t in study.trials if t.value is not None]
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot(range(len(vals)), vals, ".", label="trial")
    ax.plot(range(len(vals)), [min(vals[: i + 1]) for i in range(len(vals))], "-", label="best so far")
    ax.axhline(result["train_objective_defaults"], color="k", ls="--", lw=1, label="defaults")
    ax.set_xlabel("trial")
    ax.set_ylabel("objective (training runs)")
    ax.set_yscale("log" if vals and min(vals) > 0 else "linear")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "history.png", dpi=80)
    plt.close(fig)
    n = result["holdout_runs"]
    ok = {tag: sum(r["status"] == "ok" for r in rows) for tag, rows in held.items()}
    terms = " + ".join(f"{w:g} x {m}" for m, w in ts.objective)
    lines = [
        f"# Tuning {spec.name}", "",
        f"Scenarios {', '.join(Path(s).stem for s in ts.scenarios)}; "
        f"tuned {', '.join(p.name for p in ts.params)} "
        f"with Optuna {ts.sampler} (seed {ts.seed}), {result['trials']} trials x {ts.train_samples} training "
        f"samples per scenario (sweep seed {spec.seed}); held out: {ts.holdout_samples} samples per scenario "
        f"(seed {ts.holdout_seed}), never seen by the tuner.", "",
        f"Objective per run: {terms}; constraints {', '.join(f'`{c}`' for c in ts.constraints) or 'none'} "
        f"(+{ts.penalty:g} per run that breaks one or has no value); a trial's objective is the mean.", "",
        "| gain | default | tuned | range |", "|---|---|---|---|",
        *[f"| {p.name} | {_f(result['defaults'][p.name])} | {_f(result['tuned'][p.name])} | "
          f"{p.low:g} .. {p.high:g}{' (log)' if p.log else ''} |" for p in ts.params],
        "", "| | defaults | tuned |", "|---|---|---|",
        f"| training objective | {_f(result['train_objective_defaults'])} | "
        f"{_f(result['train_objective_tuned'])} |",
        f"| held-out objective ({n} runs) | {_f(result['holdout_objective_defaults'])} | "
        f"{_f(result['holdout_objective_tuned'])} |",
    ]  # fmt: skip
    for tag in ("defaults", "tuned"):
        lo, hi = wilson(ok[tag], n)
        lines.append(f"| held-out pass rate ({tag}) | {100 * ok[tag] / max(n, 1):.0f} % "
                     f"(95 % {100 * lo:.0f}-{100 * hi:.0f} %) | |")  # fmt: skip
    lines += [
        f"| held-out runs where the tuned gains cost less | | {result['holdout_tuned_better']} of {n} |",
        "", "The autopilot loads the tuned gains with `--params tuned.params.json`; every held-out run is in "
        "holdout.csv.", "", "![history](history.png)", "",
    ]  # fmt: skip
    (out / "report.md").write_text("\n".join(lines))
