"""Run k's values from (sweep seed, k) only: pure, no I/O.

The runs of a spec are grid points x samples: run k sits at grid point k // samples (the grid axes' values
in mixed radix, the first axis slowest) and draws its distribution axes, in axis order, from a numpy
Generator seeded with SeedSequence([seed, k]).spawn(2)[0]; its sensor-noise seed (noise_seed = "per-run")
is SeedSequence([seed, k]).spawn(2)[1]'s first word. No state passes from one run to another, so the same
spec gives the same values whatever the backend, the worker count or the order runs are done in.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hil.sweeps.spec import Axis, SpecError, SweepSpec

MAX_REDRAWS = 1000  # a bounded normal redrawn more often than this has bounds that cut off almost all of it


def _streams(seed: int, k: int) -> tuple[np.random.Generator, int]:
    axes_ss, noise_ss = np.random.SeedSequence([int(seed), int(k)]).spawn(2)
    return np.random.default_rng(axes_ss), int(noise_ss.generate_state(1)[0] & 0x7FFFFFFF)


def _plain(v: Any) -> Any:
    """numpy scalars as Python numbers (the rows and the TOML the runs read take plain values)."""
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    return v


def draw(axis: Axis, rng: np.random.Generator) -> Any:
    """One value of a distribution axis."""
    p = axis.params
    if axis.dist == "uniform":
        return float(rng.uniform(p["low"], p["high"]))
    if axis.dist == "loguniform":
        return float(math.exp(rng.uniform(math.log(p["low"]), math.log(p["high"]))))
    if axis.dist == "integer":
        return int(rng.integers(p["low"], p["high"], endpoint=True))
    if axis.dist == "choice":
        w = p.get("weights")
        prob = None if w is None else np.asarray(w) / sum(w)
        return _plain(p["values"][int(rng.choice(len(p["values"]), p=prob))])
    if axis.dist == "normal":
        for _ in range(MAX_REDRAWS):
            v = float(rng.normal(p["mean"], p["std"]))
            if p["low"] <= v <= p["high"]:
                return v
        raise SpecError(f"axis {axis.name}: its low/high keep almost none of normal({p['mean']}, {p['std']})")
    raise SpecError(f"axis {axis.name}: {axis.dist} is not a distribution")


def grid_values(spec: SweepSpec, point: int) -> dict[str, Any]:
    """The grid axes' values at a grid point (mixed radix, the first grid axis slowest)."""
    out: dict[str, Any] = {}
    grid = [a for a in spec.axes if a.dist == "grid"]
    rest = point
    for a in reversed(grid):
        rest, i = divmod(rest, a.grid_size)
        out[a.name] = _plain(a.params["values"][i])
    return out


def values_for(spec: SweepSpec, k: int) -> tuple[dict[str, Any], int]:
    """({axis name: value} in axis order, sensor-noise seed) of run k (0 <= k < spec.n_runs)."""
    if not 0 <= k < spec.n_runs:
        raise SpecError(f"run {k} is not in this sweep (0..{spec.n_runs - 1})")
    rng, noise = _streams(spec.seed, k)
    grid = grid_values(spec, k // spec.samples)
    out = {}
    for a in spec.axes:
        out[a.name] = grid[a.name] if a.dist == "grid" else draw(a, rng)
    return out, noise


def writes_for(spec: SweepSpec, values: dict[str, Any], noise_seed: int | None) -> list[tuple[str, Any, str]]:
    """The (path, value, mode) writes of one run: [set], the noise seed (when per-run and no axis sets
    scenario.seed), then each axis's value at each of its paths."""
    out: list[tuple[str, Any, str]] = [(p, v, "set") for p, v in spec.fixed]
    paths = {p for a in spec.axes for p in a.paths} | {p for p, _ in spec.fixed}
    if spec.noise_seed == "per-run" and "scenario.seed" not in paths and noise_seed is not None:
        out.append(("scenario.seed", noise_seed, "set"))
    for a in spec.axes:
        v = values[a.name]
        for j, p in enumerate(a.paths):
            out.append((p, v[j] if a.joint else v, a.mode))
    return out
