"""Specs for the sweep tests: short runs of tests/hil/sweeps/short-kick.toml."""

from __future__ import annotations

from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
SCENARIO = HERE / "short-kick.toml"

BASE = f"""
[sweep]
name = "t"
scenario = "{SCENARIO}"
samples = {{samples}}
seed = 7
metrics = ["position_rmse_m", "dof.z.max_abs", "dof.z.events[0].peak_error_after"]
criteria = ["dof.z.max_abs <= {{bound}}"]

[[axes]]
path = "scenario.events[0].wrench_body[2]"
dist = "uniform"
low = 0.0
high = 40.0
name = "kick_n"

[[axes]]
path = "model.hydrodynamics.added_mass"
dist = "normal"
mean = 1.0
std = 0.1
low = 0.8
high = 1.2
mode = "scale"
name = "added_mass_scale"

[[axes]]
path = "scenario.controller.gains.PID_KP_Z"
values = [20.0, 40.0]
"""


def spec_text(samples: int = 3, bound: float = 0.2, extra: str = "") -> str:
    return BASE.format(samples=samples, bound=bound) + extra


@pytest.fixture
def write_spec(tmp_path):
    def write(text: str, name: str = "spec.toml") -> Path:
        p = tmp_path / name
        p.write_text(text)
        return p

    return write
