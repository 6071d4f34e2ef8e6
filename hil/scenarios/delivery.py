"""Multicopter delivery scenarios (kind = "multicopter-delivery"): the seed-004 delivery as a scenario file.

    kind = "multicopter-delivery"
    name = "seed004-delivery"
    description = "..."
    vehicle = "quad-x"                  # a multicopter vehicle file (vehicles.multicopter)
    duration_s = 24.0
    [reference]                         # seed 004 section 5: from the ground through the checkpoints
    checkpoints_zup_m = [[0, 0, 5], [1, 0, 5], [1, 1, 5], [0, 1, 5], [0, 0, 5]]   # paper z-up (x, y, z)
    leg_s = 4.0                         # one minimum-jerk leg per checkpoint
    psi_r = 0.0                         # rad
    [wind]                              # vehicle_sim.physics.wind: none | paper | constant | dryden
    model = "paper"
    [[events]]                          # the releases (Table 1; times of shared/seeds/READINGS.md)
    type = "release"
    at_s = 8.0
    payload = "m1"                      # optional: which payload (default: the next attached one)
    [[runs]]                            # one flight per run, same plant and wind; the first is the main one
    label = "adaptive + disturbance observer"
    controller = "stsmc"                # autopilot.control.registry name (stsmc or quad_pid)
    gains = { STS_DIST = 1 }
    notify_release = true               # the mission tells the controller when it releases (default true)
    [metrics]
    tolerance = 0.05                    # relative mass error band
    converge_within_s = 2.0             # "within 5 % within 2 s after each release"
    window_after_s = 2.0                # max error windows start this long after each release

`hil scenario run seed004-delivery` runs it in-process (hil.papers.seed004.run_delivery: plant, mixer and
controller in one loop, lockstep by construction) and writes the run folder: metrics.json, report.md,
runs.npz, tracking.png (the paper's Fig. 3) and mass.png (Fig. 6). `--path hil` flies the first run through
the real stack (hil.papers.seed004_hil: simulator + autopilot, the checkpoints as a mission with DO_GRIPPER
items)
and writes hil_metrics.json, report.md and mass.png. Errors: ScenarioError with one line.
"""

from __future__ import annotations

import json
import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hil.scenarios.model import ScenarioError, _bundled_dir, scenario_kind

KIND = "multicopter-delivery"
TOP = {
    "kind",
    "name",
    "description",
    "vehicle",
    "duration_s",
    "reference",
    "wind",
    "events",
    "runs",
    "metrics",
}


@dataclass
class RunSpec:
    label: str
    controller: str = "stsmc"
    gains: dict[str, float] = field(default_factory=dict)
    notify_release: bool = True


@dataclass
class DeliveryScenario:
    name: str
    description: str
    vehicle: str
    duration_s: float
    checkpoints: list[tuple[float, float, float]]
    leg_s: float
    psi_r: float
    wind: dict[str, Any] | None
    releases: list[tuple[float, str | None]]
    runs: list[RunSpec]
    tolerance: float = 0.05
    converge_within_s: float = 2.0
    window_after_s: float = 2.0
    source: str = ""
    text: str = ""


def _file(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or "/" in name_or_path:
        return p
    return Path(str(_bundled_dir())) / f"{name_or_path}.toml"


def is_delivery_scenario(name_or_path: str) -> bool:
    """True when the bundled name or file is a multicopter-delivery scenario."""
    p = _file(name_or_path)
    try:
        return scenario_kind(p.read_bytes()) == KIND
    except OSError:
        return False


def _num(d: dict, key: str, src: str, default: float | None = None, positive: bool = False) -> float:
    v = d.get(key, default)
    if v is None:
        raise ScenarioError(f"{src}: {key} is missing")
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or (positive and v <= 0):
        raise ScenarioError(
            f"{src}: {key} must be a {'positive ' if positive else ''}finite number, got {v!r}"
        )
    return float(v)


def parse_delivery(data: dict[str, Any], source: str = "<dict>") -> DeliveryScenario:
    """DeliveryScenario from a parsed TOML table; ScenarioError (one line) on any problem."""
    from autopilot.control.registry import available_controllers
    from vehicle_sim.physics.wind import wind_from_table
    from vehicles.files import VehicleFileError
    from vehicles.multicopter import load_multicopter

    src = source
    extra = set(data) - TOP
    if extra:
        raise ScenarioError(f"{src}: unknown keys {sorted(extra)}; allowed {sorted(TOP)}")
    vehicle = data.get("vehicle", "quad-x")
    try:
        model = load_multicopter(vehicle)
    except VehicleFileError as e:
        raise ScenarioError(f"{src}: vehicle {vehicle!r}: {e}") from None
    ref = data.get("reference", {})
    cps = ref.get("checkpoints_zup_m")
    try:
        checkpoints = [tuple(float(x) for x in cp) for cp in cps]
        assert checkpoints and all(len(cp) == 3 and all(map(math.isfinite, cp)) for cp in checkpoints)
    except (TypeError, ValueError, AssertionError):
        raise ScenarioError(
            f"{src}: reference.checkpoints_zup_m must be a list of [x, y, z] (m, z up), got {cps!r}"
        ) from None
    try:
        wind_from_table(data.get("wind"), f"{src}: [wind]")
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    names = [p.name for p in model.payloads]
    releases: list[tuple[float, str | None]] = []
    for i, ev in enumerate(data.get("events", [])):
        w = f"{src}: events[{i}]"
        if ev.get("type") != "release":
            raise ScenarioError(f"{w}: type must be 'release', got {ev.get('type')!r}")
        payload = ev.get("payload")
        if payload is not None and payload not in names:
            raise ScenarioError(f"{w}: payload {payload!r} is not in {vehicle}; its payloads: {names}")
        releases.append((_num(ev, "at_s", w), payload))
    if len(releases) > len(names):
        raise ScenarioError(f"{src}: {len(releases)} releases but {vehicle} carries {len(names)} payloads")
    runs = []
    for i, r in enumerate(data.get("runs", [{"label": "stsmc"}])):
        w = f"{src}: runs[{i}]"
        ctrl = str(r.get("controller", "stsmc"))
        if ctrl not in available_controllers():
            raise ScenarioError(
                f"{w}: unknown controller {ctrl!r}; known: {', '.join(available_controllers())}"
            )
        gains = r.get("gains", {})
        if not isinstance(gains, dict):
            raise ScenarioError(f"{w}: gains must be a table of NAME = number")
        runs.append(
            RunSpec(str(r.get("label", ctrl)), ctrl, dict(gains), bool(r.get("notify_release", True)))
        )
    met = data.get("metrics", {})
    sc = DeliveryScenario(
        name=str(data.get("name", Path(source).stem)),
        description=str(data.get("description", "")),
        vehicle=vehicle,
        duration_s=_num(data, "duration_s", src, positive=True),
        checkpoints=checkpoints,
        leg_s=_num(ref, "leg_s", f"{src}: [reference]", 4.0, positive=True),
        psi_r=_num(ref, "psi_r", f"{src}: [reference]", 0.0),
        wind=data.get("wind"),
        releases=sorted(releases, key=lambda r: r[0]),
        runs=runs,
        tolerance=_num(met, "tolerance", f"{src}: [metrics]", 0.05, positive=True),
        converge_within_s=_num(met, "converge_within_s", f"{src}: [metrics]", 2.0, positive=True),
        window_after_s=_num(met, "window_after_s", f"{src}: [metrics]", 2.0, positive=True),
        source=source,
    )
    for spec in sc.runs:  # unknown gains fail at load time, not mid-run
        try:
            _controller(spec, model)
        except ValueError as e:
            raise ScenarioError(f"{src}: run {spec.label!r}: {e}") from None
    return sc


def load_delivery(name_or_path: str) -> DeliveryScenario:
    p = _file(name_or_path)
    if not p.is_file():
        raise ScenarioError(f"scenario file {p} not found")
    raw = p.read_bytes()
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{p.name}: not valid TOML ({e})") from None
    sc = parse_delivery(data, p.name)
    sc.text = raw.decode("utf-8")
    return sc


def _controller(spec: RunSpec, model):
    from autopilot.control.registry import make_controller

    c = make_controller(spec.controller, model)
    known = {p.name for p in c.params()}
    for k, v in spec.gains.items():
        if k not in known:
            raise ValueError(
                f"controller {spec.controller} has no gain {k!r}; known: {', '.join(sorted(known))}"
            )
        c.set_param(k, float(v))
    return c


# ------------------------------------------------------------------------------------------------ running
def run_all(sc: DeliveryScenario) -> dict[str, Any]:
    """Fly every run of the scenario in-process; returns {label: RunLog} and the wall time."""
    from hil.papers.seed004 import delivery_reference, run_delivery
    from vehicle_sim.physics.wind import wind_from_table
    from vehicles.multicopter import load_multicopter

    model = load_multicopter(sc.vehicle)
    logs = {}
    t0 = time.monotonic()
    for spec in sc.runs:
        c = _controller(spec, model)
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
    from hil.papers.seed004 import plot_mass, plot_tracking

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


def main_run(name: str, path: str, out: Path | None) -> int:
    """`hil scenario run` for a delivery scenario (hil.commands.scenario dispatches here)."""
    from hil.cli import UserError

    try:
        sc = load_delivery(name)
    except ScenarioError as e:
        raise UserError(str(e)) from None
    out = out or Path("runs") / f"{sc.name}-{path}"
    if path == "hil":
        return _main_hil(sc, out)
    result = run_all(sc)
    metrics = write_delivery_run(sc, result, out)
    sim_s = sc.duration_s * len(sc.runs)
    print(
        f"hil scenario: {sc.name} [inprocess] {summary(sc, metrics)}; {sim_s:.0f} sim s in "
        f"{result['wall_s']:.1f} wall s = {sim_s / max(result['wall_s'], 1e-9):.0f}x real time; "
        f"run folder {out}"
    )
    return 0


def _main_hil(sc: DeliveryScenario, out: Path) -> int:
    """--path hil: the scenario's first run through the real stack (hil.papers.seed004_hil: simulator +
    autopilot in
    lockstep, the checkpoints as a mission with DO_GRIPPER items); writes hil_metrics.json and report.md."""
    from hil.cli import UserError
    from hil.papers.seed004_hil import run_hil_delivery, summary, write_hil_report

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
    print(f"hil scenario: {sc.name} [hil] {spec.label}: {summary(met)}; run folder {out}")
    return 0
