"""Controller interface shared by the PID baseline and the seeds' adaptive controllers.

Frames (DESIGN.md): eta = [x, y, z, phi, theta, psi] NED m / ZYX Euler rad (earth frame);
nu = [u, v, w, p, q, r] body FRD m/s, rad/s; tau = [X, Y, Z, K, M, N] body FRD, N / N m, about the
body origin.
A controller is a pure numerical core: arrays in, tau out, time passed in explicitly, no I/O.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from autopilot.types import ParamSpec, Reference


def vector_norm(a: np.ndarray) -> float:
    """The 2-norm of a float array, the number np.linalg.norm(a) returns (numpy computes it as sqrt(x.dot(x))
    of the array raveled in memory order), without that call's generic overhead: the controllers'
    telemetry norms run every control step."""
    x = np.asarray(a).ravel(order="K")
    return math.sqrt(x.dot(x))


MAX_TELEMETRY_NAME = 10  # MAVLink NAMED_VALUE_FLOAT.name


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

    def _sample(self, t: float) -> tuple[bool, float] | None:
        """None while t is inside the current sample (keep the last tau); else (first sample?, time since the
        last sample, at least h): the start of a sampled law's update."""
        if self._in_hold(t):
            return None
        return self.t_last is None, self._elapsed(t, floor=self.h)

    def _elapsed(self, t: float, floor: float = 0.0) -> float:
        """Time since the last sample (s) clamped to [floor, 5 h] (a late call is not a huge step); `floor`
        on the first call."""
        t_last = self.t_last
        if t_last is None:
            return floor
        # min(max(dt, floor), 5 h) in comparisons, the same answer (a NaN dt included: max and min keep their
        # first argument unless the second compares larger / smaller) without the two builtin calls
        dt = t - t_last
        if floor > dt:
            dt = floor
        cap = 5 * self.h
        return cap if cap < dt else dt
