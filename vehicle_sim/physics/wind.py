"""Wind for the multicopter from a vehicle or scenario file's [wind] table (or the --wind option).

    [wind]
    model = "paper"        # none | paper | constant | dryden
    t0_s = 0.0             # paper: the wind's t = 0 is sim time t0_s (align it with a scenario start)
    scale = 1.0            # paper: factor on the whole Omega_air
    ned_m_s = [0, 0, 0]    # constant: NED wind (m/s); angular_rad_s = [0, 0, 0] body air rate
    mean_ned_m_s = [..]    # dryden: mean wind; sigma_m_s (3), length_scale_m (3), airspeed_m_s, seed

All models are callables t (sim s) -> 6-vector [NED wind m/s (3); angular air velocity body FRD rad/s (3)]
(vehicle_sim.physics.multicopter). Bad tables raise ValueError with one line naming the key and the fix.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from vehicle_sim.physics.multicopter import ConstantWind, DrydenWind, WindFunc, paper_wind

WIND_MODELS = ("none", "paper", "constant", "dryden")
_KEYS = {
    "none": set(),
    "paper": {"t0_s", "scale"},
    "constant": {"ned_m_s", "angular_rad_s"},
    "dryden": {"mean_ned_m_s", "sigma_m_s", "length_scale_m", "airspeed_m_s", "seed"},
}


class PaperWind:
    """Seed 004's Omega_air(t - t0_s) * scale (vehicle_sim.physics.multicopter.paper_wind); calm before t0_s
    (the
    paper's wind is defined from its t = 0: its e^(-0.5 t) term would blow up at negative times)."""

    def __init__(self, t0_s: float = 0.0, scale: float = 1.0) -> None:
        self.t0_s, self.scale = float(t0_s), float(scale)

    def __call__(self, t: float) -> np.ndarray:
        if t < self.t0_s:
            return np.zeros(6)
        return paper_wind(t - self.t0_s, self.scale)


def _nums(d: dict, key: str, where: str, n: int, default: Any) -> list[float]:
    v = d.get(key, default)
    try:
        arr = [float(x) for x in v]
    except TypeError:
        raise ValueError(f"{where}: {key} must be a list of {n} numbers, got {v!r}") from None
    if len(arr) != n or not all(math.isfinite(x) for x in arr):
        raise ValueError(f"{where}: {key} must be {n} finite numbers, got {v!r}")
    return arr


def _num(d: dict, key: str, where: str, default: float) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"{where}: {key} must be a finite number, got {v!r}")
    return float(v)


def wind_from_table(d: dict[str, Any] | None, where: str = "[wind]") -> WindFunc | None:
    """The wind callable of a [wind] table (None for calm: no table or model = "none")."""
    if not d:
        return None
    if not isinstance(d, dict):
        raise ValueError(f"{where}: must be a table with model = one of {', '.join(WIND_MODELS)}")
    model = d.get("model", "none")
    if model not in WIND_MODELS:
        raise ValueError(f"{where}: model {model!r} unknown; use one of {', '.join(WIND_MODELS)}")
    extra = set(d) - _KEYS[model] - {"model"}
    if extra:
        raise ValueError(
            f"{where}: keys {sorted(extra)} do not apply to model {model!r}; allowed {sorted(_KEYS[model])}"
        )
    if model == "none":
        return None
    if model == "paper":
        return PaperWind(_num(d, "t0_s", where, 0.0), _num(d, "scale", where, 1.0))
    if model == "constant":
        return ConstantWind(
            _nums(d, "ned_m_s", where, 3, [0, 0, 0]), _nums(d, "angular_rad_s", where, 3, [0, 0, 0])
        )
    seed = d.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"{where}: seed must be an integer, got {seed!r}")
    try:
        return DrydenWind(
            _nums(d, "mean_ned_m_s", where, 3, [0, 0, 0]),
            _nums(d, "sigma_m_s", where, 3, [1.0, 1.0, 0.5]),
            _nums(d, "length_scale_m", where, 3, [200.0, 200.0, 50.0]),
            _num(d, "airspeed_m_s", where, 5.0),
            seed,
        )
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None


def parse_wind_option(text: str) -> dict[str, Any] | None:
    """--wind: "file" (None: keep the file's), "none", "paper", "paper@T0" (t0_s = T0), "dryden",
    "const:N,E,D" (m/s NED). Returns a [wind] table or None for "file"."""
    t = text.strip().lower()
    if t == "file":
        return None
    if t in ("none", "paper", "dryden"):
        return {"model": t}
    if t.startswith("paper@"):
        try:
            return {"model": "paper", "t0_s": float(t[6:])}
        except ValueError:
            pass
    if t.startswith("const:"):
        try:
            v = [float(x) for x in t[6:].split(",")]
            if len(v) == 3:
                return {"model": "constant", "ned_m_s": v}
        except ValueError:
            pass
    raise ValueError(f"--wind {text!r}: use file, none, paper, paper@T0 (s), dryden or const:N,E,D (m/s)")
