"""Controller interface shared by the PID baseline and the seeds' adaptive controllers.

Frames (DESIGN.md): eta = [x, y, z, phi, theta, psi] NED m / ZYX Euler rad (earth frame);
nu = [u, v, w, p, q, r] body FRD m/s, rad/s; tau = [X, Y, Z, K, M, N] body FRD, N / N m, about the
body origin.
A controller is a pure numerical core: arrays in, tau out, time passed in explicitly, no I/O.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

MAX_PARAM_NAME = 16  # MAVLink PARAM_VALUE.param_id
MAX_TELEMETRY_NAME = 10  # MAVLink NAMED_VALUE_FLOAT.name


def _vec6(a, what: str) -> np.ndarray:
    v = np.asarray(a, dtype=float).reshape(-1)
    if v.shape != (6,):
        raise ValueError(f"{what} must have 6 elements, got shape {np.shape(a)}")
    return v


@dataclass
class Reference:
    """Desired motion in the earth frame: eta_r (6, NED m / ZYX rad), its first and second time derivatives
    (m/s, rad/s; m/s^2, rad/s^2). Derivatives default to zero (a set-point)."""

    eta_r: np.ndarray
    eta_r_dot: np.ndarray = field(default_factory=lambda: np.zeros(6))
    eta_r_ddot: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def __post_init__(self) -> None:
        self.eta_r = _vec6(self.eta_r, "eta_r")
        self.eta_r_dot = _vec6(self.eta_r_dot, "eta_r_dot")
        self.eta_r_ddot = _vec6(self.eta_r_ddot, "eta_r_ddot")

    @classmethod
    def _make(cls, eta_r: np.ndarray, eta_r_dot: np.ndarray, eta_r_ddot: np.ndarray) -> Reference:
        """Reference(...) without the checks, for callers that hand in fresh flat float arrays of 6 (guidance,
        every control step): the same object, 4x cheaper."""
        o = object.__new__(cls)
        d = o.__dict__
        d["eta_r"], d["eta_r_dot"], d["eta_r_ddot"] = eta_r, eta_r_dot, eta_r_ddot
        return o


@dataclass(frozen=True)
class ParamSpec:
    """One tunable parameter as it travels over MAVLink (name <= 16 chars) with its range and SI unit."""

    name: str
    default: float
    minimum: float
    maximum: float
    unit: str = ""
    doc: str = ""

    def __post_init__(self) -> None:
        if not self.name or len(self.name) > MAX_PARAM_NAME:
            raise ValueError(f"param name {self.name!r} must be 1..{MAX_PARAM_NAME} chars")
        if not (self.minimum <= self.default <= self.maximum):
            rng = f"{self.minimum}..{self.maximum}"
            raise ValueError(f"param {self.name}: default {self.default} outside {rng}")

    def check(self, value: float) -> float:
        """Return value as float, or raise ValueError with a one-line reason."""
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{self.name}: {value!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"{self.name}: {v} is not finite")
        if not (self.minimum <= v <= self.maximum):
            rng = f"[{self.minimum}, {self.maximum}] {self.unit}".rstrip()
            raise ValueError(f"{self.name}: {v} outside {rng}")
        return v


class Controller(ABC):
    """Base of every controller. Subclasses fill `self._specs` (list[ParamSpec]) and `self._values` in
    __init__, implement update/reset/telemetry, and may override `_validate(name, value)` to refuse a value
    that breaks a stability condition (raise ValueError with a one-line reason)."""

    name: str = "base"
    h: float = 0.02  # the controller's own sample time, s
    t_last: float | None = None  # time of the last computed sample, s (set by the subclass)

    def __init__(self) -> None:
        self._specs: dict[str, ParamSpec] = {}
        self._values: dict[str, float] = {}

    def _add_params(self, specs: list[ParamSpec]) -> None:
        for s in specs:
            self._specs[s.name] = s
            self._values[s.name] = float(s.default)

    def params(self) -> list[ParamSpec]:
        return list(self._specs.values())

    def get_param(self, name: str) -> float:
        if name not in self._values:
            raise KeyError(f"{self.name}: unknown param {name!r}")
        return self._values[name]

    def set_param(self, name: str, value: float) -> None:
        """Set a parameter. ValueError (one line) when unknown, NaN, out of range or destabilising; the old
        value is kept then."""
        spec = self._specs.get(name)
        if spec is None:
            raise ValueError(f"{self.name}: unknown param {name!r}")
        v = spec.check(value)
        self._validate(name, v)
        self._values[name] = v
        self._on_param_changed(name, v)

    def _validate(self, name: str, value: float) -> None:  # noqa: B027 - optional hook
        """Hook: raise ValueError if `value` would break a stability condition."""

    def _on_param_changed(self, name: str, value: float) -> None:  # noqa: B027 - optional hook
        """Hook: recompute cached gain matrices."""

    @abstractmethod
    def update(self, t: float, eta: np.ndarray, nu: np.ndarray, ref: Reference) -> np.ndarray:
        """tau (6, body FRD, N / N m) for measured eta, nu at time t (s)."""

    @abstractmethod
    def reset(self) -> None:
        """Forget internal state (integrators, adaptive estimates back to their initial values)."""

    @abstractmethod
    def telemetry(self) -> dict[str, float]:
        """Values worth watching live, names <= 10 chars (NAMED_VALUE_FLOAT)."""

    def notify_saturation(self, scale: float) -> None:  # noqa: B027 - optional hook
        """Told by the loop after allocation; scale < 1 means tau was scaled down. Used for anti-windup."""

    # -- helpers for update() (a subclass keeps its last sample time in self.t_last, None before the first)
    def _checked_state(
        self, t: float, eta: np.ndarray, nu: np.ndarray, ref: Reference
    ) -> tuple[np.ndarray, np.ndarray]:
        """eta, nu as flat float 6-vectors; ValueError (one line, prefixed with the controller name) when a
        shape is wrong or t, eta, nu or the reference holds NaN/inf. Raises before any state is touched."""
        eta = np.asarray(eta, dtype=float).reshape(-1)
        nu = np.asarray(nu, dtype=float).reshape(-1)
        if eta.shape != (6,) or nu.shape != (6,):
            raise ValueError(f"eta and nu must have 6 elements, got {eta.shape} and {nu.shape}")
        if not (np.all(np.isfinite(eta)) and np.all(np.isfinite(nu)) and math.isfinite(t)):
            raise ValueError(f"{self.name}: non-finite t, eta or nu")
        if not all(np.all(np.isfinite(a)) for a in (ref.eta_r, ref.eta_r_dot, ref.eta_r_ddot)):
            raise ValueError(f"{self.name}: non-finite reference")
        return eta, nu

    def _in_hold(self, t: float) -> bool:
        """True while t (s) lies within the current sample [t_last, t_last + h): keep the last tau (ZOH)."""
        t_last = self.t_last
        return t_last is not None and t_last <= t < t_last + self.h * (1 - 1e-6)

    def _elapsed(self, t: float, floor: float = 0.0) -> float:
        """Time since the last sample (s) clamped to [floor, 5 h] (a late call is not a huge step); `floor`
        on the first call."""
        if self.t_last is None:
            return floor
        return min(max(t - self.t_last, floor), 5 * self.h)
