"""The sweep spec: a TOML file parsed into a SweepSpec with one-line refusals (SpecError). Pure: no run, no
file written (``load_spec`` only reads the spec).

    [sweep]
    name = "pid-payload"                  # default: the file's stem
    scenario = "bluerov2-square"          # bundled name or .toml path (relative to the spec's folder)
    path = "inprocess"                    # or "hil": two processes per run, each on free ports and its bus
    samples = 200                         # runs per grid point (all runs when there is no grid axis)
    seed = 1                              # the sweep seed: run k's streams come from (seed, k) only
    noise_seed = "per-run"                # or "scenario": every run keeps the scenario's sensor seed
    feedback = "estimate"                 # in-process only: "truth" = the seeds' full-state feedback
    metrics = ["position_rmse_m", "dof.z.max_abs"]   # hil.sweeps.rows names; default: rows.DEFAULT_METRICS
    criteria = ["position_max_m <= 0.5"]  # all must hold for status ok
    diverged_m = 10.0                     # position error beyond this (or not finite): diverged

    [set]                                 # fixed values for every run (same paths as the axes)
    "scenario.duration_s" = 60.0

    [[axes]]                              # one table per axis
    path = "scenario.events[0].mass_kg"   # or paths = [...]: the same value at each (joint = true: a list
    dist = "uniform"                      #   value per sample, one element per path)
    low = 0.0                             # uniform | loguniform: low, high; normal: mean, std, optional
    high = 5.0                            #   low / high (redrawn outside); integer: low, high inclusive;
    mode = "set"                          #   choice: values, optional weights; no dist + values: a grid
    name = "payload_kg"                   # the column name (default: the path)

    [report]
    worst_by = "position_max_m"           # the metric that ranks the worst cases (default: the first)
    worst = 5

Paths are hil.sweeps.paths paths; spec.check_paths (hil.sweeps.campaign) checks them against the base files
and every sampled value through the scenario and vehicle parsers before any run.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.sweeps.paths import MODES, PathError, parse_path

DISTS = ("uniform", "normal", "loguniform", "choice", "integer")
RUN_PATHS = ("inprocess", "hil")
SWEEP_KEYS = {
    "name", "scenario", "path", "samples", "seed", "noise_seed", "feedback", "metrics", "criteria",
    "diverged_m", "description",
}  # fmt: skip
TOP_KEYS = {"sweep", "set", "axes", "report", "tune"}
AXIS_KEYS = {
    "path",
    "paths",
    "joint",
    "dist",
    "low",
    "high",
    "mean",
    "std",
    "values",
    "weights",
    "mode",
    "name",
}
_CRIT = re.compile(r"^\s*([A-Za-z_][\w.\[\]]*)\s*(<=|>=|==|<|>)\s*([-+0-9.eE]+|inf|-inf)\s*$")


class SpecError(ValueError):
    """A bad sweep or tune spec: one line naming the file, the key and what is wrong."""


@dataclass(frozen=True)
class Axis:
    name: str
    paths: tuple[str, ...]
    dist: str  # "grid" or one of DISTS
    params: dict[str, Any]
    mode: str = "set"
    joint: bool = False

    @property
    def grid_size(self) -> int:
        return len(self.params["values"]) if self.dist == "grid" else 1


@dataclass(frozen=True)
class Criterion:
    metric: str
    op: str
    bound: float

    def holds(self, value: float | None) -> bool:
        if value is None or not math.isfinite(value):
            return False
        return {
            "<=": value <= self.bound,
            "<": value < self.bound,
            ">=": value >= self.bound,
            ">": value > self.bound,
            "==": value == self.bound,
        }[self.op]

    def __str__(self) -> str:
        return f"{self.metric} {self.op} {self.bound:g}"


@dataclass
class SweepSpec:
    name: str
    scenario: str  # a bundled name or an absolute path
    path: str = "inprocess"
    samples: int = 1
    seed: int = 0
    noise_seed: str = "per-run"
    feedback: str = "estimate"
    metrics: list[str] | None = None  # None: hil.sweeps.rows.DEFAULT_METRICS
    criteria: list[Criterion] = field(default_factory=list)
    diverged_m: float = 10.0
    fixed: list[tuple[str, Any]] = field(default_factory=list)  # [set]
    axes: list[Axis] = field(default_factory=list)
    worst_by: str | None = None
    worst: int = 5
    description: str = ""
    source: str = "<dict>"
    text: str = ""
    tune: dict[str, Any] | None = None  # the raw [tune] table (hil.sweeps.tune parses it)

    @property
    def grid_points(self) -> int:
        n = 1
        for a in self.axes:
            n *= a.grid_size
        return n

    @property
    def n_runs(self) -> int:
        return self.grid_points * self.samples


def _int(t: dict, key: str, where: str, default: int, low: int = 0) -> int:
    v = t.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or v < low:
        raise SpecError(f"{where}.{key} must be an integer >= {low}, got {v!r}")
    return v


def _num(t: dict, key: str, where: str) -> float:
    v = t.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise SpecError(f"{where}: {key} must be a finite number, got {v!r}")
    return float(v)


def parse_criterion(text: Any, where: str) -> Criterion:
    m = _CRIT.match(str(text))
    if not isinstance(text, str) or m is None:
        raise SpecError(f"{where}: criterion {text!r} must read 'METRIC OP NUMBER' (OP one of <= < >= > ==)")
    return Criterion(m.group(1), m.group(2), float(m.group(3)))


def _axis_params(t: dict, dist: str, where: str) -> dict[str, Any]:
    """The numbers of one distribution, checked (low < high, std > 0, log ranges > 0, choices)."""
    if dist in ("grid", "choice"):
        vals = t.get("values")
        if not isinstance(vals, list) or not vals:
            raise SpecError(f"{where}: values must be a non-empty list")
        p: dict[str, Any] = {"values": list(vals)}
        if "weights" in t:
            w = t["weights"]
            if dist == "grid" or not isinstance(w, list) or len(w) != len(vals):
                raise SpecError(f"{where}: weights must be a list as long as values (choice only)")
            if any(not isinstance(x, int | float) or isinstance(x, bool) or x < 0 for x in w) or sum(w) <= 0:
                raise SpecError(f"{where}: weights must be numbers >= 0 with a positive sum")
            p["weights"] = [float(x) for x in w]
        return p
    if dist == "normal":
        p = {"mean": _num(t, "mean", where), "std": _num(t, "std", where)}
        if p["std"] <= 0:
            raise SpecError(f"{where}: std must be > 0, got {p['std']}")
        p["low"] = _num(t, "low", where) if "low" in t else -math.inf
        p["high"] = _num(t, "high", where) if "high" in t else math.inf
        if not p["low"] < p["mean"] < p["high"]:
            raise SpecError(f"{where}: low < mean < high must hold")
        return p
    p = {"low": _num(t, "low", where), "high": _num(t, "high", where)}
    if dist == "integer":
        if not all(float(p[k]).is_integer() for k in ("low", "high")) or p["low"] > p["high"]:
            raise SpecError(f"{where}: integer needs whole low <= high")
        return {k: int(v) for k, v in p.items()}
    if not p["low"] < p["high"]:
        raise SpecError(f"{where}: low must be < high, got {p['low']} and {p['high']}")
    if dist == "loguniform" and p["low"] <= 0:
        raise SpecError(f"{where}: loguniform needs low > 0, got {p['low']}")
    return p


def parse_axis(t: Any, i: int, src: str) -> Axis:
    where = f"{src}: axes[{i}]"
    if not isinstance(t, dict):
        raise SpecError(f"{where} must be a table ([[axes]])")
    extra = set(t) - AXIS_KEYS
    if extra:
        raise SpecError(f"{where}: unknown keys {sorted(extra)}; allowed {sorted(AXIS_KEYS)}")
    if ("path" in t) == ("paths" in t):
        raise SpecError(f"{where}: give exactly one of path or paths")
    paths = [t["path"]] if "path" in t else t["paths"]
    if not isinstance(paths, list) or not paths or not all(isinstance(p, str) for p in paths):
        raise SpecError(f"{where}: paths must be a non-empty list of strings")
    for p in paths:
        try:
            parse_path(p)
        except PathError as e:
            raise SpecError(f"{where}: {e}") from None
    dist = str(t.get("dist", "grid" if "values" in t else ""))
    if dist not in (*DISTS, "grid"):
        raise SpecError(f"{where}: dist must be one of {', '.join(DISTS)} (or values = [...] for a grid)")
    mode = str(t.get("mode", "set"))
    if mode not in MODES:
        raise SpecError(f"{where}: mode must be one of {', '.join(MODES)}, got {mode!r}")
    joint = bool(t.get("joint", False))
    params = _axis_params(t, dist, where)
    if joint:
        if dist not in ("grid", "choice"):
            raise SpecError(f"{where}: joint = true needs values (a grid or a choice)")
        if any(not isinstance(v, list) or len(v) != len(paths) for v in params["values"]):
            raise SpecError(
                f"{where}: joint = true: every value must be a list of {len(paths)} (one per path)"
            )
    name = str(t.get("name", paths[0] if len(paths) == 1 else "+".join(paths)))
    return Axis(name, tuple(paths), dist, params, mode, joint)


def parse_spec(data: dict[str, Any], source: str = "<dict>", base_dir: Path | None = None) -> SweepSpec:
    """SweepSpec from a parsed TOML table; SpecError (one line) on a bad key, value or range. The scenario
    file is not opened here (hil.sweeps.campaign.plan does, with every path and sampled value)."""
    # long: one block per key of [sweep], in the docstring's order; split, the refusals would scatter
    src = source
    extra = set(data) - TOP_KEYS
    if extra:
        raise SpecError(f"{src}: unknown tables {sorted(extra)}; allowed {sorted(TOP_KEYS)}")
    sw = data.get("sweep")
    if not isinstance(sw, dict):
        raise SpecError(f"{src}: missing the [sweep] table")
    extra = set(sw) - SWEEP_KEYS
    if extra:
        raise SpecError(f"{src}: [sweep]: unknown keys {sorted(extra)}; allowed {sorted(SWEEP_KEYS)}")
    where = f"{src}: sweep"
    scen = sw.get("scenario")
    if not isinstance(scen, str) or not scen:
        raise SpecError(f"{where}.scenario is missing (a bundled scenario name or a .toml path)")
    if (scen.endswith(".toml") or "/" in scen) and base_dir is not None and not Path(scen).is_absolute():
        scen = str((Path(base_dir) / scen).resolve())
    spec = SweepSpec(name=str(sw.get("name", Path(source).stem)), scenario=scen, source=src)
    spec.description = str(sw.get("description", ""))
    spec.path = str(sw.get("path", "inprocess"))
    if spec.path not in RUN_PATHS:
        raise SpecError(f"{where}.path must be one of {', '.join(RUN_PATHS)}, got {spec.path!r}")
    spec.samples = _int(sw, "samples", where, 1, low=1)
    spec.seed = _int(sw, "seed", where, 0)
    spec.noise_seed = str(sw.get("noise_seed", "per-run"))
    if spec.noise_seed not in ("per-run", "scenario"):
        raise SpecError(f"{where}.noise_seed must be 'per-run' or 'scenario', got {spec.noise_seed!r}")
    spec.feedback = str(sw.get("feedback", "estimate"))
    if spec.feedback not in ("estimate", "truth") or (spec.feedback == "truth" and spec.path == "hil"):
        raise SpecError(f"{where}.feedback must be 'estimate' or 'truth' (truth: in-process only)")
    if "metrics" in sw:
        m = sw["metrics"]
        if not isinstance(m, list) or not m or not all(isinstance(x, str) for x in m):
            raise SpecError(f"{where}.metrics must be a non-empty list of metric names")
        spec.metrics = list(dict.fromkeys(m))
    crit = sw.get("criteria", [])
    if not isinstance(crit, list):
        raise SpecError(f"{where}.criteria must be a list of 'METRIC OP NUMBER' strings")
    spec.criteria = [parse_criterion(c, f"{where}.criteria[{i}]") for i, c in enumerate(crit)]
    if "diverged_m" in sw:
        spec.diverged_m = _num(sw, "diverged_m", where)
        if spec.diverged_m <= 0:
            raise SpecError(f"{where}.diverged_m must be > 0")
    fixed = data.get("set", {})
    if not isinstance(fixed, dict):
        raise SpecError(f'{src}: [set] must be a table of "path" = value')
    for p, v in fixed.items():
        try:
            parse_path(p)
        except PathError as e:
            raise SpecError(f"{src}: [set]: {e}") from None
        spec.fixed.append((p, v))
    axes = data.get("axes", [])
    if not isinstance(axes, list):
        raise SpecError(f"{src}: axes must be an array of tables ([[axes]])")
    spec.axes = [parse_axis(t, i, src) for i, t in enumerate(axes)]
    names = [a.name for a in spec.axes]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise SpecError(f"{src}: axis names must be unique; repeated: {', '.join(dup)} (give name = ...)")
    rep = data.get("report", {})
    if not isinstance(rep, dict) or set(rep) - {"worst_by", "worst"}:
        raise SpecError(f"{src}: [report] takes worst_by and worst only")
    spec.worst_by = rep.get("worst_by")
    spec.worst = _int(rep, "worst", f"{src}: report", 5, low=1)
    tune = data.get("tune")
    if tune is not None and not isinstance(tune, dict):
        raise SpecError(f"{src}: [tune] must be a table")
    spec.tune = tune
    return spec


def load_spec(path: str | Path) -> SweepSpec:
    """The spec in a TOML file; SpecError (one line) when it is missing, not TOML or bad."""
    p = Path(path)
    if not p.is_file():
        raise SpecError(f"sweep spec {path} not found")
    raw = p.read_bytes()
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise SpecError(f"{p}: not valid TOML ({e})") from None
    spec = parse_spec(data, str(p), p.resolve().parent)
    spec.text = raw.decode("utf-8")
    return spec
