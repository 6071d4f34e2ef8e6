"""Run k's values come from (sweep seed, k) only: any order, any subset, the same values."""

from __future__ import annotations

import tomllib

import numpy as np

from hil.sweeps.sampling import values_for
from hil.sweeps.spec import parse_spec

from .conftest import spec_text


def test_values_depend_on_seed_and_k_only():
    s = parse_spec(tomllib.loads(spec_text(samples=50)), "spec.toml")
    forward = [values_for(s, k) for k in range(s.n_runs)]
    backward = [values_for(s, k) for k in reversed(range(s.n_runs))][::-1]
    assert forward == backward
    s2 = parse_spec(tomllib.loads(spec_text(samples=50).replace("seed = 7", "seed = 8")), "spec.toml")
    assert values_for(s2, 0) != values_for(s, 0)


def test_grid_then_samples_and_the_distributions_respect_their_bounds():
    s = parse_spec(tomllib.loads(spec_text(samples=200)), "spec.toml")
    vals = [values_for(s, k)[0] for k in range(s.n_runs)]
    kp = [v["scenario.controller.gains.PID_KP_Z"] for v in vals]
    assert kp[:200] == [20.0] * 200 and kp[200:] == [40.0] * 200  # grid point k // samples
    kick = np.array([v["kick_n"] for v in vals])
    am = np.array([v["added_mass_scale"] for v in vals])
    assert kick.min() >= 0.0 and kick.max() <= 40.0 and abs(kick.mean() - 20.0) < 2.0  # U(0, 40): sd 0.58
    # N(1, 0.1) cut at 2 sigma: sd 0.1 sqrt(1 - 4 phi(2) / (2 Phi(2) - 1)) = 0.088; 0.012 ~ 4 SE at n 400
    assert am.min() >= 0.8 and am.max() <= 1.2 and abs(am.std() - 0.088) < 0.012
    seeds = [values_for(s, k)[1] for k in range(s.n_runs)]
    assert len(set(seeds)) == len(seeds)  # every run its own sensor-noise seed
