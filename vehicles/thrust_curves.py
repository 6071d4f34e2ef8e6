"""Thruster curves: normalised command -> force, and the inverse the autopilot uses for allocation.

Pure Python/numpy (no numba) so `autopilot` can import this module without the simulator's kernel.
Every curve maps a normalised command ``c`` in [-1, 1] (what travels on the wire: HIL_ACTUATOR_CONTROLS
or esc.RawCommand / 8191) and an advance speed ``va`` (m/s, water speed along the thruster axis, positive
when the thruster moves in its own thrust direction) to a force along the thruster axis in N (or a
generalised force in N / N m for a generalised actuator).

Curves (``kind`` names are what vehicle files use in ``curve = { type = ... }``):

- ``propeller`` -- seed 000 eq. (8), after Fossen (1994): f = K1 |n| n - K2 |n| va with n = c * n_max (rev/s).
- ``t200`` -- Blue Robotics T200 polynomial in the normalised command V (von Benzon et al. 2022):
  F(V) = -140.3 V^9 + 389.9 V^7 - 404.1 V^5 + 176.0 V^3 + 8.9 V  (N). It is odd and monotone only up to
  V* = 0.97166 where F'(V*) = 0 (F(V*) = 30.62 N, F(1) = 30.40 N); beyond V* we hold F(V*) so the curve is
  monotone (non-decreasing) on [-1, 1] and invertible.
- ``linear`` -- seed 002's AC-ROV: f = K u with u = c * v_max volts and K in N/V.
- ``tanh`` -- seed 003 eq. (9): tau = u_M tanh(u / u_M) with actuator state u = gain * u_M * c, so that
  c = 1 is ``gain`` saturation widths (gain = 3 gives tanh(3) = 0.995 of u_M).

Each curve also exposes ``kernel_params()`` -> (kind_id, p0, p1, p2, p3) used by the compiled dynamics
loop, which evaluates exactly the same formulas (vehicle_sim.physics.dynamics).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

# Kernel ids (keep in sync with vehicle_sim.physics.dynamics._curve_force).
KIND_LINEAR = 0
KIND_PROPELLER = 1
KIND_T200 = 2
KIND_TANH = 3

_T200_COEF = np.array([-140.3, 0.0, 389.9, 0.0, -404.1, 0.0, 176.0, 0.0, 8.9, 0.0])  # highest power first
T200_V_PEAK = 0.9716561711867742  # root of F'(V) on (0, 1]; checked in tests/vehicles/test_thrust_curves.py


def _t200_poly(v: np.ndarray | float) -> np.ndarray:
    """Raw T200 polynomial F(V) in N (no clamp)."""
    return np.polyval(_T200_COEF, v)


class ThrustCurve:
    """Base class. Subclasses implement force(c, va) and inverse(f, va); both accept scalars or arrays."""

    kind: ClassVar[str] = ""

    def force(self, c: np.ndarray | float, va: np.ndarray | float = 0.0) -> np.ndarray:
        raise NotImplementedError

    def inverse(self, f: np.ndarray | float, va: np.ndarray | float = 0.0) -> np.ndarray:
        raise NotImplementedError

    def kernel_params(self) -> tuple[int, float, float, float, float]:
        raise NotImplementedError

    @property
    def max_forward_n(self) -> float:
        """Largest force at c in [0, 1], va = 0 (N)."""
        return float(np.max(self.force(np.linspace(0.0, 1.0, 2001))))

    @property
    def max_reverse_n(self) -> float:
        """Magnitude of the most negative force at c in [-1, 0], va = 0 (N)."""
        return float(-np.min(self.force(np.linspace(-1.0, 0.0, 2001))))


@dataclass(frozen=True)
class LinearCurve(ThrustCurve):
    """f = k_n_per_v * v_max_v * c (seed 002, AC-ROV: tau = T K u, u in volts). Units: N/V, V."""

    k_n_per_v: float
    v_max_v: float
    kind: ClassVar[str] = "linear"

    def force(self, c, va=0.0):
        return self.k_n_per_v * self.v_max_v * np.clip(np.asarray(c, dtype=float), -1.0, 1.0)

    def inverse(self, f, va=0.0):
        return np.clip(np.asarray(f, dtype=float) / (self.k_n_per_v * self.v_max_v), -1.0, 1.0)

    def kernel_params(self):
        return (KIND_LINEAR, self.k_n_per_v * self.v_max_v, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class PropellerCurve(ThrustCurve):
    """Seed 000 eq. (8): f = K1 |n| n - K2 |n| va, n = c * n_max.

    k1: N s^2 / rev^2; k2: N s^2 / (rev m); n_max: rev/s.
    """

    k1: float
    k2: float
    n_max: float
    kind: ClassVar[str] = "propeller"

    def force(self, c, va=0.0):
        n = np.clip(np.asarray(c, dtype=float), -1.0, 1.0) * self.n_max
        return self.k1 * np.abs(n) * n - self.k2 * np.abs(n) * np.asarray(va, dtype=float)

    def inverse(self, f, va=0.0):
        f = np.asarray(f, dtype=float)
        va = np.broadcast_to(np.asarray(va, dtype=float), f.shape)
        b = self.k2 * va
        # f >= 0, n >= 0: K1 m^2 - b m - f = 0 ; f < 0, n < 0: K1 m^2 + b m + f = 0 (m = |n|)
        pos = (b + np.sqrt(np.maximum(b * b + 4.0 * self.k1 * f, 0.0))) / (2.0 * self.k1)
        neg = (-b + np.sqrt(np.maximum(b * b - 4.0 * self.k1 * f, 0.0))) / (2.0 * self.k1)
        n = np.where(f >= 0.0, np.maximum(pos, 0.0), -np.maximum(neg, 0.0))
        return np.clip(n / self.n_max, -1.0, 1.0)

    def kernel_params(self):
        return (KIND_PROPELLER, self.k1, self.k2, self.n_max, 0.0)


@dataclass(frozen=True)
class T200Curve(ThrustCurve):
    """T200 polynomial (see module doc), times ``scale`` (1.0 = the published fit). Held flat beyond V*."""

    scale: float = 1.0
    kind: ClassVar[str] = "t200"

    def force(self, c, va=0.0):
        v = np.clip(np.asarray(c, dtype=float), -T200_V_PEAK, T200_V_PEAK)
        return self.scale * _t200_poly(v)

    def inverse(self, f, va=0.0):
        """Bisection on the monotone branch [-V*, V*] (40 halvings: |dc| < 1e-12)."""
        f = np.asarray(f, dtype=float) / self.scale
        fmax = float(_t200_poly(T200_V_PEAK))
        target = np.clip(np.abs(f), 0.0, fmax)
        lo = np.zeros_like(target)
        hi = np.full_like(target, T200_V_PEAK)
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            below = _t200_poly(mid) < target
            lo = np.where(below, mid, lo)
            hi = np.where(below, hi, mid)
        return np.sign(f) * 0.5 * (lo + hi)

    def kernel_params(self):
        return (KIND_T200, self.scale, T200_V_PEAK, 0.0, 0.0)


@dataclass(frozen=True)
class TanhCurve(ThrustCurve):
    """Seed 003 eq. (9): tau = u_max tanh(u / u_max), u = gain * u_max * c (N or N m)."""

    u_max: float
    gain: float = 3.0
    kind: ClassVar[str] = "tanh"

    def force(self, c, va=0.0):
        return self.u_max * np.tanh(self.gain * np.clip(np.asarray(c, dtype=float), -1.0, 1.0))

    def inverse(self, f, va=0.0):
        r = np.clip(np.asarray(f, dtype=float) / self.u_max, -math.tanh(self.gain), math.tanh(self.gain))
        return np.clip(np.arctanh(r) / self.gain, -1.0, 1.0)

    def kernel_params(self):
        return (KIND_TANH, self.u_max, self.gain, 0.0, 0.0)


_CURVES: dict[str, tuple[type[ThrustCurve], tuple[str, ...], tuple[str, ...]]] = {
    # kind: (class, required keys, optional keys)
    "linear": (LinearCurve, ("k_n_per_v", "v_max_v"), ()),
    "propeller": (PropellerCurve, ("k1", "k2", "n_max"), ()),
    "t200": (T200Curve, (), ("scale",)),
    "tanh": (TanhCurve, ("u_max",), ("gain",)),
}


def curve_kinds() -> list[str]:
    return sorted(_CURVES)


def curve_from_dict(d: dict[str, Any]) -> ThrustCurve:
    """Build a curve from a vehicle-file table such as {type = "t200"} or {type = "linear", k_n_per_v = 0.083,
    v_max_v = 12}. Raises ValueError with one line naming what is wrong."""
    if not isinstance(d, dict) or "type" not in d:
        raise ValueError(f"curve must be a table with a 'type' key (one of {curve_kinds()})")
    kind = d["type"]
    if kind not in _CURVES:
        raise ValueError(f"unknown curve type {kind!r}; known: {curve_kinds()}")
    cls, req, opt = _CURVES[kind]
    extra = set(d) - {"type", *req, *opt}
    if extra:
        raise ValueError(f"curve {kind!r}: unknown keys {sorted(extra)}; allowed {sorted((*req, *opt))}")
    missing = [k for k in req if k not in d]
    if missing:
        raise ValueError(f"curve {kind!r}: missing keys {missing}")
    kwargs = {}
    for k in (*req, *opt):
        if k in d:
            v = d[k]
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"curve {kind!r}: {k} must be a positive finite number, got {v!r}")
            kwargs[k] = float(v)
    return cls(**kwargs)
