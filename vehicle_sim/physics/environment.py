"""Environment processes: ocean current (NED) and stochastic bias forces, with seedable numpy Generators.

Pure cores: every process takes dt explicitly and owns its own ``np.random.Generator`` (seed given), so
runs are reproducible and independent of call order elsewhere.

- MarkovBias: seed 003 first-order Markov bias forces/moments b_dot = -T_b b + a_n w_n (section 3), b (6,
  body, N / N m), T_b diagonal rates (1/s, as printed in the seed: b_dot = -T_b b), a_n amplitudes, w_n unit
  white noise. Discretised exactly (Ornstein-Uhlenbeck):
  b_k+1 = e^(-T_b dt) b_k + a_n sqrt((1 - e^(-2 T_b dt)) / (2 T_b)) w_k, w_k ~ N(0, 1); for T_b = 0 a random
  walk b_k+1 = b_k + a_n sqrt(dt) w_k. Stationary std a_n / sqrt(2 T_b).
- Current: constant NED vector, optionally slowly varying: speed V_c and direction (beta: NED heading)
  as mean-reverting first-order Gauss-Markov processes (Fossen 2011 section 8.3), speed clipped to
  [0, v_max].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np


def _arr(a: Any, n: int, what: str) -> np.ndarray:
    v = np.asarray(a, dtype=float).reshape(-1)
    if v.size == 1:
        v = np.full(n, float(v[0]))
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be {n} finite numbers (or one), got {a!r}")
    return v


@dataclass
class MarkovBias:
    """First-order Markov bias wrench (seed 003). rate_per_s: T_b (6 or 1); amplitude: a_n; b0: initial b."""

    rate_per_s: np.ndarray
    amplitude: np.ndarray
    b0: np.ndarray | None = None
    seed: int | None = 0
    b: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.rate_per_s = _arr(self.rate_per_s, 6, "rate_per_s")
        self.amplitude = _arr(self.amplitude, 6, "amplitude")
        if np.any(self.rate_per_s < 0):
            raise ValueError("rate_per_s must be >= 0")
        self.b0 = np.zeros(6) if self.b0 is None else _arr(self.b0, 6, "b0")
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.seed = seed
        self._rng = np.random.default_rng(self.seed)
        self.b = np.array(self.b0, dtype=float)

    def step(self, dt: float) -> np.ndarray:
        """Advance by dt (s) and return the new bias (6, copy)."""
        if not (math.isfinite(dt) and dt >= 0):
            raise ValueError(f"dt must be finite and >= 0, got {dt!r}")
        if dt == 0:
            return self.b.copy()
        tb = self.rate_per_s
        phi = np.exp(-tb * dt)
        with np.errstate(divide="ignore", invalid="ignore"):
            var = np.where(tb > 0, (1.0 - np.exp(-2.0 * tb * dt)) / (2.0 * np.where(tb > 0, tb, 1.0)), dt)
        self.b = phi * self.b + self.amplitude * np.sqrt(var) * self._rng.standard_normal(6)
        return self.b.copy()

    @property
    def stationary_std(self) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return np.where(self.rate_per_s > 0, self.amplitude / np.sqrt(2.0 * self.rate_per_s), np.inf)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MarkovBias:
        allowed = {"rate_per_s", "amplitude", "b0", "seed"}
        extra = set(d) - allowed
        if extra:
            raise ValueError(f"markov bias: unknown keys {sorted(extra)}; allowed {sorted(allowed)}")
        if "amplitude" not in d or "rate_per_s" not in d:
            raise ValueError("markov bias needs 'rate_per_s' (T_b, 1/s) and 'amplitude' (a_n)")
        return cls(d["rate_per_s"], d["amplitude"], d.get("b0"), d.get("seed", 0))


@dataclass
class Current:
    """Ocean current in NED (m/s), irrotational. Constant unless ``mu_per_s`` > 0 and ``noise`` > 0.

    speed/direction follow V_dot = -mu (V - V_mean) + sigma w, beta_dot = -mu (beta - beta_mean) + sigma_b w
    (Fossen 2011 eq. 8.71 form, mean-reverting), discretised exactly like MarkovBias. Vertical part constant.
    """

    velocity_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))
    mu_per_s: float = 0.0
    speed_noise: float = 0.0  # m/s / sqrt(s)
    direction_noise: float = 0.0  # rad / sqrt(s)
    v_max: float = 5.0
    seed: int | None = 0

    def __post_init__(self) -> None:
        self.velocity_ned = _arr(self.velocity_ned, 3, "velocity_ned")
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.seed = seed
        self._rng = np.random.default_rng(self.seed)
        h = self.velocity_ned[:2]
        self._v_mean = float(np.hypot(*h))
        self._b_mean = float(math.atan2(h[1], h[0]))
        self._v = self._v_mean
        self._b = self._b_mean

    def value(self) -> np.ndarray:
        return np.array([self._v * math.cos(self._b), self._v * math.sin(self._b), self.velocity_ned[2]])

    def step(self, dt: float) -> np.ndarray:
        if not (math.isfinite(dt) and dt >= 0):
            raise ValueError(f"dt must be finite and >= 0, got {dt!r}")
        if self.mu_per_s > 0 and dt > 0 and (self.speed_noise > 0 or self.direction_noise > 0):
            phi = math.exp(-self.mu_per_s * dt)
            sd = math.sqrt((1 - phi * phi) / (2 * self.mu_per_s))
            w = self._rng.standard_normal(2)
            self._v = self._v_mean + phi * (self._v - self._v_mean) + self.speed_noise * sd * w[0]
            self._v = min(max(self._v, 0.0), self.v_max)
            self._b = self._b_mean + phi * (self._b - self._b_mean) + self.direction_noise * sd * w[1]
        return self.value()
